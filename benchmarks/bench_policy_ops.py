"""Single-frame latency of the default exported convspn policy, split into its parts.

    python benchmarks/bench_policy_ops.py [--save /tmp/policy_now.pt] [--against old.pt ...]
        [--repeats 300] [--rounds 5] [--set channels=[4,4,4,8] components=4] [--cnn] [--cpu-time]
        [--run RUN_DIR]

Builds the default ``structure=convspn`` network (configs/structure/convspn.yaml; the weights do
not matter for latency: the data initialisation from a few rendered frames) behind
``preprocess=binarize``, exports it like ``train.py`` does (``export_policy``: frozen, scripted)
and times, on one thread, single-frame calls of: the whole policy (``forward``), preprocessing
alone (``policy.preprocess``) and the network alone (``policy.spn.class_scores_from_levels``),
the whole policy also frozen as the robot's loader runs it (``deploy.runtime.frozen_copy``),
plus the number of aten operations per call (``torch.autograd.profiler``, top-level ops only).

``--run RUN_DIR`` builds the current policy from a ``python train.py`` run instead: its trained
network (``structure.json``), its calibration (the temperature and, when the run's
``policy.pt`` has one, the evidence temperature map) and its appearance density, exported by this checkout's code, so a
trained default is timed with this checkout's preprocessing and pass (``--against
RUN_DIR/policy.pt``: the same network as the run's own code exported it).

``--against`` loads other ``policy.pt`` files (e.g. one saved with ``--save`` from an older
checkout: a TorchScript file carries its own code) and times them interleaved with the current
one in ``--rounds`` rounds, so machine load hits all alike. ``--cnn`` adds an untrained
binarized CNN policy (the latency bar of issue 11). Reports median and p10 ms per call.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def convspn_config(overrides: list[str]):
    from spn_torch.tensorized.config import config_from

    raw = yaml.safe_load((ROOT / "configs" / "structure" / "convspn.yaml").read_text())
    for item in overrides:
        key, value = item.split("=", 1)
        raw[key] = yaml.safe_load(value)
    return config_from({k: v for k, v in raw.items() if k not in ("name", "weights")})


def build_policy(overrides: list[str], path: Path) -> torch.jit.ScriptModule:
    """Export the default convspn policy to ``path`` and load it back."""
    from spn_torch.lane.policy import TensorizedPolicy, export_policy, policy_metadata
    from spn_torch.lane.preprocess import Preprocess
    from spn_torch.lane.render import make_dataset
    from spn_torch.tensorized.build import build_convspn

    frames, labels = make_dataset(60, seed=11)[:2]
    pre = Preprocess("binarize")
    levels = pre(torch.from_numpy(frames)).numpy()
    spn = build_convspn(convspn_config(overrides), 45, 80, 2, 3, seed=0, levels=levels, labels=labels)
    policy = TensorizedPolicy(pre, spn, policy_metadata(pre, "spn", {}, structure="convspn", weights="s"))
    export_policy(policy, path, write_arrays=False)
    return torch.jit.load(str(path))


def build_from_run(run: Path, path: Path) -> torch.jit.ScriptModule:
    """Export a run's trained network and calibration (see the module docstring) to ``path``; load it back."""
    from spn_torch.lane.policy import TensorizedPolicy, export_policy, policy_metadata
    from spn_torch.lane.preprocess import Preprocess
    from spn_torch.tensorized.export import load_tensorized

    trained = torch.jit.load(str(run / "policy.pt"))
    pre = Preprocess(trained.preprocess.method, bool(trained.preprocess.legacy_gray))
    spn = load_tensorized(run / "structure.json")
    policy = TensorizedPolicy(pre, spn, policy_metadata(pre, "spn", {}, structure="convspn"), float(trained.temperature),
                              appearance=trained.appearance)  # the run's scripted appearance density, as it is
    if float(trained.t_slope) != 0.0:
        policy.set_temperature_map(float(trained.t_log0), float(trained.t_slope), float(trained.t_ref),
                                   float(trained.t_lo), float(trained.t_hi))
    export_policy(policy, path, write_arrays=False)
    return torch.jit.load(str(path))


def build_cnn(path: Path) -> torch.jit.ScriptModule:
    from spn_torch.lane.baselines import NETS
    from spn_torch.lane.policy import NetPolicy, export_policy, policy_metadata
    from spn_torch.lane.preprocess import Preprocess

    pre = Preprocess("binarize")
    net = NETS["cnn"]()
    policy = NetPolicy(pre, net, policy_metadata(pre, "cnn", {}))
    export_policy(policy, path, write_arrays=False)
    return torch.jit.load(str(path))


def parts(mod: torch.jit.ScriptModule, frame: torch.Tensor) -> dict:
    """The callables to time: whole policy, the same frozen as ``deploy.runtime`` runs it
    (:func:`deploy.runtime.frozen_copy`), preprocessing, network (SPN policies only)."""
    from deploy.runtime import frozen_copy

    frozen = frozen_copy(mod)
    out = {"policy": lambda: mod(frame), "policy, frozen": lambda: frozen(frame), "preprocess": lambda: mod.preprocess(frame)}
    if hasattr(mod, "spn"):
        levels = mod.preprocess(frame).view(1, 45, 80)
        out["network"] = lambda: mod.spn.class_scores_from_levels(levels, None)
    return out


def time_calls(fn, repeats: int, clock=time.perf_counter) -> list[float]:
    for _ in range(20):
        fn()
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return times


def op_count(fn) -> tuple[int, dict]:
    """Top-level aten ops of one call (and how often each name occurs)."""
    fn()
    with torch.autograd.profiler.profile() as prof:
        fn()
    names: dict = {}
    for ev in prof.function_events:
        if not ev.name.startswith("aten::"):
            continue
        parent = ev.cpu_parent
        if parent is not None and parent.name.startswith("aten::"):
            continue
        names[ev.name] = names.get(ev.name, 0) + 1
    return sum(names.values()), dict(sorted(names.items(), key=lambda kv: -kv[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", nargs="*", type=Path, default=[], help="other policy.pt files to time alongside")
    ap.add_argument("--save", type=Path, default=None, help="keep the current policy.pt here")
    ap.add_argument("--set", nargs="*", default=[], help="structure overrides, e.g. channels=[4,4,4,8]")
    ap.add_argument("--run", type=Path, default=None,
                    help="build the current policy from this train.py run folder (structure.json + its policy.pt's calibration)")
    ap.add_argument("--cnn", action="store_true", help="also time an (untrained) binarized CNN policy")
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--ops", action="store_true", help="print the aten op names per call")
    ap.add_argument("--cpu-time", action="store_true",
                    help="time with the thread's CPU clock (time.thread_time): leaves out waits for a core on a loaded machine")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from spn_torch.lane.render import make_dataset

    frame = torch.from_numpy(np.ascontiguousarray(make_dataset(1, seed=3)[0][:1]))
    with tempfile.TemporaryDirectory() as tmp:
        path = args.save or Path(tmp) / "policy.pt"
        mods = {"current": build_from_run(args.run, path) if args.run else build_policy(args.set, path)}
        for p in args.against:
            mods[p.name if p.name != "policy.pt" else str(p)] = torch.jit.load(str(p))
        if args.cnn:
            mods["cnn"] = build_cnn(Path(tmp) / "cnn.pt")
    with torch.inference_mode():
        ref = mods["current"](frame)
        for name, mod in mods.items():
            if name != "cnn":
                diff = float((mod(frame) - ref).abs().max())
                print(f"{name}: probabilities {mod(frame).numpy().round(6).tolist()} (max diff to current {diff:.2e})")
        calls = {(m, part): fn for m, mod in mods.items() for part, fn in parts(mod, frame).items()}
        times: dict = {k: [] for k in calls}
        for _ in range(args.rounds):
            for key, fn in calls.items():
                times[key].extend(time_calls(fn, args.repeats, time.thread_time if args.cpu_time else time.perf_counter))
        print(f"\n{time.strftime('%Y-%m-%d %H:%M')}, torch {torch.__version__}, 1 thread, "
              f"load {' '.join(f'{x:.1f}' for x in __import__('os').getloadavg())}, "
              f"{args.rounds} interleaved rounds x {args.repeats} calls, {'CPU' if args.cpu_time else 'wall'} time\n")
        print("| policy | part | median ms | p10 ms | aten ops/call |")
        print("|---|---|---|---|---|")
        for (m, part), fn in calls.items():
            t = 1e3 * np.asarray(times[(m, part)])
            n, names = op_count(fn)
            print(f"| {m} | {part} | {np.median(t):.3f} | {np.percentile(t, 10):.3f} | {n} |")
            if args.ops:
                print("   ", names)
    return 0


if __name__ == "__main__":
    sys.exit(main())
