"""Seconds per epoch of every weight-learning method on a lane-sized LearnSPN or clustering-architecture network.

Usage:
    python benchmarks/bench_weights.py                          # learn_spn on 500 synthetic Q4 frames
    python benchmarks/bench_weights.py --graph net.json         # reuse a saved graph (learn_spn takes minutes)
    python benchmarks/bench_weights.py --synthetic              # random LearnSPN-like tree, no learning
    python benchmarks/bench_weights.py --structure clusterarch --frames 500 --methods hd --full
    python benchmarks/bench_weights.py --frames 500 10000 --epochs 2 --batch-size 64 --threads 1

The network is learned (or loaded) once; each method then trains a fresh copy for ``--epochs``
epochs on the first ``n`` frames of a synthetic set (benchmarks/bench_structure.py's
``lane_frames``, 16 levels, class = last column). Reported: median seconds per epoch of the
updates (History.seconds; evaluation excluded), the process CPU seconds of the whole
``train_weights`` call (the machine is shared: wall seconds alone overstate), the one-time setup
(block values of the fast path, History.setup_seconds) and the final training accuracy.
``--full`` disables the fast path (the reduced network). ``--structure clusterarch`` learns the
Dennis-Ventura architecture (Gaussian leaves, one SPN per class) on the 500 structure frames
instead of LearnSPN.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(0, str(REPO / "tests"))
from bench_structure import lane_frames  # noqa: E402
from spn_factory import random_spn  # noqa: E402

from spn_torch import Graph, compile_spn  # noqa: E402
from spn_torch.learning import WeightLearningConfig, train_weights  # noqa: E402

LEVELS, NUM_PIXELS = 16, 3600
METHOD_LR = {"g": 1e-4, "d": 1e-4, "hg": 1e-4, "hd": 1e-4, "em": 1e-2, "s": 1e-2}


def build_graph(args: argparse.Namespace) -> Graph:
    if args.graph:
        return Graph.load(args.graph)
    if args.synthetic:
        return random_spn([LEVELS] * NUM_PIXELS + [3], 0, depth=4)
    from spn_torch.structure import learn_cluster_architecture, learn_spn

    start = time.perf_counter()
    data = lane_frames(500, LEVELS, seed=0)
    if args.structure == "clusterarch":
        graph = learn_cluster_architecture(data[:, :NUM_PIXELS], data[:, NUM_PIXELS], 3).graph
    else:
        graph = learn_spn(data, np.array([LEVELS] * NUM_PIXELS + [3])).graph
    print(f"{args.structure} on 500 frames: {time.perf_counter() - start:.1f} s")
    if args.save_graph:
        graph.save(args.save_graph)
    return graph


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--graph", help="a saved Graph JSON to use instead of learning one")
    p.add_argument("--save-graph", help="save the learned graph here")
    p.add_argument("--synthetic", action="store_true", help="random LearnSPN-like tree instead of learn_spn")
    p.add_argument("--structure", choices=["learnspn", "clusterarch"], default="learnspn")
    p.add_argument("--frames", type=int, nargs="+", default=[500, 10_000])
    p.add_argument("--methods", nargs="+", default=["g", "d", "hg", "hd", "em"])
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: leave as is)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--full", action="store_true", help="config.reduce=False: every update on the full network")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    graph = build_graph(args)
    st = graph.stats()
    print(f"network: {st.edges} edges, {st.sums} sums, {st.products} products, {st.leaves} leaves, depth {st.depth}")
    data = torch.from_numpy(lane_frames(max(args.frames), LEVELS, seed=1))
    print(f"torch threads {torch.get_num_threads()}, dtype {args.dtype}, batch {args.batch_size}, device {args.device}")
    print("| frames | method | s / epoch | CPU s (whole call) | setup s | train acc |")
    print("| ---: | :--- | ---: | ---: | ---: | ---: |")
    for n in args.frames:
        x = data[:n].to(args.device)
        for method in args.methods:
            spn = compile_spn(graph, dtype, class_var=NUM_PIXELS).to(args.device)
            cfg = WeightLearningConfig(method=method, lr=METHOD_LR[method], epochs=args.epochs, batch_size=args.batch_size,
                                       reduce=not args.full)
            cpu = time.process_time()
            spn, hist = train_weights(spn, x, NUM_PIXELS, 3, cfg)
            cpu = time.process_time() - cpu
            secs = statistics.median(hist.seconds[1:]) if len(hist) > 1 else 0.0
            print(f"| {n} | {method} | {secs:.4f} | {cpu:.1f} | {hist.setup_seconds:.2f} | {hist.train_acc[-1]:.3f} |",
                  flush=True)


if __name__ == "__main__":
    main()
