"""Does this checkout's binarize preprocessing and exported policy give the same results as an older
``policy.pt``? (The checks behind the latency changes of docs/benchmarks.md, 2026-12-22.)

    python benchmarks/check_policy_exact.py --against main.pt [--run RUN_DIR] [--frames 1000]

Levels: this checkout's ``Preprocess("binarize")`` (and ``legacy_gray``) against the reference chain
``to_gray -> gaussian_blur5 -> otsu_threshold`` and against the ``preprocess`` of ``--against`` (a
TorchScript file carries its own code), and the numpy runtime's ``deploy/numpy_preprocess.py``
against the same reference, on rendered frames (seed 77), the real robot frames in
``../shared/data/robot_frames`` and random / constant frames, one frame per call and batched; bit for
bit. Probabilities: with ``--run``, this checkout's export of the run's trained network
(``bench_policy_ops.build_from_run``), frozen as ``deploy.runtime`` runs it, against ``--against``
(the run's own ``policy.pt``); prints the largest difference. Exits 1 on any level mismatch.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def frames_to_check(n: int) -> tuple[np.ndarray, int]:
    """``(frames (N, 45, 80, 3) uint8, number of robot frames among them)``."""
    from spn_torch.lane.preprocess import resize_frame
    from spn_torch.lane.render import make_dataset

    rendered = make_dataset(n, seed=77)[0]
    robot_dir = ROOT.parent / "shared" / "data" / "robot_frames"
    robot = [resize_frame(cv2.imread(str(p))) for p in sorted(robot_dir.glob("*.png"))]
    rng = np.random.default_rng(5)
    odd = [rng.integers(0, 256, (45, 80, 3)), np.zeros((45, 80, 3)), np.full((45, 80, 3), 255), rng.integers(100, 103, (45, 80, 3))]
    parts = [rendered] + ([np.stack(robot)] if robot else []) + [np.stack(odd)]
    return np.ascontiguousarray(np.concatenate(parts).astype(np.uint8)), len(robot)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", type=Path, required=True, help="an older policy.pt (binarize preprocessing)")
    ap.add_argument("--run", type=Path, default=None, help="a train.py run: compare probabilities of its re-export")
    ap.add_argument("--frames", type=int, default=1000, help="rendered frames")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from deploy.numpy_preprocess import preprocess as numpy_preprocess
    from deploy.runtime import frozen_copy
    from spn_torch.lane.preprocess import Preprocess, gaussian_blur5, otsu_threshold, to_gray

    frames, n_robot = frames_to_check(args.frames)
    x = torch.from_numpy(frames)
    old = torch.jit.load(str(args.against))
    bad = 0
    with torch.inference_mode():
        for legacy in (False, True):
            pre = torch.jit.script(Preprocess("binarize", legacy_gray=legacy))
            blurred = gaussian_blur5(to_gray(x, legacy))
            ref = (blurred > otsu_threshold(blurred).view(-1, 1, 1)).to(torch.int64).reshape(len(frames), -1)
            single = torch.cat([pre(x[i : i + 1]) for i in range(len(frames))])
            batched = torch.cat([pre(x[i : i + 256]) for i in range(0, len(frames), 256)])
            n = int((single != ref).any(1).sum()) + int((batched != ref).any(1).sum())
            line = f"legacy_gray={legacy}: {len(frames)} frames ({n_robot} robot), frames differing from the reference chain: {n}"
            if not legacy:
                o1 = torch.cat([old.preprocess(x[i : i + 1]) for i in range(len(frames))])
                ob = torch.cat([old.preprocess(x[i : i + 256]) for i in range(0, len(frames), 256)])
                m = int((single != o1).any(1).sum()) + int((batched != ob).any(1).sum())
                line += f"; from {args.against.name}'s preprocess: {m}"
                n += m
            np_single = np.concatenate([numpy_preprocess(frames[i : i + 1], "binarize", legacy) for i in range(len(frames))])
            np_batched = np.concatenate([numpy_preprocess(frames[i : i + 256], "binarize", legacy) for i in range(0, len(frames), 256)])
            k = int((np_single != ref.numpy()).any(1).sum()) + int((np_batched != ref.numpy()).any(1).sum())
            line += f"; numpy runtime (deploy/numpy_preprocess.py): {k}"
            n += k
            print(line)
            bad += n
        if args.run is not None:
            from bench_policy_ops import build_from_run

            with tempfile.TemporaryDirectory() as tmp:
                new = frozen_copy(build_from_run(args.run, Path(tmp) / "policy.pt"))
            old_frozen = frozen_copy(old)
            p_new = torch.cat([new(x[i : i + 1]) for i in range(len(frames))])
            p_old = torch.cat([old_frozen(x[i : i + 1]) for i in range(len(frames))])
            b_new = torch.cat([new(x[i : i + 256]) for i in range(0, len(frames), 256)])
            b_old = torch.cat([old_frozen(x[i : i + 256]) for i in range(0, len(frames), 256)])
            e_new = torch.cat([new.probs_and_evidence(x[i : i + 1])[1] for i in range(len(frames))])
            e_old = torch.cat([old_frozen.probs_and_evidence(x[i : i + 1])[1] for i in range(len(frames))])
            print(f"probabilities, single frames: max |difference| {float((p_new - p_old).abs().max()):.3g}; "
                  f"batches of 256: {float((b_new - b_old).abs().max()):.3g}; log evidence: {float((e_new - e_old).abs().max()):.3g}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
