"""Loaders and writers for lane-following frames (numpy only).

Two formats:

* the Moraes-Salvatore ``.npy`` data set: a folder with ``{train,valid,test}_data.npy``
  (uint8 ``(n, 10800)``, each row a ``45x80x3`` BGR frame flattened row-major) and
  ``{split}_labels.npy`` (ints 0/1/2, shape ``(n,)`` or ``(n, 1)``);
* recordings in the original robot project's layout: ``<recording>/<session>/<i>.png``
  plus ``<recording>/<session>_pickle`` (a pickle of ``{str(i): 'up'|'left'|'right'}``),
  read with the robot's restricted loader (:func:`deploy.safe_pickle.load_label_pickle`): a
  pickle that refers to any object or callable is refused, never run.

Every error on bad input is a :class:`DataError` (a ``ValueError``) naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import cv2
import numpy as np

from deploy.safe_pickle import RefusedPickle, load_label_pickle
from deploy.spec import INPUT_SHAPE, LABEL_NAMES, ROW_LENGTH
from spn_torch.lane.preprocess import resize_frame

SPLITS = ("train", "valid", "test")
LABELS = {name: i for i, name in enumerate(LABEL_NAMES)}
CLASS_NAMES = LABEL_NAMES
_PNG_END = b"IEND\xaeB`\x82"


class DataError(ValueError):
    """Bad or missing data; the message names the offending file."""


# --------------------------------------------------------------------------------------
# npy data set
# --------------------------------------------------------------------------------------


def _load_npy(path: Path, mmap: bool) -> np.ndarray:
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except ValueError as exc:
        if mmap and "empty" in str(exc):  # zero-length arrays cannot be memory-mapped
            return np.load(path, allow_pickle=False)
        raise DataError(f"{path}: not a readable .npy array ({exc})") from None
    except OSError as exc:
        raise DataError(f"{path}: not a readable .npy array ({exc})") from None


def _check_labels(labels: np.ndarray, path: Path | str) -> np.ndarray:
    labels = np.asarray(labels)
    if labels.ndim == 2 and labels.shape[1] == 1:
        labels = labels[:, 0]
    if labels.ndim != 1:
        raise DataError(f"{path}: labels must have shape (n,) or (n, 1), got {labels.shape}")
    if labels.dtype.kind == "f" and labels.size and not np.all(labels == np.round(labels)):
        raise DataError(f"{path}: labels must be integers, got non-integral {labels.dtype} values")
    if labels.dtype.kind not in "iuf" and labels.size:
        raise DataError(f"{path}: labels must be integers, got dtype {labels.dtype}")
    labels = labels.astype(np.int64)
    bad = (labels < 0) | (labels > 2)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataError(f"{path}: labels out of range 0..2 (e.g. {labels[i]} at index {i})")
    return labels


def _check_data(data: np.ndarray, path: Path | str) -> np.ndarray:
    if data.dtype != np.uint8:
        raise DataError(f"{path}: data must be uint8, got dtype {data.dtype}")
    if data.ndim == 4 and data.shape[1:] == INPUT_SHAPE:
        return data
    if data.ndim != 2 or data.shape[1] != ROW_LENGTH:
        raise DataError(
            f"{path}: data rows must have length {ROW_LENGTH} (a 45x80x3 frame), got shape {data.shape}"
        )
    return data.reshape(-1, *INPUT_SHAPE)


def load_npy_split(directory: str | Path, split: str, mmap: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Load one split: ``(frames uint8 (n, 45, 80, 3) BGR, labels int64 (n,))``.

    With ``mmap=True`` the frames are a read-only memory map (a reshaped view of the file).
    """
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r}; expected one of {SPLITS}")
    directory = Path(directory)
    data_path = directory / f"{split}_data.npy"
    label_path = directory / f"{split}_labels.npy"
    data = _check_data(_load_npy(data_path, mmap), data_path)
    labels = _check_labels(_load_npy(label_path, mmap=False), label_path)
    if len(data) != len(labels):
        raise DataError(f"{data_path}: {len(data)} frames but {label_path.name} has {len(labels)} labels")
    return data, labels


def write_npy_dataset(directory: str | Path, splits: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """Write splits ``{"train": (frames, labels), ...}`` in the npy format.

    ``frames``: uint8 ``(n, 45, 80, 3)`` or ``(n, 10800)``; ``labels``: ints 0..2 ``(n,)``.
    Data are written as uint8 ``(n, 10800)``, labels as uint8 ``(n,)``.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for split, (frames, labels) in splits.items():
        if split not in SPLITS:
            raise DataError(f"unknown split {split!r}; expected one of {SPLITS}")
        where = f"{split} split for {directory}"
        frames = _check_data(np.asarray(frames), where)
        labels = _check_labels(labels, where)
        if len(frames) != len(labels):
            raise DataError(f"{where}: {len(frames)} frames but {len(labels)} labels")
        np.save(directory / f"{split}_data.npy", np.ascontiguousarray(frames).reshape(-1, ROW_LENGTH))
        np.save(directory / f"{split}_labels.npy", labels.astype(np.uint8))


def balanced_draw(labels: np.ndarray, n: int, seed: int, replace: bool = False) -> np.ndarray:
    """Indices ``(n,)`` of a class-balanced random draw (shuffled, seeded).

    Each of the 3 classes gets ``n // 3`` samples, the first ``n % 3`` classes one more.
    Without ``replace`` a class with too few samples is an error; an absent class always is.
    """
    labels = np.asarray(labels).reshape(-1)
    rng = np.random.default_rng(seed)
    want = [n // 3 + (1 if c < n % 3 else 0) for c in range(3)]
    parts = []
    for c in range(3):
        pool = np.flatnonzero(labels == c)
        if len(pool) == 0:
            raise DataError(f"balanced_draw: class {c} ({CLASS_NAMES[c]}) is absent from the labels")
        if len(pool) < want[c] and not replace:
            raise DataError(
                f"balanced_draw: class {c} ({CLASS_NAMES[c]}) has only {len(pool)} samples, "
                f"{want[c]} needed (pass replace=True to draw with replacement)"
            )
        parts.append(rng.choice(pool, want[c], replace=replace))
    idx = np.concatenate(parts).astype(np.int64)
    return idx[rng.permutation(len(idx))]


# --------------------------------------------------------------------------------------
# pi_car recordings
# --------------------------------------------------------------------------------------


@dataclass
class SkippedItem:
    path: str
    reason: str


@dataclass
class LoadReport:
    """What :func:`load_pi_car_recording` loaded and skipped (with paths and reasons)."""

    loaded: int = 0
    skipped: list[SkippedItem] = field(default_factory=list)

    @property
    def n_skipped(self) -> int:
        return len(self.skipped)

    def __str__(self) -> str:
        lines = [f"loaded {self.loaded} frames, skipped {self.n_skipped}"]
        lines += [f"  {s.path}: {s.reason}" for s in self.skipped]
        return "\n".join(lines)


def read_image(path: Path) -> tuple[np.ndarray | None, str]:
    """Read a BGR image; returns ``(image, "")`` or ``(None, reason)`` for bad files."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        return None, f"missing frame ({exc.strerror})"
    if len(raw) == 0:
        return None, "empty (0-byte) image"
    if raw[:8] == b"\x89PNG\r\n\x1a\n" and not raw.rstrip(b"\x00").endswith(_PNG_END):
        return None, "truncated PNG"
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        return None, "unreadable image"
    return img, ""


class RefusedLabelPickle(DataError):
    """A label pickle refused by the restricted loader (it refers to objects/code) or unreadable."""


def _session_items(pickle_path: Path) -> dict:
    try:
        return load_label_pickle(pickle_path)
    except RefusedPickle as exc:  # the message names the file and what it referred to
        raise RefusedLabelPickle(str(exc)) from None


def _sort_key(key: object) -> tuple:
    text = str(key)
    return (0, int(text), "") if text.isdigit() else (1, 0, text)


def load_pi_car_recording(
    path: str | Path, on_missing: str = "skip"
) -> tuple[np.ndarray, np.ndarray, LoadReport]:
    """Load every session of a recording: ``(frames uint8 (n, 45, 80, 3) BGR, labels (n,), report)``.

    Sessions are the ``<name>_pickle`` files in ``path`` (sorted by name); frames within a
    session are sorted by their number. Frames of any size are resized with
    :func:`~spn_torch.lane.preprocess.resize_frame`. Items with an unknown label (e.g.
    ``'down'``), a missing frame or an empty/truncated/unreadable image are skipped and
    listed in the report; with ``on_missing='error'`` they raise :class:`DataError`.
    A label pickle that refers to any object or callable is refused
    (:class:`RefusedLabelPickle`) without running anything.
    """
    if on_missing not in ("skip", "error"):
        raise ValueError(f"on_missing must be 'skip' or 'error', got {on_missing!r}")
    root = Path(path)
    if not root.is_dir():
        raise DataError(f"{root}: recording folder not found")
    pickles = sorted(root.glob("*_pickle"))
    if not pickles:
        raise DataError(f"{root}: no '<session>_pickle' label file found")
    report = LoadReport()
    frames, labels = [], []
    for pk in pickles:
        session = root / pk.name[: -len("_pickle")]
        table = _session_items(pk)
        for key in sorted(table, key=_sort_key):
            img_path = session / f"{key}.png"
            label = table[key]
            reason = ""
            if any(c in str(key) for c in "/\\\0") or str(key) in ("", ".", ".."):
                reason = f"frame name {str(key)!r} would leave the session folder"
            elif label not in LABELS:
                reason = f"unknown label {label!r}"
            else:
                img, reason = read_image(img_path)
            if reason:
                if on_missing == "error":
                    raise DataError(f"{img_path}: {reason}")
                report.skipped.append(SkippedItem(str(img_path), reason))
                continue
            frames.append(resize_frame(img))
            labels.append(LABELS[label])
    report.loaded = len(frames)
    out = np.stack(frames) if frames else np.zeros((0, *INPUT_SHAPE), np.uint8)
    return out, np.asarray(labels, dtype=np.int64), report


def convert_recording_to_npy(
    recording: str | Path,
    out_dir: str | Path,
    valid_frac: float = 0.0,
    test_frac: float = 0.0,
    seed: int = 0,
    on_missing: str = "skip",
) -> LoadReport:
    """Convert a recording into the npy format in ``out_dir``.

    Everything goes to ``train_*`` unless ``valid_frac`` / ``test_frac`` move a seeded random
    share of the frames to the other splits; all six files are always written (possibly
    empty). Returns the loader's report.
    """
    if not (0 <= valid_frac and 0 <= test_frac and valid_frac + test_frac < 1):
        raise ValueError("valid_frac and test_frac must be >= 0 with valid_frac + test_frac < 1")
    frames, labels, report = load_pi_car_recording(recording, on_missing=on_missing)
    perm = np.random.default_rng(seed).permutation(len(frames))
    n_valid = int(round(valid_frac * len(frames)))
    n_test = int(round(test_frac * len(frames)))
    if valid_frac == 0 and test_frac == 0:
        perm = np.arange(len(frames))
    parts = {
        "valid": np.sort(perm[:n_valid]),
        "test": np.sort(perm[n_valid : n_valid + n_test]),
        "train": np.sort(perm[n_valid + n_test :]),
    }
    write_npy_dataset(out_dir, {k: (frames[v], labels[v]) for k, v in parts.items()})
    return report
