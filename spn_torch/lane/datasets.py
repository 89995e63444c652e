"""Train/test/validation frames for a run, from the source a ``data`` config names.

Sources: ``synthetic`` (the embedded renderer), ``npy`` (Moraes-Salvatore folder, balanced
seeded draws as in the paper's protocol), ``pi_car`` (the original robot project's recordings)
and ``recording`` (sessions written by ``deploy/record.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from spn_torch.lane.data import DataError, LoadReport, balanced_draw, load_npy_split, load_pi_car_recording
from spn_torch.lane.render import make_dataset

EMPTY_FRAMES = np.zeros((0, 45, 80, 3), np.uint8)
EMPTY_LABELS = np.zeros(0, np.int64)


@dataclass
class LaneData:
    """Frames ``(n, 45, 80, 3)`` uint8 BGR and labels ``(n,)`` int64 per split."""

    source: str
    train_frames: np.ndarray
    train_labels: np.ndarray
    test_frames: np.ndarray
    test_labels: np.ndarray
    valid_frames: np.ndarray = field(default_factory=lambda: EMPTY_FRAMES)
    valid_labels: np.ndarray = field(default_factory=lambda: EMPTY_LABELS)
    skipped: list[dict[str, str]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """Sizes, label counts and skipped items, for metrics.json."""

        def counts(y: np.ndarray) -> list[int]:
            return np.bincount(np.asarray(y, dtype=np.int64), minlength=3).tolist()

        return {
            "source": self.source,
            "n_train": int(len(self.train_labels)),
            "n_test": int(len(self.test_labels)),
            "n_valid": int(len(self.valid_labels)),
            "train_label_counts": counts(self.train_labels),
            "valid_label_counts": counts(self.valid_labels),
            "test_label_counts": counts(self.test_labels),
            "skipped_count": len(self.skipped),
            "skipped": self.skipped[:100],
        }


def _require(cfg: Mapping[str, Any], key: str) -> Any:
    value = cfg.get(key)
    if value is None or value == "???":
        raise DataError(f"data.{key} is required for data source {cfg.get('source')!r}")
    return value


def _synthetic(cfg: Mapping[str, Any]) -> LaneData:
    seed = int(cfg.get("seed", 0))
    tracks = int(cfg.get("tracks", 8))
    # disjoint seeds give disjoint procedural tracks for train, test and validation
    train = make_dataset(int(cfg.get("n_train", 500)), seed=seed * 3 + 1, n_tracks=tracks)
    test = make_dataset(int(cfg.get("n_test", 500)), seed=seed * 3 + 2, n_tracks=tracks)
    n_valid = int(cfg.get("n_valid", 0) or 0)
    valid = make_dataset(n_valid, seed=seed * 3 + 3, n_tracks=tracks) if n_valid else (EMPTY_FRAMES, EMPTY_LABELS)
    return LaneData("synthetic", *train, *test, *valid)


def _draw(frames: np.ndarray, labels: np.ndarray, n: Any, seed: int) -> tuple[np.ndarray, np.ndarray]:
    if n is None:
        return np.asarray(frames), labels
    idx = np.sort(balanced_draw(labels, int(n), seed))
    return np.asarray(frames[idx]), labels[idx]


def _npy(cfg: Mapping[str, Any]) -> LaneData:
    root = Path(_require(cfg, "dir"))
    seed = int(cfg.get("seed", 0))
    train = _draw(*load_npy_split(root, "train"), cfg.get("n_train", 500), seed)
    test = _draw(*load_npy_split(root, "test"), cfg.get("n_test", 500), seed + 1)
    n_valid = int(cfg.get("n_valid", 0) or 0)
    valid = _draw(*load_npy_split(root, "valid"), n_valid, seed + 2) if n_valid else (EMPTY_FRAMES, EMPTY_LABELS)
    return LaneData("npy", *train, *test, *valid)


def _split(source: str, frames: np.ndarray, labels: np.ndarray, report: LoadReport, cfg: Mapping[str, Any]) -> LaneData:
    if len(labels) == 0:
        raise DataError(f"{cfg.get('dir')}: no usable frames ({report.n_skipped} skipped)")
    rng = np.random.default_rng(int(cfg.get("seed", 0)))
    perm = rng.permutation(len(labels))
    n_test = int(round(float(cfg.get("test_fraction", 0.3)) * len(labels)))
    n_valid = min(int(cfg.get("n_valid", 0) or 0), len(labels) - n_test - 1)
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


def load_lane_data(cfg: Mapping[str, Any]) -> LaneData:
    """The splits for a ``data`` config (see ``configs/data/*.yaml``)."""
    source = cfg.get("source")
    if source not in SOURCES:
        raise DataError(f"data.source: unknown source {source!r}; expected one of {sorted(SOURCES)}")
    return SOURCES[source](cfg)
