"""Train/test/validation frames for a run, from the source a ``data`` config names.

Sources: ``synthetic`` (the embedded renderer), ``npy`` (Moraes-Salvatore folder, balanced
seeded draws as in the paper's protocol), ``pi_car`` (the original robot project's recordings)
and ``recording`` (sessions written by ``deploy/record.py``).

Before any learning starts, :func:`load_lane_data` refuses (with a :class:`DataError` naming
the file or field) an empty train split, a train split holding a single action, and an empty
test split; count fields (``n_train``, ``n_test``, ``n_valid``, ``tracks``,
``calibration_frames``) must be non-negative integers (``calibration_tracks`` >= 1).

The synthetic source also renders a *calibration set* (``data.calibration_frames`` frames spread
over ``data.calibration_tracks`` procedural worlds, seed :data:`CALIBRATION_SEED_OFFSET` +
``seed``): worlds used neither for training nor for test, on which the pipeline fits the
temperature (``data.calibration_fit``, :mod:`spn_torch.lane.temperature`). It plays no part in
early stopping, which stays on the validation split.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from deploy.spec import ACTIONS, INPUT_SHAPE
from spn_torch.lane.data import DataError, LoadReport, balanced_draw, load_npy_split, load_pi_car_recording
from spn_torch.lane.render import make_dataset
from spn_torch.lane.world.config import WorldConfig

EMPTY_FRAMES = np.zeros((0, *INPUT_SHAPE), np.uint8)
EMPTY_LABELS = np.zeros(0, np.int64)
#: the calibration set's render seed is this + data.seed: far from the train/test/valid seeds
#: (3 seed + 1 / + 2 / + 3) and from benchmark tuning sets (10_000 + seed)
CALIBRATION_SEED_OFFSET = 1_000_000


@dataclass
class LaneData:
    """Frames ``(n, 45, 80, 3)`` uint8 BGR and labels ``(n,)`` int64 per split.

    ``train_tracks`` ``(n_train,)`` int64 is the track each training frame was rendered on
    (``data.validation_split: tracks`` holds out whole tracks by it); None where the source
    has no track ids (npy, pi_car, recording). ``calib_frames`` / ``calib_labels``: the
    calibration set (held-out worlds, synthetic source only; empty elsewhere or when
    ``data.calibration_frames`` is 0), ``calib_worlds`` the number of worlds it was drawn from.
    """

    source: str
    train_frames: np.ndarray
    train_labels: np.ndarray
    test_frames: np.ndarray
    test_labels: np.ndarray
    valid_frames: np.ndarray = field(default_factory=lambda: EMPTY_FRAMES)
    valid_labels: np.ndarray = field(default_factory=lambda: EMPTY_LABELS)
    skipped: list[dict[str, str]] = field(default_factory=list)
    train_tracks: np.ndarray | None = None
    calib_frames: np.ndarray = field(default_factory=lambda: EMPTY_FRAMES)
    calib_labels: np.ndarray = field(default_factory=lambda: EMPTY_LABELS)
    calib_worlds: int = 0

    def summary(self) -> dict[str, Any]:
        """Sizes, label counts and skipped items, for metrics.json."""

        def counts(y: np.ndarray) -> list[int]:
            return np.bincount(np.asarray(y, dtype=np.int64), minlength=3).tolist()

        return {
            "source": self.source,
            "n_train": int(len(self.train_labels)),
            "n_test": int(len(self.test_labels)),
            "n_valid": int(len(self.valid_labels)),
            "n_calibration": int(len(self.calib_labels)),
            "calibration_worlds": int(self.calib_worlds),
            "train_label_counts": counts(self.train_labels),
            "valid_label_counts": counts(self.valid_labels),
            "test_label_counts": counts(self.test_labels),
            "calibration_label_counts": counts(self.calib_labels),
            "skipped_count": len(self.skipped),
            "skipped": self.skipped[:100],
        }


def _require(cfg: Mapping[str, Any], key: str) -> Any:
    value = cfg.get(key)
    if value is None or value == "???":
        raise DataError(f"data.{key} is required for data source {cfg.get('source')!r}")
    return value


def count_field(cfg: Mapping[str, Any], key: str, default: int | None, allow_none: bool = False,
                minimum: int = 0) -> int | None:
    """``data.<key>`` as an integer >= ``minimum`` (None only when ``allow_none``), else a named DataError."""
    value = cfg.get(key, default)
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        nullable = " (or null)" if allow_none else ""
        raise DataError(f"data.{key} must be an integer >= {minimum}{nullable}, got {value!r}")
    return int(value)


def _synthetic(cfg: Mapping[str, Any]) -> LaneData:
    seed = int(cfg.get("seed", 0))
    tracks = count_field(cfg, "tracks", 8, minimum=1)
    world = WorldConfig.from_mapping(cfg.get("world"), where="data.world")  # errors name data.world.<field>
    # disjoint seeds give disjoint procedural tracks for train, test and validation
    *train, info = make_dataset(count_field(cfg, "n_train", 500), seed=seed * 3 + 1, n_tracks=tracks, world=world,
                                return_info=True)  # the track ids serve data.validation_split=tracks
    test = make_dataset(count_field(cfg, "n_test", 500), seed=seed * 3 + 2, n_tracks=tracks, world=world)
    n_valid = count_field(cfg, "n_valid", 0, allow_none=True) or 0
    valid = (make_dataset(n_valid, seed=seed * 3 + 3, n_tracks=tracks, world=world) if n_valid
             else (EMPTY_FRAMES, EMPTY_LABELS))
    calib_frames, calib_labels, calib_tracks = calibration_set(cfg, world)
    return LaneData("synthetic", *train, *test, *valid, train_tracks=np.asarray(info["track_index"], np.int64),
                    calib_frames=calib_frames, calib_labels=calib_labels, calib_worlds=len(calib_tracks))


def calibration_set(cfg: Mapping[str, Any], world: WorldConfig) -> tuple[np.ndarray, np.ndarray, list]:
    """``(frames (N, 45, 80, 3) uint8, labels (N,) int64, tracks)``: ``data.calibration_frames`` = N
    frames over the M = ``data.calibration_tracks`` procedural worlds ``tracks`` drawn from
    ``world``, rendered with seed ``CALIBRATION_SEED_OFFSET + data.seed`` (N = 0: empty, no tracks)."""
    n = count_field(cfg, "calibration_frames", 0)
    m = count_field(cfg, "calibration_tracks", 32, minimum=1)
    if not n:
        return EMPTY_FRAMES, EMPTY_LABELS, []
    frames, labels, info = make_dataset(n, seed=CALIBRATION_SEED_OFFSET + int(cfg.get("seed", 0)), n_tracks=m,
                                        world=world, return_info=True)
    assert frames.shape == (n, *INPUT_SHAPE) and labels.shape == (n,), (frames.shape, labels.shape)
    return frames, labels, list(info["tracks"])


def _draw(frames: np.ndarray, labels: np.ndarray, n: int | None, seed: int, where: str) -> tuple[np.ndarray, np.ndarray]:
    if n is None:
        return np.asarray(frames), labels
    try:
        idx = np.sort(balanced_draw(labels, n, seed))
    except DataError as exc:
        raise DataError(f"{where}: {exc}") from None
    return np.asarray(frames[idx]), labels[idx]


def _npy(cfg: Mapping[str, Any]) -> LaneData:
    root = Path(_require(cfg, "dir"))
    seed = int(cfg.get("seed", 0))
    n_train = count_field(cfg, "n_train", 500, allow_none=True)
    n_test = count_field(cfg, "n_test", 500, allow_none=True)
    n_valid = count_field(cfg, "n_valid", 0, allow_none=True) or 0
    train = _draw(*load_npy_split(root, "train"), n_train, seed, f"{root / 'train_labels.npy'} (data.n_train={n_train})")
    test = _draw(*load_npy_split(root, "test"), n_test, seed + 1, f"{root / 'test_labels.npy'} (data.n_test={n_test})")
    valid = (_draw(*load_npy_split(root, "valid"), n_valid, seed + 2, f"{root / 'valid_labels.npy'} (data.n_valid={n_valid})")
             if n_valid else (EMPTY_FRAMES, EMPTY_LABELS))
    return LaneData("npy", *train, *test, *valid)


def _split(source: str, frames: np.ndarray, labels: np.ndarray, report: LoadReport, cfg: Mapping[str, Any]) -> LaneData:
    if len(labels) == 0:
        raise DataError(f"{cfg.get('dir')}: no usable frames ({report.n_skipped} skipped)")
    rng = np.random.default_rng(int(cfg.get("seed", 0)))
    perm = rng.permutation(len(labels))
    fraction = cfg.get("test_fraction", 0.3)
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0.0 <= fraction < 1.0:
        raise DataError(f"data.test_fraction must be a number in [0, 1), got {fraction!r}")
    n_test = int(round(float(fraction) * len(labels)))
    n_valid = min(count_field(cfg, "n_valid", 0, allow_none=True) or 0, len(labels) - n_test - 1)
    test, valid, train = perm[:n_test], perm[n_test : n_test + n_valid], perm[n_test + n_valid :]
    skipped = [{"path": s.path, "reason": s.reason} for s in report.skipped]
    return LaneData(
        source, frames[train], labels[train], frames[test], labels[test], frames[valid], labels[valid], skipped
    )


def _pi_car(cfg: Mapping[str, Any]) -> LaneData:
    frames, labels, report = load_pi_car_recording(_require(cfg, "dir"), on_missing=str(cfg.get("on_missing", "skip")))
    return _split("pi_car", frames, labels, report, cfg)


def _recording(cfg: Mapping[str, Any]) -> LaneData:
    from spn_torch.lane.recordings import load_recordings

    frames, labels, report = load_recordings(_require(cfg, "dir"), on_missing=str(cfg.get("on_missing", "skip")))
    return _split("recording", frames, labels, report, cfg)


SOURCES = {"synthetic": _synthetic, "npy": _npy, "pi_car": _pi_car, "recording": _recording}


def _split_origin(cfg: Mapping[str, Any], split: str) -> str:
    """Where a split's frames come from, for error messages: the file or the config field."""
    source = cfg.get("source")
    if source == "npy":
        return f"{Path(str(cfg.get('dir'))) / f'{split}_labels.npy'} (data.n_{split}={cfg.get(f'n_{split}')!r})"
    if source in ("pi_car", "recording"):
        return f"{cfg.get('dir')} ({split} split of data.source={source}, data.test_fraction={cfg.get('test_fraction', 0.3)!r})"
    return f"data.n_{split}={cfg.get(f'n_{split}')!r} (data.source={source})"


def check_splits(data: LaneData, cfg: Mapping[str, Any]) -> LaneData:
    """Refuse splits no policy can be trained or tested on (:class:`DataError` naming the origin)."""
    if len(data.train_labels) == 0:
        raise DataError(f"{_split_origin(cfg, 'train')}: the train split is empty")
    present = np.unique(np.asarray(data.train_labels))
    if len(present) < 2:
        raise DataError(f"{_split_origin(cfg, 'train')}: the train split holds only action {ACTIONS[int(present[0])]} "
                        f"({len(data.train_labels)} frames); a policy needs examples of at least two actions")
    if len(data.test_labels) == 0:
        raise DataError(f"{_split_origin(cfg, 'test')}: the test split is empty")
    return data


def load_lane_data(cfg: Mapping[str, Any]) -> LaneData:
    """The splits for a ``data`` config (see ``configs/data/*.yaml``), checked by :func:`check_splits`."""
    source = cfg.get("source")
    if source not in SOURCES:
        raise DataError(f"data.source: unknown source {source!r}; expected one of {sorted(SOURCES)}")
    return check_splits(SOURCES[source](cfg), cfg)
