"""Closed-loop lane-following simulator (see docs/simulator.md).

    python simulate.py --policy path/to/policy.pt --track square --latency 0.15 --out sim_out
    python simulate.py run --policy expert --track mountain --latency measured*pi3
    python simulate.py sweep --policy runs/a/policy.pt --policy runs/b/policy.pt --latencies 0,0.1,0.2,0.4,0.7
    python simulate.py table4 --runs multirun/2024-01-01/12-00-00 --device pi3
    python simulate.py choose --runs multirun/... --device pi3        # by the closed-loop score
    python simulate.py choose --runs multirun/... --sweep-json sim_sweep/latency_sweep.json --device pi3
    python simulate.py dagger --track mountain --iterations 2

``run`` is the default subcommand. Exit status: 0 ok, 1 the policy failed (message printed and
recorded in report.json), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from spn_torch.lane.sim import Latency, RobotConfig, SimConfig
from spn_torch.lane.sim_tracks import PAPER_TRACKS, load_track

COMMANDS = ("run", "sweep", "table4", "choose", "dagger")


def _sim_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("simulation")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--laps", type=int, default=1, help="laps to finish (default 1)")
    g.add_argument("--max-time", type=float, default=None, help="time limit in simulated s (default 2 x laps x nominal lap time)")
    g.add_argument("--dt", type=float, default=0.01, help="physics step (s)")
    g.add_argument("--frame-period", type=float, default=1 / 30, help="shortest time between decisions (camera frame, s)")
    g.add_argument("--appearance", choices=("default", "sample"), default="default")
    g.add_argument("--start-offset", type=float, default=0.0, help="lateral start offset (m, left positive)")
    g.add_argument("--no-progress", action="store_true", help="no progress bars on stderr (TQDM_DISABLE=1 also works)")
    r = p.add_argument_group("robot")
    d = RobotConfig()
    r.add_argument("--forward-speed", type=float, default=d.forward_speed, help="m/s of both wheels for UP")
    r.add_argument("--turn-speed", type=float, default=d.turn_speed, help="m/s reference for LEFT/RIGHT")
    r.add_argument("--inner-ratio", type=float, default=d.inner_ratio, help="inner wheel share of the turn speed (2/3)")
    r.add_argument("--outer-ratio", type=float, default=d.outer_ratio, help="outer wheel share of the turn speed (1)")
    r.add_argument("--wheel-base", type=float, default=d.wheel_base, help="m between the wheels")


def _configs(a: argparse.Namespace, **extra) -> dict:
    sim = SimConfig(dt=a.dt, frame_period=a.frame_period, laps=a.laps, max_time=a.max_time, appearance=a.appearance,
                    seed=a.seed, start_offset=a.start_offset, **extra)
    robot = RobotConfig(a.forward_speed, a.turn_speed, a.inner_ratio, a.outer_ratio, a.wheel_base)
    return {"config": sim, "robot": robot}


def cmd_run(a: argparse.Namespace) -> int:
    from spn_torch.lane.progress import simulate_with_progress
    from spn_torch.lane.sim_report import metrics_markdown, write_run_report

    track = load_track(a.track)
    video = None if a.video in ("", "none") else a.video
    kw = _configs(a, record_frames=video is not None, record_every=a.record_every)
    result = simulate_with_progress(track, a.policy, Latency.parse(a.latency), f"{track.name}: {a.policy}",
                                    not a.no_progress, leave=True, **kw)
    paths = write_run_report(result, track, a.out, video=video, trace_plot="trace.png")
    print(metrics_markdown([result.metrics]))
    for p in paths:
        print("wrote", p)
    if not result.ok:
        print(f"error: {result.metrics['error']}", file=sys.stderr)
        return 1
    return 0


def cmd_sweep(a: argparse.Namespace) -> int:
    from spn_torch.lane.studies import latency_sweep, policy_names

    started = time.time()
    policies = policy_names(a.policy)
    lats = [float(x) for x in a.latencies.split(",")]
    res = latency_sweep(policies, lats, a.out, track=a.track, seeds=_seeds(a.seeds), config=_configs(a)["config"],
                        progress=not a.no_progress)
    print((Path(a.out) / "latency_sweep.md").read_text())
    _report_written(a.out, started)
    return 0 if res else 1


def _report_written(out: str, started: float) -> None:
    from spn_torch.lane.progress import report_written, written_since

    report_written(written_since(out, started))


def _seeds(text: str) -> list[int]:
    return [int(s) for s in text.split(",") if s != ""]


def _models(a: argparse.Namespace):
    from spn_torch.lane.studies import collect_models, pick_table4_models

    models, skipped = collect_models(a.runs)
    for s in skipped:
        print(f"skipped {s['path']}: {s['reason']}", file=sys.stderr)
    return models, pick_table4_models(models)


def cmd_table4(a: argparse.Namespace) -> int:
    from spn_torch.lane.studies import device_factor, table4

    started = time.time()
    _, picks = _models(a)
    for role, (m, why) in picks.items():
        print(f"{role}: {m.name} ({why})")
    res = table4({r: m for r, (m, _) in picks.items()}, a.out, device_factor(a.device), a.tracks.split(","),
                 _seeds(a.seeds), _configs(a)["config"], progress=not a.no_progress)
    print(res["markdown"])
    _report_written(a.out, started)
    return 0


def cmd_choose(a: argparse.Namespace) -> int:
    from spn_torch.lane.studies import choose_model, closed_loop_choice, device_factor, latency_sweep

    started = time.time()
    models, picks = _models(a)
    chosen = {r: m for r, (m, _) in picks.items()} if a.table4_models else {m.name: m for m in models}
    if not (a.sweep_json or a.latency_sweep):  # the closed-loop score of metrics.json at the device
        res = closed_loop_choice(chosen, device_factor(a.device or "pi3"), budget=a.budget)
    elif a.sweep_json:
        sweep = json.loads(Path(a.sweep_json).read_text())
    else:
        lats = [float(x) for x in a.latencies.split(",")]
        sweep = latency_sweep({k: m.path for k, m in chosen.items()}, lats, a.out, track=a.track,
                              seeds=_seeds(a.seeds), config=_configs(a)["config"], progress=not a.no_progress)
    if a.sweep_json or a.latency_sweep:
        res = choose_model(sweep, chosen, factor=device_factor(a.device) if a.device else None, budget=a.budget)
    print(res["why"])
    Path(a.out).mkdir(parents=True, exist_ok=True)
    (Path(a.out) / "choice.json").write_text(json.dumps(res, indent=2))
    _report_written(a.out, started)
    return 0 if res["choice"] else 1


def cmd_dagger(a: argparse.Namespace) -> int:
    from spn_torch.lane.studies import dagger, train_config

    started = time.time()
    overrides: dict = {"data": {"n_train": a.n_train, "n_test": a.n_test}, "seed": a.seed}
    if a.epochs is not None:
        overrides["weights" if a.model == "spn" else "model"] = {"epochs": a.epochs}
    cfg = train_config(overrides, preprocess=a.preprocess, structure=a.structure, weights=a.weights, model=a.model)
    sim = SimConfig(appearance="sample", max_time=a.max_time)
    res = dagger(cfg, a.out, track=a.track, iterations=a.iterations, latency=a.latency_s,
                 collect_seeds=_seeds(a.collect_seeds), eval_seeds=_seeds(a.eval_seeds), config=sim,
                 progress=not a.no_progress)
    print(res["markdown"])
    _report_written(a.out, started)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="drive one policy once (report, video, trace)")
    r.add_argument("--policy", default="expert", help="policy.pt path or 'expert'")
    r.add_argument("--track", default="square", help="square | figure_eight | mountain | random:SEED | file.json")
    r.add_argument("--latency", default="0", help="seconds, measured[*pi3|*F], live[*F] or dist:FILE.json")
    r.add_argument("--out", default="sim_out", help="report folder")
    r.add_argument("--video", default="run.gif", help="run.gif / run.mp4 / none")
    r.add_argument("--record-every", type=int, default=2, help="keep every n-th decision frame in the video")
    _sim_args(r)
    r.set_defaults(func=cmd_run)
    s = sub.add_parser("sweep", help="in-lane %% against latency")
    s.add_argument("--policy", action="append", required=True, help="policy.pt or 'expert' (repeat)")
    s.add_argument("--track", default="figure_eight")
    s.add_argument("--latencies", default="0,0.05,0.1,0.2,0.3,0.5,0.7")
    s.add_argument("--seeds", default="0")
    s.add_argument("--out", default="sim_sweep")
    _sim_args(s)
    s.set_defaults(func=cmd_sweep)
    for name, fn, hlp in (("table4", cmd_table4, "the paper's Table 4 from a Table 2 sweep"),
                          ("choose", cmd_choose, "pick the model that drives best on a device")):
        t = sub.add_parser(name, help=hlp)
        t.add_argument("--runs", action="append", required=True, help="sweep or run folder with metrics.json (repeat)")
        t.add_argument("--device", default="pi3" if name == "table4" else None, help="pi3 | desktop | factor")
        t.add_argument("--seeds", default="0")
        t.add_argument("--out", default=f"sim_{name}")
        if name == "table4":
            t.add_argument("--tracks", default=",".join(PAPER_TRACKS))
        else:
            t.add_argument("--budget", type=float, default=None, help="latency budget (s)")
            t.add_argument("--sweep-json", default=None, help="choose by a latency_sweep.json instead of the closed-loop score")
            t.add_argument("--latency-sweep", action="store_true",
                           help="choose by a latency sweep on --track (--latencies) instead of the closed-loop score")
            t.add_argument("--latencies", default="0,0.05,0.1,0.2,0.3,0.5,0.7")
            t.add_argument("--track", default="figure_eight")
            t.add_argument("--table4-models", action="store_true", help="only the three Table 4 picks")
        _sim_args(t)
        t.set_defaults(func=fn)
    d = sub.add_parser("dagger", help="data aggregation on a track")
    d.add_argument("--track", default="mountain")
    d.add_argument("--iterations", type=int, default=2)
    d.add_argument("--latency-s", type=float, default=0.0)
    d.add_argument("--model", default="spn", help="spn | dfn | cnn (configs/model)")
    d.add_argument("--epochs", type=int, default=None, help="override the weight-learning epochs")
    d.add_argument("--preprocess", default="q4")
    d.add_argument("--structure", default="learnspn")
    d.add_argument("--weights", default="hd")
    d.add_argument("--n-train", type=int, default=500)
    d.add_argument("--n-test", type=int, default=500)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--max-time", type=float, default=None)
    d.add_argument("--collect-seeds", default="10,11")
    d.add_argument("--eval-seeds", default="0,1")
    d.add_argument("--out", default="sim_dagger")
    d.add_argument("--no-progress", action="store_true", help="no progress lines and bars on stderr")
    d.set_defaults(func=cmd_dagger)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0] not in COMMANDS and argv[0] not in ("-h", "--help")):
        argv = ["run"] + argv
    a = build_parser().parse_args(argv)
    try:
        return a.func(a)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
