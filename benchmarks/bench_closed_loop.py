"""Issue 12's driving targets for one trained policy: whole laps in the closed-loop simulator.

    python benchmarks/bench_closed_loop.py RUN_DIR [--seeds 5] [--heldout-seeds 20] \
        [--latencies pi3 0.3] [--kinds blocks polygon] [--heldout-first 0] [--skip-paper] \
        [--confidence-floor 0] [--slow-factor 0.5] [--out bench_closed_loop.json]

``RUN_DIR`` is a training run folder (``policy.pt`` + ``metrics.json``; the device ``pi3``
scales the ``ms_per_frame`` measured there). For each latency (``pi3``, another device file of
``configs/device/`` or a fixed number of seconds): one whole lap of each paper track per
simulation seed ``0 .. seeds-1`` from the track's start, then one lap of each held-out
procedural track ``KIND:SEED`` for ``SEED`` in ``heldout-first .. heldout-first + heldout-seeds - 1``.
Seeds below ``spn_torch.lane.closed_loop.TUNING_SEEDS`` (1000) are evaluation tracks, never
used for tuning: tune with ``--heldout-first 1000`` (and ``--skip-paper``, since the paper
tracks are reported targets). ``--confidence-floor`` / ``--slow-factor`` set the decision
rule (:class:`deploy.decision.DecisionConfig`; defaults: the main job's). Prints one line per
latency and group and a markdown table; writes every run's record to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spn_torch.lane.closed_loop import ClosedLoopConfig, DeviceConfig, evaluate, load_device  # noqa: E402
from spn_torch.lane.sim_tracks import PAPER_TRACKS  # noqa: E402
from deploy.decision import DecisionConfig  # noqa: E402


def device_of(spec: str) -> DeviceConfig:
    """``pi3`` / ``fixed150`` (configs/device/) or a fixed latency in seconds (``0.3``)."""
    try:
        seconds = float(spec)
    except ValueError:
        return load_device(spec)
    return DeviceConfig(name=f"fixed{seconds * 1e3:.0f}", latency_factor=None, latency_s=seconds)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--seeds", type=int, default=5, help="simulation seeds per paper track")
    ap.add_argument("--heldout-seeds", type=int, default=20, help="procedural tracks per kind")
    ap.add_argument("--heldout-first", type=int, default=0,
                    help="first held-out seed (>= 1000: tuning tracks; below: evaluation tracks)")
    ap.add_argument("--skip-paper", action="store_true", help="drive only the held-out tracks")
    ap.add_argument("--kinds", nargs="+", default=["blocks", "polygon"])
    ap.add_argument("--latencies", nargs="+", default=["pi3", "0.3"])
    ap.add_argument("--timeout", type=float, default=3600.0, help="wall-clock limit per evaluation (s)")
    ap.add_argument("--confidence-floor", type=float, default=0.0,
                    help="decision rule: below this max probability the speed is scaled by --slow-factor (0 = off)")
    ap.add_argument("--slow-factor", type=float, default=0.5, help="decision rule: speed scale while unsure")
    ap.add_argument("--out", type=Path, default=Path("bench_closed_loop.json"))
    args = ap.parse_args(argv)
    try:
        decision = DecisionConfig(confidence_floor=args.confidence_floor, slow_factor=args.slow_factor)
    except ValueError as e:
        print(f"--confidence-floor / --slow-factor: {e}", file=sys.stderr)
        return 2
    policy = args.run_dir / "policy.pt"
    metrics_path = args.run_dir / "metrics.json"
    if not policy.is_file() or not metrics_path.is_file():
        print(f"{args.run_dir}: needs policy.pt and metrics.json (a training run folder)", file=sys.stderr)
        return 2
    ms = float(json.loads(metrics_path.read_text())["ms_per_frame"])
    if args.heldout_first < 0:
        print(f"--heldout-first must be >= 0, got {args.heldout_first}", file=sys.stderr)
        return 2
    paper = ClosedLoopConfig(tracks=() if args.skip_paper else PAPER_TRACKS, heldout_kinds=(), seeds=tuple(range(args.seeds)), distance_m=None, laps=1,
                             start="zero", timeout_s=args.timeout, decision=decision)
    heldout = ClosedLoopConfig(tracks=(), heldout_kinds=tuple(args.kinds), heldout_seeds=tuple(range(args.heldout_first, args.heldout_first + args.heldout_seeds)),
                               seeds=(0,), distance_m=None, laps=1, heldout_start="zero", timeout_s=args.timeout, decision=decision)
    results, rows = {}, []
    if decision != DecisionConfig():
        print(f"decision rule: confidence_floor {decision.confidence_floor}, slow_factor {decision.slow_factor}", flush=True)
    for spec in args.latencies:
        device = device_of(spec)
        for group, config in (("paper", paper), ("heldout", heldout)):
            if not config.track_specs():
                continue
            t0 = time.perf_counter()
            res = evaluate(str(policy), config, device, ms_per_frame=ms)
            results[f"{device.name}/{group}"] = res
            s = res[group]
            per_track = {t: (v["finished"], v["in_lane"]) for t, v in res["tracks"].items()}
            line = (f"{res['describe']} {group}: {s['runs']} runs, finished {s['finished']:.0%}, in lane "
                    f"{s['in_lane']:.1%}, failed {s['failed']} ({time.perf_counter() - t0:.0f} s)")
            print(line, flush=True)
            rows.append((res["describe"], group, s, per_track))
            args.out.write_text(json.dumps(results, indent=1, default=str))
    print("\n| latency | tracks | runs | finished | in lane | per track (finished / in lane) |\n|---|---|---|---|---|---|")
    for describe, group, s, per_track in rows:
        tracks = "; ".join(f"{t} {f:.0%}/{i:.0%}" for t, (f, i) in per_track.items()) if group == "paper" else (
            "not finished: " + ", ".join(t for t, (f, _) in per_track.items() if f < 1) or "all finished")
        print(f"| {describe} | {group} | {s['runs']} | {s['finished']:.0%} | {s['in_lane']:.1%} | {tracks} |")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
