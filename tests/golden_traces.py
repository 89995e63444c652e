"""Golden traces of the simulator and the renderer on fixed seeds.

``cases()`` runs a fixed set of closed-loop runs (paper tracks, a procedural track and a
track from pieces; zero, fixed, seeded-distribution latency; the expert, a frame-reading
policy, an always-UP policy and a slowed expert; with and without recorded frames; lap
finished, lost and time-limit endings) and renderer calls, and reduces each to digests of its
exact bytes plus a sparse sample for diagnosis (one data set has every world feature switched
on). ``tests/test_golden.py`` compares them with
``tests/data/golden.json``, so a refactoring that changes one bit of a trace, a decision or a
frame fails.

Record (only when a behaviour change is intended, and say so in the commit)::

    python tests/golden_traces.py --record

Digests of floating-point results hold on one platform only: numpy's SIMD kernels and the BLAS
build chosen for the CPU round the last bit differently (on two x86-64 VMs of this project the
same code gave the same labels, actions, frames of the data sets and trace samples, but other
bytes in poses, projections and probabilities). The fixture therefore keeps one record per
platform (:func:`platform_signature`); ``--record`` replaces the current platform's record and
keeps the others. A case passes when it equals, bit for bit, its record of this platform; on a
platform with no record of its own it must equal some platform's record or, failing that,
agree with one in what does not depend on last-bit rounding (:func:`portable_difference`:
integer outcomes exactly, float samples and metrics within 1e-9 relative).
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from spn_torch.lane import render  # noqa: E402
from spn_torch.lane.sim import (  # noqa: E402
    ExpertPolicy,
    Latency,
    RobotConfig,
    SimConfig,
    SimPolicy,
    SlowPolicy,
    simulate,
)
from spn_torch.lane.sim_tracks import load_track, track_from_pieces  # noqa: E402

FIXTURE = Path(__file__).resolve().parent / "data" / "golden.json"
SAMPLE_EVERY = 97  # trace rows kept in the fixture for a readable diff
#: every world feature switched on: tape, centre lines, patterns, shadows, motion blur, wide camera
WIDE_WORLD = {"centre_line_prob": 0.5, "tape_prob": 0.5, "other_floor_prob": 0.3,
              "floor_patterns": {"plain": 1, "planks": 1, "tiles": 1}, "shadow_count": [0, 2],
              "motion_blur_prob": 0.5, "camera_height_m": [0.08, 0.25], "camera_pitch_deg": [10, 32],
              "camera_roll_deg": [-8, 8], "camera_hfov_deg": [50, 110], "recovery_prob": 0.5}


class DarkerSide(SimPolicy):
    """Steers toward the darker half of the lower image: depends on every rendered pixel."""

    name = "darker_side"

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        g = frames.astype(np.float64).mean(axis=3)[:, 25:, :]
        left, right = g[:, :, :40].mean(axis=(1, 2)), g[:, :, 40:].mean(axis=(1, 2))
        z = np.stack([np.zeros_like(left), (right - left) / 5, (left - right) / 5], 1)
        e = np.exp(z - z.max(1, keepdims=True))
        return e / e.sum(1, keepdims=True)


class AlwaysUp(SimPolicy):
    name = "always_up"
    needs_frame = False

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        return np.array([[1.0, 0.0, 0.0]])


def _digest(arr: Any) -> str:
    a = np.ascontiguousarray(np.asarray(arr))
    h = hashlib.sha256(str((a.dtype.str, a.shape)).encode())
    h.update(a.tobytes())
    return h.hexdigest()[:32]


def _json_digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:32]


def _oval():
    return track_from_pieces({"name": "oval", "lane_width": 0.4, "pieces": [
        {"straight": 0.6}, {"arc": 0.45, "angle": 180}, {"straight": 0.6}, {"arc": 0.45, "angle": 180}]})


def _sim_cases() -> dict[str, Callable[[], Any]]:
    def expert(name: str) -> Callable[[Any], SimPolicy]:
        return lambda tr: ExpertPolicy(tr)

    specs = {
        # name: (track, policy factory, latency, SimConfig, RobotConfig)
        "square_expert_0ms_frames": (lambda: load_track("square"), expert("e"), 0.0,
                                     SimConfig(max_time=2.5, record_frames=True, record_every=4), RobotConfig()),
        "mountain_expert_150ms_sample_frames": (lambda: load_track("mountain"), expert("e"), 0.15,
                                                SimConfig(max_time=8.0, seed=5, appearance="sample", record_frames=True,
                                                          record_every=2), RobotConfig()),
        "figure_eight_expert_distribution": (lambda: load_track("figure_eight"), expert("e"),
                                             Latency("distribution", samples=(0.05, 0.12, 0.3)),
                                             SimConfig(max_time=26.0, seed=2), RobotConfig()),
        "random3_darker_side_100ms": (lambda: load_track("random:3"), lambda tr: DarkerSide(), 0.1,
                                      SimConfig(max_time=7.0, seed=1), RobotConfig()),
        "random4_darker_side_0ms_sample": (lambda: load_track("random:4"), lambda tr: DarkerSide(), 0.0,
                                           SimConfig(max_time=1.5, seed=9, appearance="sample"), RobotConfig()),
        "square_always_up_lost": (lambda: load_track("square"), lambda tr: AlwaysUp(), 0.0,
                                  SimConfig(seed=0), RobotConfig()),
        "mountain_slow_expert_500ms": (lambda: load_track("mountain"), lambda tr: SlowPolicy(ExpertPolicy(tr), 0.0005),
                                       0.5, SimConfig(max_time=30.0, seed=3), RobotConfig()),
        "oval_expert_lap_offset_spin": (_oval, expert("e"), 0.05,
                                        SimConfig(laps=1, start_offset=0.08, start_heading=0.3, initial_action=1,
                                                  seed=4), RobotConfig(inner_ratio=-1.0)),
        "oval_expert_two_laps_frames": (_oval, expert("e"), 0.3,
                                        SimConfig(laps=2, seed=6, record_frames=True, record_every=9,
                                                  frame_period=0.05, dt=0.02, appearance="sample"), RobotConfig()),
    }

    def make(spec):
        track_fn, pol_fn, lat, cfg, robot = spec

        def run():
            tr = track_fn()
            return simulate(tr, pol_fn(tr), lat, cfg, robot)

        return run

    return {name: make(spec) for name, spec in specs.items()}


def _sim_record(result) -> dict[str, Any]:
    m = {k: v for k, v in result.metrics.items() if k not in ("compute_ms_median", "policy")}
    dec = result.decisions
    out = {
        "metrics": m,
        "trace_shape": list(result.trace.shape),
        "trace": _digest(result.trace),
        "trace_sample": result.trace[::SAMPLE_EVERY].tolist(),
        "decisions": {k: _digest(dec[k]) for k in ("t", "effect_t", "probs", "action")},
        "n_frames": len(result.frames),
        "frames": _digest(np.stack(result.frames)) if result.frames else None,
        "frame_info": _json_digest(result.frame_info),
    }
    return out


def _render_cases() -> dict[str, Callable[[], dict[str, Any]]]:
    def batch(track_fn, seed, appearance, overrides=None, n=6):
        def run():
            tr = track_fn()
            rng = np.random.default_rng(seed)
            poses = render.sample_poses(tr, n, rng)
            frames = render.Renderer(tr).render_batch(poses, seed + 1, appearance, overrides)
            return {"frames": _digest(frames), "mean": float(frames.mean())}

        return run

    def dataset(**kw):
        def run():
            frames, labels, info = render.make_dataset(return_info=True, **kw)
            return {"frames": _digest(frames), "labels": labels.tolist(), "poses": _digest(info["poses"]),
                    "track_index": _digest(info["track_index"])}

        return run

    def single():
        tr = render.mountain_track()
        img = render.Renderer(tr).render(tr.pose_at(1.3, 0.05, -0.2), 11, render.Appearance(glare_count=3))
        return {"frames": _digest(img)}

    def expert_labels():
        rng = np.random.default_rng(0)
        out = {}
        for tr in (render.square_track(), render.figure_eight_track(), render.random_track(7)):
            poses = render.sample_poses(tr, 200, rng, lateral_frac=1.2, heading_std=0.6)
            out[tr.name + str(len(out))] = render.expert_actions(tr, poses).tolist()
            s, d, t = tr.project(poses[:, :2], heading=poses[:, 2])
            out[tr.name + str(len(out)) + "_proj"] = _digest(np.stack([s, d, t]))
        return out

    return {
        "render_square_default": batch(render.square_track, 3, render.Appearance()),
        "render_random_sampled": batch(lambda: render.random_track(12), 4, None),
        "render_figure_eight_overrides": batch(render.figure_eight_track, 5, None, {"light": 0.4, "noise_sigma": 0.0}),
        "render_single_mountain": single,
        "dataset_default": dataset(n=48, seed=0, n_tracks=3),
        "dataset_square_overrides": dataset(n=20, seed=2, track=render.square_track(),
                                            overrides={"floor_bgr": (60, 60, 60)}),
        "expert_labels": expert_labels,
        "dataset_wide_world": dataset(n=24, seed=5, n_tracks=2, world=WIDE_WORLD),
    }


def cases() -> dict[str, dict[str, Any]]:
    """Every golden case, computed now: ``{name: record}``."""
    out = {name: _sim_record(run()) for name, run in _sim_cases().items()}
    out.update({name: run() for name, run in _render_cases().items()})
    return out


def first_difference(want: Any, got: Any, path: str = "", portable: bool = False) -> str | None:
    """Where two records first differ (a readable path), or None. ``portable``: skip the
    :data:`FLOAT_DIGESTS` and ``*_proj`` digests and compare floats within 1e-9 relative (see
    :func:`portable_difference`)."""
    if isinstance(want, dict) and isinstance(got, dict):
        for k in sorted(set(want) | set(got)):
            if portable and (k in FLOAT_DIGESTS or k.endswith("_proj")):
                continue
            if k not in want or k not in got:
                return f"{path}.{k}: present in only one"
            d = first_difference(want[k], got[k], f"{path}.{k}", portable)
            if d:
                return d
        return None
    if isinstance(want, list) and isinstance(got, list):
        if len(want) != len(got):
            return f"{path}: length {len(want)} != {len(got)}"
        for i, (a, b) in enumerate(zip(want, got)):
            d = first_difference(a, b, f"{path}[{i}]", portable)
            if d:
                return d
        return None
    same = _close(want, got) if portable else want == got
    return None if same else f"{path}: {want!r} != {got!r}"


#: record fields that are digests of floating-point bytes (or of data drawn from them): platform-bound
FLOAT_DIGESTS = frozenset({"trace", "t", "effect_t", "probs", "frames", "frame_info", "poses"})


def platform_signature() -> str:
    """What decides the last bits of the traces: CPU architecture, numpy version and the SIMD
    extensions it dispatches to, and the BLAS kernel set (e.g. ``x86_64 numpy 2.4.6 simd X86_V3
    blas Haswell``)."""
    config = np.show_config(mode="dicts") or {}
    simd = config.get("SIMD Extensions", {}).get("found", [])
    arch = ""
    try:  # threadpoolctl (scikit-learn's dependency) names the BLAS kernel set chosen for this CPU
        from threadpoolctl import threadpool_info

        arch = ",".join(sorted({str(i.get("architecture")) for i in threadpool_info() if i.get("user_api") == "blas"}))
    except ImportError:
        arch = "unknown"
    return f"{platform.machine()} numpy {np.__version__} simd {','.join(simd) or '-'} blas {arch or '-'}"


def load_records(path: Path = FIXTURE) -> list[dict[str, Any]]:
    """The fixture's records ``[{"platform": signature, "cases": {name: record}}, ...]``."""
    return json.loads(path.read_text())["records"]


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
        return a == b
    if isinstance(a, int) and isinstance(b, int):
        return a == b
    return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))


def portable_difference(want: Any, got: Any, path: str = "") -> str | None:
    """:func:`first_difference` without the :data:`FLOAT_DIGESTS` and ``*_proj`` digests, floats
    within 1e-9 relative: what a case must keep on a platform without a record."""
    return first_difference(want, got, path, portable=True)


def golden_difference(records: list[dict[str, Any]], name: str, got: Any, signature: str) -> str | None:
    """None when case ``name`` computed as ``got`` passes against ``records`` on the platform
    ``signature`` (see the module docstring), else where it differs."""
    own = [r["cases"][name] for r in records if r["platform"] == signature and name in r["cases"]]
    if own:
        return first_difference(own[0], got, f"{name} [record of this platform]")
    kept = [r["cases"][name] for r in records if name in r["cases"]]
    if not kept:
        return f"{name}: no record on any platform"
    if got in kept:
        return None
    diffs = [portable_difference(want, got, name) for want in kept]
    if any(d is None for d in diffs):
        return None
    return f"{diffs[0]} (no record for platform {signature!r}; compared without float digests)"


if __name__ == "__main__":
    if "--record" not in sys.argv:
        sys.exit("usage: python tests/golden_traces.py --record")
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    signature = platform_signature()
    records = [r for r in load_records() if r["platform"] != signature] if FIXTURE.exists() else []
    records.append({"platform": signature, "cases": cases()})
    FIXTURE.write_text(json.dumps({"records": records}, indent=1, sort_keys=True) + "\n")
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes): {len(records)} platform record(s), this one {signature!r}")
