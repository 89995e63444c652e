"""The numpy runtime's fast paths against its reference paths and TorchScript, interleaved in one process.

    OMP_NUM_THREADS=1 python benchmarks/bench_numpy_paths.py [--rounds 7] [--calls 100] [--batch 256]
        [--set channels=[4,4,4,8] components=4] [--against-fused old_numpy_fused.py] [--cpu-time]

Builds the default ``structure=convspn`` policy behind ``preprocess=binarize`` (as
``bench_policy_ops.py``: data-initialised weights, which do not change the latency), exports
``policy.pt`` + ``policy.npz`` and times, round after round so machine load hits all alike:

* ``numpy reference``: ``to_gray -> gaussian_blur5 -> otsu_threshold`` (the integer reference
  chain of ``deploy/numpy_preprocess.py``) and the stage-by-stage evaluator (the numpy runtime
  before its fused pass, ``NumpyTensorizedSPN`` with ``fused = None``);
* ``numpy``: ``NumpyRuntime.predict`` as the driver calls it (matmul preprocessing, fused pass);
* ``torch``: the TorchScript ``policy.pt`` through ``deploy.runtime.load_policy``.

Each figure: median over rounds of the median single-frame call, and of one ``--batch`` call
divided by the batch. Checks first that all three give the same probabilities.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def export_default(folder: Path, overrides: list[str]) -> Path:
    from bench_policy_ops import convspn_config
    from spn_torch.lane.policy import TensorizedPolicy, export_policy, policy_metadata
    from spn_torch.lane.preprocess import Preprocess
    from spn_torch.lane.render import make_dataset
    from spn_torch.tensorized.build import build_convspn

    frames, labels = make_dataset(60, seed=11)[:2]
    pre = Preprocess("binarize")
    levels = pre(torch.from_numpy(frames)).numpy()
    spn = build_convspn(convspn_config(overrides), 45, 80, 2, 3, seed=0, levels=levels, labels=labels)
    policy = TensorizedPolicy(pre, spn, policy_metadata(pre, "spn", {}, structure="convspn", weights="s"))
    return export_policy(policy, folder / "policy.pt", write_arrays=True)[0]


def reference_predict(runtime, layered):
    """The numpy runtime's reference chain: integer preprocessing, stage-by-stage network."""
    from deploy.numpy_preprocess import gaussian_blur5, otsu_threshold, to_gray

    def predict(frames: np.ndarray) -> np.ndarray:
        blurred = gaussian_blur5(to_gray(frames))
        pixels = (blurred > otsu_threshold(blurred)[:, None, None]).astype(np.int64).reshape(len(frames), -1)
        joint = layered.class_log_joint(pixels) / runtime.temperature
        joint = joint - joint.max(axis=1, keepdims=True)
        return np.exp(joint) / np.exp(joint).sum(axis=1, keepdims=True)

    return predict


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--calls", type=int, default=100)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--set", nargs="*", default=[], help="structure overrides, e.g. channels=[4,4,4,8]")
    ap.add_argument("--against-fused", type=Path, default=None,
                    help="another deploy/numpy_fused.py (e.g. `git show main:deploy/numpy_fused.py > old.py`) "
                         "timed alongside as 'numpy (other fused)'")
    ap.add_argument("--cpu-time", action="store_true",
                    help="time with the thread's CPU clock (time.thread_time): leaves out waits for a core on a loaded machine")
    args = ap.parse_args()
    clock = time.thread_time if args.cpu_time else time.perf_counter
    torch.set_num_threads(1)
    from deploy.numpy_runtime import load_npz
    from deploy.numpy_tensorized import NumpyTensorizedSPN
    from deploy.runtime import load_policy
    from spn_torch.lane.render import make_dataset

    frames = make_dataset(args.batch, seed=123)[0]
    one = frames[:1].copy()
    with tempfile.TemporaryDirectory() as tmp:
        pt = export_default(Path(tmp), args.set)
        runtime = load_npz(pt.with_suffix(".npz"))
        with np.load(pt.with_suffix(".npz")) as z:
            layered = NumpyTensorizedSPN({k: z[k] for k in z.files})
        layered.fused = None
        paths = {"numpy reference": reference_predict(runtime, layered), "numpy": runtime.predict,
                 "torch": load_policy(pt).predict}
        if args.against_fused is not None:
            import importlib.util

            spec = importlib.util.spec_from_file_location("other_numpy_fused", args.against_fused)
            other = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(other)
            alt = load_npz(pt.with_suffix(".npz"))
            s = alt.spn
            s.fused = other.FusedPass(s.table, s.stages, s.height, s.width, s.num_values)
            paths = {"numpy (other fused)": alt.predict, **paths}
    ref = paths["torch"](frames)
    for name, fn in paths.items():
        print(f"{name}: max |p - p_torch| = {np.abs(fn(frames) - ref).max():.2e}")
    single: dict = {k: [] for k in paths}
    batch: dict = {k: [] for k in paths}
    for _ in range(args.rounds):
        for name, fn in paths.items():
            for _ in range(5):
                fn(one)
            calls = []
            for _ in range(args.calls):
                t0 = clock()
                fn(one)
                calls.append(clock() - t0)
            single[name].append(np.median(calls))
            t0 = clock()
            fn(frames)
            batch[name].append((clock() - t0) / len(frames))
    print(f"\n{time.strftime('%Y-%m-%d %H:%M')}, torch {torch.__version__}, numpy {np.__version__}, 1 thread, "
          f"load {' '.join(f'{x:.1f}' for x in os.getloadavg())}, {args.rounds} interleaved rounds, "
          f"{'CPU' if args.cpu_time else 'wall'} time\n")
    print(f"| path | single ms/frame | batch {args.batch} ms/frame | batch speed-up | single vs torch |")
    print("|---|---|---|---|---|")
    t_single = 1e3 * np.median(single["torch"])
    for name in paths:
        s, b = 1e3 * np.median(single[name]), 1e3 * np.median(batch[name])
        print(f"| {name} | {s:.3f} | {b:.4f} | {s / b:.1f}x | {s / t_single:.2f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
