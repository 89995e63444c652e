"""Issue 12's driving targets for one trained policy: whole laps in the closed-loop simulator.

    python benchmarks/bench_closed_loop.py RUN_DIR [--seeds 5] [--heldout-seeds 20] \
        [--latencies pi3 0.3] [--kinds blocks polygon] [--heldout-first 0] [--skip-paper] \
        [--confidence-floor 0] [--slow-factor 0.5] [--out bench_closed_loop.json] \
        [--ensemble RUN_DIR2 ...] [--ensemble-rule joint]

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

``--ensemble RUN_DIR2 ...`` drives the ensemble of ``RUN_DIR`` and these runs' policies
(:class:`EnsemblePolicy`): ``joint`` is a sum node with equal weights over the members' joint
distributions, P(y | x) = sum_k P_k(x) P_k(y | x) / sum_k P_k(x) (each member's calibrated
P_k(y | x) and its log P_k(frame)); ``mean`` averages the members' P_k(y | x) with equal weights.
The members run one after the other, so the latency is that of the sum of their ``ms_per_frame``.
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
from spn_torch.lane.sim.policies import RuntimePolicy, SimPolicy  # noqa: E402
from deploy.decision import DecisionConfig  # noqa: E402

import numpy as np  # noqa: E402

ENSEMBLE_RULES = ("joint", "mean")


class EnsemblePolicy(SimPolicy):
    """Equal-weight ensemble of SPN policies for the simulator.

    ``joint``: the sum node over the members' joint distributions, whose posterior is
    ``sum_k softmax_k(log P_k(x)) P_k(y | x)``; ``mean``: ``mean_k P_k(y | x)``.
    ``__call__(frames (1, 45, 80, 3) uint8, poses (1, 3)) -> (1, 3)`` probabilities;
    :meth:`answer` also gives the mixture's log P(frame) ``(1,)`` (log-mean-exp of the members').
    """

    def __init__(self, members: list[SimPolicy], rule: str = "joint") -> None:
        if rule not in ENSEMBLE_RULES:
            raise ValueError(f"--ensemble-rule must be one of {ENSEMBLE_RULES}, got {rule!r}")
        if len(members) < 2:
            raise ValueError("an ensemble needs at least two policies")
        if rule == "joint" and not all(m.has_evidence for m in members):
            raise ValueError("--ensemble-rule joint needs SPN policies (log P(frame)); use mean")
        self.members, self.rule = members, rule
        self.name = f"ensemble{len(members)}-{rule}"
        self.has_evidence = all(m.has_evidence for m in members)
        self.metadata = dict(members[0].metadata)

    def answer(self, frames: np.ndarray | None, poses: np.ndarray, evidence: bool) -> tuple[np.ndarray, np.ndarray | None]:
        need = self.has_evidence and (evidence or self.rule == "joint")
        outs = [m.answer(frames, poses, need) for m in self.members]
        probs = np.stack([np.asarray(p, np.float64) for p, _ in outs])            # (K, batch, 3)
        if not need:
            return probs.mean(0).astype(np.float32), None
        log_px = np.stack([np.asarray(e, np.float64) for _, e in outs])           # (K, batch)
        top = log_px.max(0)
        mix_log_px = top + np.log(np.exp(log_px - top).mean(0))                   # (batch,)
        if self.rule == "joint":
            w = np.exp(log_px - top)
            w /= w.sum(0, keepdims=True)                                          # P(k | x), (K, batch)
            out = (w[..., None] * probs).sum(0)
        else:
            out = probs.mean(0)
        return out.astype(np.float32), (mix_log_px.astype(np.float32) if evidence else None)

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        return self.answer(frames, poses, False)[0]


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
    ap.add_argument("--ensemble", nargs="+", type=Path, default=[],
                    help="more run folders: drive the ensemble of run_dir and these (EnsemblePolicy)")
    ap.add_argument("--ensemble-rule", default="joint", choices=ENSEMBLE_RULES,
                    help="joint: sum node over the joint distributions; mean: average of P(y | x)")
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
    if args.ensemble:
        for run in args.ensemble:
            if not (run / "policy.pt").is_file() or not (run / "metrics.json").is_file():
                print(f"--ensemble {run}: needs policy.pt and metrics.json (a training run folder)", file=sys.stderr)
                return 2
        members = [RuntimePolicy.load(policy, threads=1)]
        for run in args.ensemble:
            members.append(RuntimePolicy.load(run / "policy.pt", threads=1))
            ms += float(json.loads((run / "metrics.json").read_text())["ms_per_frame"])
        try:
            policy = EnsemblePolicy(members, args.ensemble_rule)
        except ValueError as e:
            print(f"--ensemble: {e}", file=sys.stderr)
            return 2
        print(f"{policy.name}: {1 + len(args.ensemble)} policies, {ms:.3f} ms/frame together", flush=True)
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
            res = evaluate(policy if isinstance(policy, SimPolicy) else str(policy), config, device, ms_per_frame=ms)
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
