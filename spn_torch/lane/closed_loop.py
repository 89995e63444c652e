"""The closed-loop score of a policy: how it drives, not how it classifies (docs/simulator.md).

A policy drives the paper's three tracks and held-out procedural tracks (``KIND:SEED``, seeded
apart from every training track; ``blocks`` and ``polygon`` have sharp corners) at the
decision latency of a target device (:class:`DeviceConfig`: a factor times the policy's
measured ms/frame, or a fixed latency), deciding through the robot's own rule
(:func:`deploy.decision.decide`). Every run reports whether it *finished* (its distance or laps
without leaving the lane) and the fraction of time it spent *in the lane*; the **score** is
the in-lane fraction over all runs. :func:`closed_loop_metrics` is what a training run calls:
it never raises -- a policy error, a bad setting or the wall-clock limit is recorded as
``status: failed`` with the ``error``.

Held-out seeds below :data:`TUNING_SEEDS` are evaluation tracks; tune anything (world ranges,
DAgger settings) on seeds from :data:`TUNING_SEEDS` on, never on the evaluation seeds.
"""

from __future__ import annotations

import logging
import math
import time
import traceback
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from deploy.decision import DecisionConfig
from spn_torch.lane.run_settings import settings_from_mapping
from spn_torch.lane.sim import PolicyError, SimConfig, SimResult, Simulation, failed_result, load_sim_policy
from spn_torch.lane.sim_tracks import PAPER_TRACKS, load_track, sharpest_turn_s
from spn_torch.lane.world.track import Track
from spn_torch.lane.world.procedural import KINDS

log = logging.getLogger(__name__)
DEVICE_DIR = Path(__file__).resolve().parents[2] / "configs" / "device"
TUNING_SEEDS = 1000  # held-out seeds >= this are for tuning; below it for evaluation
GROUPS = ("paper", "heldout")


@dataclass(frozen=True)
class DeviceConfig:
    """The target device's decision latency: ``latency_factor`` x the policy's measured
    ms/frame (``pi3``: 4.0, the paper's Table 3 ratio) or a fixed ``latency_s`` -- exactly one
    of the two is set. ``frame_period_s``: the camera's frame interval, the shortest time
    between decisions."""

    name: str = "pi3"
    latency_factor: float | None = 4.0
    latency_s: float | None = None
    frame_period_s: float = 1 / 30

    def __post_init__(self) -> None:
        if (self.latency_factor is None) == (self.latency_s is None):
            raise ValueError(f"latency_factor / latency_s: set exactly one (got {self.latency_factor!r} and "
                             f"{self.latency_s!r})")
        for key in ("latency_factor", "latency_s"):
            v = getattr(self, key)
            if v is not None and not _number(v, 0.0):
                raise ValueError(f"{key} must be a number >= 0, got {v!r}")
        if not _number(self.frame_period_s, 1e-9):
            raise ValueError(f"frame_period_s must be a positive number of seconds, got {self.frame_period_s!r}")

    def latency(self, ms_per_frame: float | None) -> float:
        """Decision latency (s) of a policy that takes ``ms_per_frame`` ms here (one thread)."""
        if self.latency_s is not None:
            return float(self.latency_s)
        if ms_per_frame is None or not _number(ms_per_frame, 0.0):
            raise ValueError(f"device {self.name!r} scales the measured ms/frame, but it is {ms_per_frame!r}")
        return float(self.latency_factor) * float(ms_per_frame) / 1e3

    def describe(self, ms_per_frame: float | None) -> str:
        if self.latency_s is not None:
            return f"{self.name}: fixed {self.latency_s * 1e3:.0f} ms"
        return f"{self.name}: {self.latency_factor:g} x {ms_per_frame:.2f} ms/frame"


@dataclass(frozen=True)
class ClosedLoopConfig:
    """What a closed-loop evaluation drives (the ``closed_loop`` block of ``configs/config.yaml``).

    ``tracks``: named tracks or track files (group ``paper``); ``heldout_kinds`` x
    ``heldout_seeds``: procedural tracks ``KIND:SEED`` (group ``heldout``; kinds ``world``,
    ``smooth``, ``blocks``, ``polygon``, ``wavy``); ``seeds``: simulation seeds per track (frame
    noise); ``distance_m``: metres driven per run (None: ``laps`` whole laps); ``start`` (for
    ``tracks``) and ``heldout_start`` (for the held-out ones): ``zero`` (the track's own start)
    or ``sharpest`` (``lead_m`` metres before the track's sharpest turn, so that a short run
    contains its hardest corner, offset ``start_offset_frac`` of the half lane towards the
    inside of that turn: a centred start hid corner failures that a slightly off-centre
    approach shows); ``appearance``
    ``default`` or ``sample``; ``timeout_s``: wall-clock limit of the whole evaluation;
    ``decision``: the robot's decision rule settings."""

    enabled: bool = True
    tracks: tuple[str, ...] = PAPER_TRACKS
    heldout_kinds: tuple[str, ...] = ("blocks", "polygon")
    heldout_seeds: tuple[int, ...] = (0,)
    seeds: tuple[int, ...] = (0,)
    distance_m: float | None = 0.8
    laps: int = 1
    start: str = "sharpest"
    heldout_start: str = "sharpest"
    lead_m: float = 0.3
    start_offset_frac: float = 0.35
    appearance: str = "default"
    timeout_s: float = 120.0
    decision: DecisionConfig = DecisionConfig()

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"enabled must be true or false, got {self.enabled!r}")
        for key in ("tracks", "heldout_kinds", "heldout_seeds", "seeds"):
            if not isinstance(getattr(self, key), tuple):
                raise ValueError(f"{key} must be a list, got {getattr(self, key)!r}")
        bad = [k for k in self.heldout_kinds if k not in ("world", *KINDS)]
        if bad:
            raise ValueError(f"heldout_kinds: unknown kind(s) {bad}; known: {['world', *KINDS]}")
        for key in ("heldout_seeds", "seeds"):
            if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in getattr(self, key)):
                raise ValueError(f"{key} must be integers >= 0, got {list(getattr(self, key))}")
        if not self.seeds:
            raise ValueError("seeds must name at least one simulation seed")
        if self.distance_m is not None and not _number(self.distance_m, 1e-9):
            raise ValueError(f"distance_m must be a positive number of metres or null, got {self.distance_m!r}")
        if isinstance(self.laps, bool) or not isinstance(self.laps, int) or self.laps < 1:
            raise ValueError(f"laps must be an integer >= 1, got {self.laps!r}")
        for key in ("start", "heldout_start"):
            if getattr(self, key) not in ("zero", "sharpest"):
                raise ValueError(f"{key} must be 'zero' or 'sharpest', got {getattr(self, key)!r}")
        if not _number(self.lead_m, 0.0):
            raise ValueError(f"lead_m must be a number of metres >= 0, got {self.lead_m!r}")
        if not (_number(self.start_offset_frac, 0.0) and self.start_offset_frac <= 0.9):
            raise ValueError(f"start_offset_frac must be a number in [0, 0.9] (a fraction of the half lane), got "
                             f"{self.start_offset_frac!r}")
        if self.appearance not in ("default", "sample"):
            raise ValueError(f"appearance must be 'default' or 'sample', got {self.appearance!r}")
        if not _number(self.timeout_s, 1e-9):
            raise ValueError(f"timeout_s must be a positive number of seconds, got {self.timeout_s!r}")
        if not isinstance(self.decision, DecisionConfig):
            raise ValueError(f"decision must be a mapping of DecisionConfig fields, got {self.decision!r}")

    def track_specs(self) -> list[tuple[str, str]]:
        """``(track spec, group)`` in driving order: the named tracks, then the held-out ones."""
        return [(t, "paper") for t in self.tracks] + [
            (f"{kind}:{seed}", "heldout") for kind in self.heldout_kinds for seed in self.heldout_seeds]

    def sim_config(self, device: DeviceConfig, track: Track, group: str) -> SimConfig:
        """The simulator settings of a run on ``track`` of ``group`` (seed 0)."""
        where = self.start if group == "paper" else self.heldout_start
        offset = 0.0
        if where == "zero":
            start = 0.0
        else:
            corner = sharpest_turn_s(track)
            start = (corner - self.lead_m) % track.length
            offset = self.start_offset_frac * track.lane_width / 2 * turn_sign(track, corner)
        return SimConfig(laps=self.laps, distance=self.distance_m, appearance=self.appearance, start_s=start,
                         start_offset=offset,
                         frame_period=device.frame_period_s, decision=self.decision,
                         policy_timeout=min(60.0, self.timeout_s))


def turn_sign(track: Track, s: float, half_window: float = 0.15) -> float:
    """+1 where the centreline turns left about arc length ``s`` (m), -1 where it turns right."""
    h = track.pose_at(np.array([s - half_window, s + half_window]) % track.length)[:, 2]
    return 1.0 if math.sin(h[1] - h[0]) >= 0 else -1.0


def _number(v: Any, low: float) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= low


def load_device(spec: str | Mapping[str, Any] | DeviceConfig | None) -> DeviceConfig:
    """A :class:`DeviceConfig` from a mapping (the ``device`` config group), a name of a file in
    ``configs/device/`` (``pi3``, ``fixed150``) or a number (a factor on ms/frame)."""
    if spec is None or isinstance(spec, (DeviceConfig, Mapping)):
        return settings_from_mapping(DeviceConfig, spec, "device")
    text = str(spec)
    path = DEVICE_DIR / f"{text}.yaml"
    if path.is_file():
        import yaml

        return settings_from_mapping(DeviceConfig, yaml.safe_load(path.read_text()) or {}, f"{path}")
    try:
        return DeviceConfig(name=f"x{float(text):g}", latency_factor=float(text))
    except ValueError:
        known = sorted(p.stem for p in DEVICE_DIR.glob("*.yaml"))
        raise ValueError(f"device {text!r}: expected one of {known} (configs/device/) or a factor") from None


def _run_record(spec: str, group: str, seed: int, r: SimResult) -> dict[str, Any]:
    m = r.metrics
    return {"track": spec, "group": group, "seed": seed, "status": m.get("status"),
            "finished": bool(m.get("finished")), "in_lane": float(m.get("in_lane_pct", 0.0)) / 100.0,
            "start_s": m.get("config", {}).get("start_s"), "start_offset_m": m.get("config", {}).get("start_offset"),
            "progress_m": m.get("progress_m"), "off_lane_events": m.get("off_lane_events"),
            "lost": m.get("lost"), "error": m.get("error")}


def summarize(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Finished and in-lane fractions over ``runs`` (a failed run counts as not finished, 0 in lane)."""
    ok = [r for r in runs if r["status"] == "ok"]
    return {"runs": len(runs), "failed": len(runs) - len(ok),
            "finished": float(np.mean([r["finished"] for r in runs])) if runs else None,
            "in_lane": float(np.mean([r["in_lane"] if r["status"] == "ok" else 0.0 for r in runs])) if runs else None,
            "errors": sorted({r["error"] for r in runs if r.get("error")})}


def evaluate(policy: Any, config: ClosedLoopConfig = ClosedLoopConfig(), device: DeviceConfig = DeviceConfig(),
             ms_per_frame: float | None = None, threads: int | None = 1) -> dict[str, Any]:
    """Drive ``policy`` (a ``policy.pt`` / ``policy.npz`` path, ``"expert"`` or a
    :class:`~spn_torch.lane.sim.SimPolicy`) on every track of ``config`` at ``device``'s latency.

    ``threads``: torch threads while it drives (the measured ms/frame is one thread's).
    Returns the record described in docs/simulator.md ("Closed-loop score"); raises only for
    bad arguments (a track that does not load, ``ms_per_frame`` missing for a factor device)."""
    start = time.perf_counter()
    latency = device.latency(ms_per_frame)
    out: dict[str, Any] = {"status": "ok", "error": None, "score": None, "device": asdict(device),
                           "ms_per_frame": ms_per_frame, "latency_s": latency, "describe": device.describe(ms_per_frame),
                           "config": asdict(config)}
    tracks = {}
    for spec, _ in config.track_specs():
        try:
            tracks[spec] = load_track(spec)
        except ValueError as exc:  # TrackError is a ValueError too
            raise ValueError(f"closed_loop tracks: {exc}") from None
    runs: list[dict[str, Any]] = []
    loaded = None
    with _torch_threads(threads):
        for spec, group in config.track_specs():
            for seed in config.seeds:
                left = config.timeout_s - (time.perf_counter() - start)
                if left <= 0:
                    runs.append(_run_record(spec, group, seed, failed_result("not run: closed_loop.timeout_s reached",
                                                                             timed_out=True)))
                    continue
                track = tracks[spec]
                if loaded is None or str(policy) == "expert":
                    try:
                        loaded = load_sim_policy(policy, track)
                    except PolicyError as exc:
                        out.update(status="failed", error=str(exc), seconds=time.perf_counter() - start)
                        return out
                sim = Simulation(track, loaded, latency, replace(config.sim_config(device, track, group), seed=seed))
                runs.append(_run_record(spec, group, seed, sim.run(wall_limit=left)))
    out["runs"] = runs
    out["tracks"] = {spec: {"group": group, **summarize([r for r in runs if r["track"] == spec])}
                     for spec, group in config.track_specs()}
    for group in GROUPS:
        out[group] = summarize([r for r in runs if r["group"] == group])
    out["overall"] = summarize(runs)
    out["score"] = out["overall"]["in_lane"]
    failed = [r for r in runs if r["status"] != "ok"]
    if failed:
        out.update(status="failed", error=f"{len(failed)} of {len(runs)} runs failed: " + "; ".join(
            out["overall"]["errors"])[:500])
    out["seconds"] = time.perf_counter() - start
    return out


class _torch_threads:
    """Context: torch's intra-op threads set to ``n`` (None: unchanged), restored on exit."""

    def __init__(self, n: int | None) -> None:
        self.n, self.saved = n, None

    def __enter__(self) -> None:
        if self.n:
            import torch

            self.saved = torch.get_num_threads()
            torch.set_num_threads(self.n)

    def __exit__(self, *exc: Any) -> None:
        if self.saved is not None:
            import torch

            torch.set_num_threads(self.saved)


def log_scalars(writer: Any, result: Mapping[str, Any], prefix: str = "closed_loop", step: int = 0) -> None:
    """TensorBoard scalars of a closed-loop record: score, finished/in-lane per group and track."""
    if writer is None or result.get("score") is None:
        return
    writer.add_scalar(f"{prefix}/score", result["score"], step)
    for group in (*GROUPS, "overall"):
        if result.get(group, {}).get("runs"):
            writer.add_scalar(f"{prefix}/{group}_finished", result[group]["finished"], step)
            writer.add_scalar(f"{prefix}/{group}_in_lane", result[group]["in_lane"], step)
    for spec, row in result.get("tracks", {}).items():
        writer.add_scalar(f"{prefix}/in_lane/{spec.replace(':', '_')}", row["in_lane"], step)


def closed_loop_metrics(policy_path: str | Path, cfg: Mapping[str, Any], ms_per_frame: float | None,
                        writer: Any = None, step: int = 0) -> dict[str, Any]:
    """The ``closed_loop`` entry of a run's metrics.json: :func:`evaluate` with the run config's
    ``closed_loop`` block and ``device`` group (defaults where absent). Never raises: any
    failure is returned as ``{"status": "failed", "error": ...}`` and logged."""
    start = time.perf_counter()
    try:
        config = settings_from_mapping(ClosedLoopConfig, cfg.get("closed_loop"), "closed_loop")
        if not config.enabled:
            return {"status": "disabled", "error": None}
        device = load_device(cfg.get("device"))
        result = evaluate(str(policy_path), config, device, ms_per_frame)
        log_scalars(writer, result, step=step)
    except Exception as exc:  # noqa: BLE001 - the training run that made the policy must not fail here
        log.warning("closed-loop evaluation failed: %s: %s", type(exc).__name__, exc)
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(),
                "seconds": time.perf_counter() - start}
    if result["status"] != "ok":
        log.warning("closed-loop evaluation: %s", result["error"])
    return result


def score_line(result: Mapping[str, Any]) -> str:
    """One line for logs: score, finished and in-lane per group, or the error."""
    if result.get("score") is None:
        return f"closed loop {result.get('status')}: {result.get('error')}"
    parts = [f"{g} finished {result[g]['finished']:.0%} in lane {result[g]['in_lane']:.0%}"
             for g in GROUPS if result.get(g, {}).get("runs")]
    return f"closed loop score {result['score']:.3f} ({'; '.join(parts)}) at {result['describe']}"
