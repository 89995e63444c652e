"""DAgger in the main job: drive the policy, label the states it visited with the expert, retrain.

``train.py dagger.iterations=N`` (the ``dagger`` block of ``configs/config.yaml``): after the
policy is trained and exported, each iteration

1. drives the current policy on the training tracks (``dagger.tracks: train``, the run's own
   procedural tracks for ``data=synthetic``; or named tracks) in the simulator at the target
   device's latency (``device``), through the robot's decision rule;
2. takes the pose of every decision (the states the policy itself reached, including the ones
   just before it lost the lane), keeps ``frames_per_iteration`` of them at random, renders
   them with the training world's appearances (:func:`label_and_render`) and labels them with
   the expert (:func:`expert_actions` on the true pose);
3. adds them to the training frames and retrains with the same config (the aggregate is
   written as an ``npy`` data set under ``dagger/dataK/``; the test and validation splits
   stay the original ones) through ``train``, the pipeline's own ``run``;
4. records the new policy's accuracy and closed-loop score (metrics.json ``dagger`` and
   TensorBoard ``dagger/*``).

The last iteration's policy becomes the run's ``policy.pt`` (the first one is kept in
``dagger/iter0/``). A failing iteration is recorded (``dagger.error``) and the last good policy
stays; DAgger never fails the training run.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from spn_torch.lane.closed_loop import load_device, log_scalars
from spn_torch.lane.run_settings import settings_from_mapping
from spn_torch.lane.sim import SimConfig, Simulation, load_sim_policy
from spn_torch.lane.sim_tracks import load_track
from spn_torch.lane.world.config import WorldConfig
from spn_torch.lane.world.dataset import label_and_render
from spn_torch.lane.world.sampling import split_tracks
from spn_torch.lane.world.track import Track

log = logging.getLogger(__name__)
PRODUCTS = ("policy.pt", "policy.npz", "structure.json")  # what a run exports, copied between folders
#: metrics of an inner training run that describe the run, not its policy
RUN_KEYS = ("config", "status", "total_seconds", "closed_loop")


@dataclass(frozen=True)
class DaggerConfig:
    """The ``dagger`` block: ``iterations`` (0 = off); ``tracks``: ``"train"`` or a list of track
    specs; ``max_tracks`` driven per iteration; ``seeds``: simulation seeds per track;
    ``distance_m`` per run (None: one lap); ``frames_per_iteration`` states added per iteration
    (None: all); ``keep_data``: keep the aggregated data sets ``dagger/dataK/`` (false: deleted
    once their iteration has trained)."""

    iterations: int = 0
    tracks: str | tuple[str, ...] = "train"
    max_tracks: int = 4
    seeds: tuple[int, ...] = (0,)
    distance_m: float | None = 8.0
    frames_per_iteration: int | None = 500
    keep_data: bool = True

    def __post_init__(self) -> None:
        for key, low in (("iterations", 0), ("max_tracks", 1)):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{key} must be an integer >= {low}, got {v!r}")
        if self.tracks != "train" and not (isinstance(self.tracks, tuple) and self.tracks
                                           and all(isinstance(t, str) for t in self.tracks)):
            raise ValueError(f"tracks must be 'train' or a non-empty list of track specs, got {self.tracks!r}")
        if not self.seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in self.seeds):
            raise ValueError(f"seeds must be a non-empty list of integers >= 0, got {self.seeds!r}")
        d = self.distance_m
        if d is not None and (isinstance(d, bool) or not isinstance(d, (int, float)) or not d > 0):
            raise ValueError(f"distance_m must be a positive number of metres or null, got {d!r}")
        n = self.frames_per_iteration
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            raise ValueError(f"frames_per_iteration must be an integer >= 1 or null, got {n!r}")
        if not isinstance(self.keep_data, bool):
            raise ValueError(f"keep_data must be true or false, got {self.keep_data!r}")


def training_tracks(data_cfg: Mapping[str, Any]) -> list[Track]:
    """The procedural tracks of the ``data=synthetic`` training split: the first draws of
    ``make_dataset(seed=3 * data.seed + 1, n_tracks=data.tracks, world=data.world)`` (the
    seeding of :mod:`spn_torch.lane.datasets`, the same :func:`split_tracks`, crossing tracks
    included; a test holds the two together)."""
    if data_cfg.get("source") != "synthetic":
        raise ValueError(f"dagger.tracks=train needs data=synthetic (data.source is {data_cfg.get('source')!r}); "
                         "give dagger.tracks a list of track names instead")
    world = WorldConfig.from_mapping(data_cfg.get("world"), where="data.world")
    rng = np.random.default_rng(int(data_cfg.get("seed", 0)) * 3 + 1)
    return split_tracks(rng, int(data_cfg.get("tracks", 8)), world)


def visited_poses(policy: str, tracks: Sequence[Track], latency: float, config: DaggerConfig,
                  decision: Any, frame_period: float, seed_offset: int = 0) -> list[np.ndarray]:
    """The pose of every decision while ``policy`` drives each track: one ``(n, 3)`` per track."""
    out = []
    for track in tracks:
        poses = []
        pol = load_sim_policy(policy, track)
        for seed in config.seeds:
            cfg = SimConfig(distance=config.distance_m, seed=seed + seed_offset, frame_period=frame_period,
                            decision=decision)
            r = Simulation(track, pol, latency, cfg).run()
            if not r.ok:
                raise RuntimeError(f"DAgger rollout on {track.name}: {r.metrics.get('error')}")
            steps = np.rint(r.decisions["t"] / cfg.dt).astype(np.int64)
            poses.append(r.trace[steps, 1:4])
        out.append(np.concatenate(poses) if poses else np.zeros((0, 3)))
    return out


def relabelled_states(tracks: Sequence[Track], poses: Sequence[np.ndarray], n: int | None, world: WorldConfig,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` (None: all) of the visited ``poses`` at random, rendered with ``world``'s
    appearances and labelled by the expert: frames uint8 ``(m, 45, 80, 3)``, labels ``(m,)``."""
    which = np.concatenate([np.full(len(p), i) for i, p in enumerate(poses)]).astype(np.int64)
    flat = np.concatenate(list(poses)) if len(poses) else np.zeros((0, 3))
    keep = np.sort(rng.permutation(len(flat))[:n]) if n is not None and len(flat) > n else np.arange(len(flat))
    frames, labels = [], []
    for i, track in enumerate(tracks):
        sel = keep[which[keep] == i]
        if len(sel):
            f, y = label_and_render(track, flat[sel], rng, world)
            frames.append(f)
            labels.append(y)
    if not frames:
        return np.zeros((0, 45, 80, 3), np.uint8), np.zeros(0, np.int64)
    return np.concatenate(frames), np.concatenate(labels)


def _inner_config(cfg: Mapping[str, Any], data_dir: Path, n_valid: int) -> dict[str, Any]:
    """The run config retrained on an aggregate written as an npy data set (no nested DAgger)."""
    seed = int(cfg.get("data", {}).get("seed", cfg.get("seed", 0)))
    return {**dict(cfg), "data": {"source": "npy", "dir": str(data_dir), "n_train": None, "n_test": None,
                                  "n_valid": n_valid, "validation_fraction": 0.0, "seed": seed},
            "dagger": {**dict(cfg.get("dagger") or {}), "iterations": 0}, "tensorboard": False, "progress": False}


def _balanced_size(labels: np.ndarray) -> int:
    """The largest class-balanced draw the npy loader can make of ``labels`` (3 x rarest class)."""
    counts = np.bincount(np.asarray(labels, dtype=np.int64), minlength=3)
    return int(3 * counts.min())


def _iteration_row(it: int, n_train: int, n_added: int, metrics: Mapping[str, Any]) -> dict[str, Any]:
    cl = metrics.get("closed_loop") or {}
    return {"iteration": it, "n_train": n_train, "n_added": n_added, "accuracy": metrics.get("accuracy"),
            "ms_per_frame": metrics.get("ms_per_frame"), "closed_loop_status": cl.get("status"),
            "closed_loop_score": cl.get("score"), "closed_loop_finished": (cl.get("overall") or {}).get("finished"),
            "closed_loop": {k: cl.get(k) for k in ("paper", "heldout", "overall", "tracks", "error")}}


def dagger_metrics(cfg: Mapping[str, Any], data: Any, run_dir: str | Path, metrics: Mapping[str, Any], writer: Any,
                   train: Callable[[Mapping[str, Any], Path], Mapping[str, Any]]) -> dict[str, Any]:
    """Run DAgger after the first policy was exported (see the module docstring).

    ``data``: the run's :class:`~spn_torch.lane.datasets.LaneData`; ``metrics``: the run's
    metrics so far (``policy``, ``ms_per_frame``, ``accuracy``, ``closed_loop``); ``train(cfg,
    folder) -> metrics``: trains and exports one policy (the pipeline's ``run``). Returns the
    updates for the run's metrics: ``{}`` when ``dagger.iterations`` is 0, else ``dagger`` (the
    record) and the final policy's own metrics. Never raises."""
    start = time.perf_counter()
    record: dict[str, Any] = {"status": "ok", "error": None, "iterations": []}
    try:
        config = settings_from_mapping(DaggerConfig, cfg.get("dagger"), "dagger")
    except ValueError as exc:
        log.warning("DAgger not run: %s", exc)
        return {"dagger": {**record, "status": "failed", "error": str(exc)}}
    if config.iterations == 0:
        return {}
    run_dir = Path(run_dir)
    root = run_dir / "dagger"
    record["config"] = dataclasses.asdict(config)
    record["iterations"].append(_iteration_row(0, len(data.train_labels), 0, metrics))
    _log(writer, record["iterations"][0], metrics, 0)
    updates: dict[str, Any] = {}
    try:
        device = load_device(cfg.get("device"))
        decision = _decision(cfg)
        data_cfg = cfg.get("data") or {}
        tracks = (training_tracks(data_cfg) if config.tracks == "train" else [load_track(t) for t in config.tracks])
        tracks = tracks[: config.max_tracks]
        world = WorldConfig.from_mapping(data_cfg.get("world"), where="data.world")
        record["tracks"] = [t.name for t in tracks]
        _copy_products(run_dir, root / "iter0")
        x, y = data.train_frames, data.train_labels
        current = dict(metrics)
        for it in range(1, config.iterations + 1):
            latency = device.latency(current.get("ms_per_frame"))
            poses = visited_poses(str(current["policy"]), tracks, latency, config, decision, device.frame_period_s,
                                  seed_offset=100 * it)
            rng = np.random.default_rng([int(cfg.get("seed", 0)), it, 0xDA66])
            fx, fy = relabelled_states(tracks, poses, config.frames_per_iteration, world, rng)
            x, y = np.concatenate([x, fx]), np.concatenate([y, fy])
            current = _retrain(cfg, data, root, it, x, y, train)
            row = _iteration_row(it, len(y), len(fy), current)
            row.update(visited=int(sum(len(p) for p in poses)), latency_s=latency)
            record["iterations"].append(row)
            _log(writer, row, current, it)
            updates = {k: v for k, v in current.items() if k not in RUN_KEYS}
            updates["closed_loop"] = current.get("closed_loop")
            _copy_products(root / f"iter{it}", run_dir)
            if not config.keep_data:
                shutil.rmtree(root / f"data{it}", ignore_errors=True)
    except Exception as exc:  # noqa: BLE001 - the run keeps its last good policy
        log.warning("DAgger stopped: %s: %s", type(exc).__name__, exc)
        record.update(status="failed", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    record["seconds"] = time.perf_counter() - start
    if updates:
        updates.update(policy=str(run_dir / "policy.pt"),
                       policy_arrays=str(run_dir / "policy.npz") if (run_dir / "policy.npz").exists() else None)
    return {**updates, "dagger": record}


def _decision(cfg: Mapping[str, Any]):
    from spn_torch.lane.closed_loop import ClosedLoopConfig

    return settings_from_mapping(ClosedLoopConfig, cfg.get("closed_loop"), "closed_loop").decision


def _retrain(cfg: Mapping[str, Any], data: Any, root: Path, it: int, x: np.ndarray, y: np.ndarray,
             train: Callable[[Mapping[str, Any], Path], Mapping[str, Any]]) -> dict[str, Any]:
    """Write the aggregate ``(x, y)`` with the run's own test / validation splits and retrain."""
    from spn_torch.lane.data import write_npy_dataset

    splits = {"train": (x, y), "test": (data.test_frames, data.test_labels)}
    n_valid = _balanced_size(data.valid_labels) if len(data.valid_labels) else 0
    if n_valid:
        splits["valid"] = (data.valid_frames, data.valid_labels)
    write_npy_dataset(root / f"data{it}", splits)
    out = dict(train(_inner_config(cfg, root / f"data{it}", n_valid), root / f"iter{it}"))
    if out.get("status") != "ok":
        raise RuntimeError(f"iteration {it}: training failed: {out.get('error')}")
    return out


def _copy_products(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for name in PRODUCTS:
        if (src / name).exists():
            shutil.copy2(src / name, dst / name)


def _log(writer: Any, row: Mapping[str, Any], metrics: Mapping[str, Any], it: int) -> None:
    if writer is None:
        return
    for key in ("accuracy", "n_train", "n_added"):
        if row.get(key) is not None:
            writer.add_scalar(f"dagger/{key}", row[key], it)
    log_scalars(writer, metrics.get("closed_loop") or {}, prefix="dagger/closed_loop", step=it)
