"""Engine speed: class-posterior latency per frame, batched throughput and dispatched ops, both runtimes.

    python benchmarks/bench_engine.py                              # random networks of 5k .. 500k edges
    python benchmarks/bench_engine.py --edges 25000 250000 --rounds 7
    python benchmarks/bench_engine.py --graph net.json             # a saved graph (class = last variable)

Networks: ``tests/spn_factory.lane_like_graph`` (LearnSPN-shaped, 3,600 16-level pixels + a
3-valued class) or saved graphs. One thread. Per network: compile seconds, layers (free +
spine), the scripted ``class_log_posterior`` of one frame (ms, median over ``--rounds`` rounds of
the median of ``--calls`` calls), of a ``--batch``-frame call (ms per frame, median over rounds),
their ratio, the number of top-level aten ops one scripted single-frame call dispatches (torch
profiler), and the same two timings for the numpy runtime (``deploy.numpy_runtime.NumpySPN``
over the exported arrays). No preprocessing: see ``bench_latency.py`` for whole policies.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from deploy.numpy_runtime import NumpySPN  # noqa: E402
from spn_torch import Graph, compile_spn  # noqa: E402
from spn_torch.export import spn_arrays  # noqa: E402


def rounds_median(fn, rounds: int, calls: int, warmup: int = 3) -> float:
    """Median over ``rounds`` of the median seconds of ``calls`` calls of ``fn`` (after ``warmup`` calls)."""
    for _ in range(warmup):
        fn()
    meds = []
    for _ in range(rounds):
        times = []
        for _ in range(calls):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        meds.append(statistics.median(times))
    return statistics.median(meds)


def aten_ops(fn) -> int:
    """Top-level aten ops dispatched by one call of ``fn`` (ops nested in another aten op not counted)."""
    from torch.profiler import ProfilerActivity, profile

    fn()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    count = 0
    for ev in prof.events():
        if ev.name.startswith("aten::"):
            parent = ev.cpu_parent
            while parent is not None and not parent.name.startswith("aten::"):
                parent = parent.cpu_parent
            count += parent is None
    return count


def measure(graph: Graph, batch: int, rounds: int, calls: int) -> dict:
    cv = graph.num_vars - 1
    t0 = time.perf_counter()
    spn = compile_spn(graph, class_var=cv).eval()
    compile_s = time.perf_counter() - t0
    for p in spn.parameters():
        p.requires_grad_(False)
    scripted = torch.jit.script(spn)
    rng = np.random.default_rng(0)
    levels = max(int(k) for k in spn.num_categories[:cv].tolist()) or 2
    frames = rng.integers(0, levels, (batch, graph.num_vars))
    frames[:, cv] = 0
    xb, x1 = torch.from_numpy(frames), torch.from_numpy(frames[:1].copy())
    out = {"edges": spn.num_edges(), "layers": f"{len(spn.free_layers)} + {len(spn.spine_layers)}", "compile_s": compile_s}
    with torch.inference_mode():
        out["single_ms"] = 1e3 * rounds_median(lambda: scripted.class_log_posterior(x1, cv, 3), rounds, calls)
        per = rounds_median(lambda: scripted.class_log_posterior(xb, cv, 3), rounds, max(1, min(5, calls // 20)))
        out["batch_ms"] = 1e3 * per / batch
        out["ops"] = aten_ops(lambda: scripted.class_log_posterior(x1, cv, 3))
    numpy_spn = NumpySPN(spn_arrays(spn))
    out["np_single_ms"] = 1e3 * rounds_median(lambda: numpy_spn.class_log_joint(frames[:1], cv, 3), rounds, calls)
    per = rounds_median(lambda: numpy_spn.class_log_joint(frames, cv, 3), rounds, max(1, min(5, calls // 20)))
    out["np_batch_ms"] = 1e3 * per / batch
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--edges", type=int, nargs="*", default=[5_000, 20_000, 50_000, 100_000, 250_000, 500_000])
    parser.add_argument("--graph", type=Path, action="append", default=[], help="saved Graph JSON (class = last variable)")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--calls", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(1)
    from spn_factory import lane_like_graph

    print(f"torch {torch.__version__}, {platform.machine()}, 1 thread, load {os.getloadavg()[0]:.2f}, "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    print(f"| network | edges | layers | compile s | scripted ms/frame | batch {args.batch} ms/frame | ratio | aten ops "
          "| numpy ms/frame | numpy batch ms/frame | numpy ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    nets = [(f"random {e:,}", lambda e=e: lane_like_graph(target_edges=e)) for e in args.edges]
    nets += [(p.name, lambda p=p: Graph.load(p)) for p in args.graph]
    for name, make in nets:
        r = measure(make(), args.batch, args.rounds, args.calls)
        print(f"| {name} | {r['edges']:,} | {r['layers']} | {r['compile_s']:.2f} | {r['single_ms']:.3f} | "
              f"{r['batch_ms']:.4f} | {r['single_ms'] / r['batch_ms']:.1f}x | {r['ops']} | {r['np_single_ms']:.3f} | "
              f"{r['np_batch_ms']:.4f} | {r['np_single_ms'] / r['np_batch_ms']:.1f}x |", flush=True)
    print(f"(load after: {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
