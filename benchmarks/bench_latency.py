"""Policy latency and throughput, preprocessing included, in both runtimes (TorchScript and numpy).

    python benchmarks/bench_latency.py --policy outputs/.../policy.pt      # a trained policy (+ its .npz),
                                                                           # compiled or tensorized
    python benchmarks/bench_latency.py --edges 250000                      # a random LearnSPN-shaped policy
    python benchmarks/bench_latency.py --graph net.json                    # a q4 policy around a saved graph
    python benchmarks/bench_latency.py --policy p.pt --edges 250000 --rounds 7 --batch 256

``--graph`` compiles the saved graph (class = last variable) with this checkout's engine, so
the same network can be timed on two checkouts (A/B); ``--save-graph DIR`` writes the random
networks of ``--edges`` there as JSON for that.

Each figure is the median over ``--rounds`` rounds (the machine is shared): a round of
single-frame calls reports the median call time, a round of batched calls the time per frame of
one ``--batch``-frame call. Frames are rendered (``spn_torch.lane.render.make_dataset``), so
preprocessing sees realistic images. One torch thread; numpy runs single-threaded too
(set ``OMP_NUM_THREADS=1`` before starting for the BLAS pool). Also reported: the number of
aten ops one scripted single-frame call dispatches (torch profiler, top-level ops only).
Load both runtimes through ``deploy.runtime.load_policy``, exactly as the driver does.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from bench_engine import rounds_median  # noqa: E402  (the same timing loop, benchmarks/ is on the path)
from deploy.runtime import load_policy  # noqa: E402


def graph_policy(graph, name: str, folder: Path) -> Path:
    """Export a q4 SPN policy (``policy.pt`` + ``.npz``) around ``graph`` (class = variable 3600)."""
    from spn_torch import compile_spn
    from spn_torch.lane.policy import SPNPolicy, export_policy, policy_metadata
    from spn_torch.lane.preprocess import Preprocess

    pre = Preprocess("q4")
    spn = compile_spn(graph, class_var=3600).eval()
    policy = SPNPolicy(pre, spn, policy_metadata(pre, "spn", {"benchmark_network": name}))
    path, _ = export_policy(policy, folder / f"{name}.pt")
    return path


def aten_ops(module, frame: torch.Tensor) -> int:
    """Top-level aten ops of one call (ops not nested inside another aten op)."""
    from torch.profiler import ProfilerActivity, profile

    with torch.inference_mode():
        module(frame)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            module(frame)
    count = 0
    for ev in prof.events():
        if not ev.name.startswith("aten::"):
            continue
        parent = ev.cpu_parent
        while parent is not None and not parent.name.startswith("aten::"):
            parent = parent.cpu_parent
        count += parent is None
    return count


def measure(path: Path, frames: np.ndarray, rounds: int, calls: int) -> dict:
    policy = load_policy(path)
    one = frames[:1].copy()
    single = rounds_median(lambda: policy.predict(one), rounds, calls, warmup=5)
    batched = rounds_median(lambda: policy.predict(frames), rounds, 1, warmup=1) / len(frames)
    out = {"runtime": policy.runtime, "single_ms": 1e3 * single, "batched_ms": 1e3 * batched,
           "speedup": single / batched}
    if policy.runtime == "torch":
        out["aten_ops"] = aten_ops(policy.module, torch.from_numpy(one))
    return out


def size_of(path: Path) -> str:
    """Edges of a compiled policy's network; for a tensorized one, its parameter count."""
    with np.load(path.with_suffix(".npz")) as z:
        if "num_layers" not in z.files:  # spn_torch.tensorized/1: leaf table + stage weights
            weights = z["leaf_log_probs"].size + sum(z[f"stage{i}_log_weights"].size for i in range(int(z["num_stages"])))
            return f"{weights:,} weights (tensorized)"
        total = 0
        for i in range(int(z["num_layers"])):
            if str(z[f"layer{i}_kind"]) == "sum":
                total += int(z[f"layer{i}_mask"].sum())
            else:
                total += int(z[f"layer{i}_child"].shape[0]) if f"layer{i}_parent" in z.files else int(
                    (z[f"layer{i}_child"] >= 0).sum())
        return f"{total:,}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=Path, action="append", default=[], help="policy.pt (its .npz is used too)")
    p.add_argument("--edges", type=int, nargs="*", default=[], help="random policies of about this many edges")
    p.add_argument("--graph", type=Path, action="append", default=[], help="saved Graph JSON to wrap in a q4 policy")
    p.add_argument("--save-graph", type=Path, help="write the --edges networks here as JSON")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--calls", type=int, default=100, help="single-frame calls per round")
    p.add_argument("--runtimes", nargs="+", default=["torch", "numpy"], choices=["torch", "numpy"])
    args = p.parse_args()
    torch.set_num_threads(1)
    from spn_torch.lane.render import make_dataset

    frames, _ = make_dataset(args.batch, seed=123)
    paths = list(args.policy)
    tmp = Path(tempfile.mkdtemp(prefix="bench_latency_"))
    from spn_torch import Graph

    for e in args.edges:
        from spn_factory import lane_like_graph

        graph = lane_like_graph(target_edges=e)
        if args.save_graph:
            args.save_graph.mkdir(parents=True, exist_ok=True)
            graph.save(args.save_graph / f"random_{e}.json")
        paths.append(graph_policy(graph, f"random_{e}", tmp))
    for g in args.graph:
        paths.append(graph_policy(Graph.load(g), g.stem, tmp))
    print(f"torch {torch.__version__}, numpy {np.__version__}, {platform.machine()}, 1 thread, "
          f"load {os.getloadavg()[0]:.2f}, {time.strftime('%Y-%m-%d %H:%M')}")
    print(f"| policy | edges | runtime | single ms/frame | batch {args.batch} ms/frame | batch speed-up | aten ops |")
    print("|---|---|---|---|---|---|---|")
    for path in paths:
        size = size_of(path)
        for rt in args.runtimes:
            file = path if rt == "torch" else path.with_suffix(".npz")
            r = measure(file, frames, args.rounds, args.calls)
            print(f"| {path.name} | {size} | {rt} | {r['single_ms']:.3f} | {r['batched_ms']:.4f} | "
                  f"{r['speedup']:.1f}x | {r.get('aten_ops', '-')} |", flush=True)
    print(f"(load after: {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
