"""Benchmark tables for the probabilistic features (docs/probabilistic.md).

    python benchmarks/bench_probabilistic.py --spn /tmp/prob_spn --cnn /tmp/prob_cnn \
        --extra /tmp/prob_spn_d /tmp/prob_spn_hd [--sim] [--floors 0 0.4 0.5 0.6]

Prints: OOD ROC AUC per shift (SPN log P(x) vs max-softmax), accuracy vs occlusion fraction
(SPN marginalization, SPN mean imputation, CNN zero-filling), ECE per method, and with
``--sim`` the Track 2 closed-loop effect of a confidence floor for each policy: the robot's
rule, :func:`deploy.decision.decide` (argmax action, speed x ``--slow-factor`` while
max P(action | frame) < floor), applied by the simulator through ``SimConfig.decision``
(docs/simulator.md, "The robot's decision rule").
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from probe import format_tables, probe  # noqa: E402


def floor_table(policies: list[str], floors: list[float], seeds: int, laps: int, slow_factor: float) -> str:
    """Track 2 (mountain) runs per policy and confidence floor: finished runs, in-lane %, laps."""
    from deploy.decision import DecisionConfig
    from spn_torch.lane.sim import SimConfig, load_sim_policy, simulate
    from spn_torch.lane.sim_tracks import track2

    track = track2()
    lines = [f"Track 2 (mountain), confidence floor: speed x {slow_factor} while max P < floor", "",
             f"| policy | floor | finished ({seeds} seeds) | in lane % | laps |",
             "|---|---|---|---|---|"]
    for path in policies:
        base = load_sim_policy(str(Path(path) / "policy.pt"), track)  # the robot's loader (deploy.runtime)
        for floor in floors:
            fin, lane, lap = 0, [], []
            decision = DecisionConfig(confidence_floor=floor, slow_factor=slow_factor)
            for seed in range(seeds):
                res = simulate(track, base, 0.0, SimConfig(laps=laps, seed=seed, appearance="sample", decision=decision))
                m = res.metrics
                fin += bool(m.get("finished"))
                lane.append(m["in_lane_pct"])
                lap.append(m["laps"])
            lines.append(f"| {base.name} | {floor:.2f} | {fin}/{seeds} | {sum(lane) / seeds:.1f} | {sum(lap) / seeds:.2f} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spn", default="/tmp/prob_spn")
    ap.add_argument("--cnn", default="/tmp/prob_cnn")
    ap.add_argument("--extra", nargs="*", default=[])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--shift-n", type=int, default=200)
    ap.add_argument("--no-probe", action="store_true", help="only the simulator table")
    ap.add_argument("--sim", action="store_true", help="also run the Track 2 confidence-floor experiment")
    ap.add_argument("--floors", nargs="*", type=float, default=[0.0, 0.5, 0.6, 0.7])
    ap.add_argument("--slow-factor", type=float, default=0.5, help="speed factor below the floor (0 = stop)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--laps", type=int, default=1)
    args = ap.parse_args()
    t0 = time.perf_counter()
    if not args.no_probe:
        res = probe(args.spn, args.cnn or None, args.extra, args.n, args.shift_n, do_insight=False)
        print(format_tables(res))
        print(f"\n(probe: {time.perf_counter() - t0:.0f} s)\n")
    if args.sim:
        t1 = time.perf_counter()
        print(floor_table([p for p in (args.spn, args.cnn) if p], args.floors, args.seeds, args.laps, args.slow_factor))
        print(f"\n(simulator: {time.perf_counter() - t1:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
