"""Renderer speed: frames per second of the synthetic data the main job trains on.

    python benchmarks/bench_render.py [--frames 1000] [--repeats 3] [--threads 1]

Rows (best of ``--repeats``):

* ``make_dataset``: what ``data=synthetic`` does for one split: ``--frames`` frames over 8
  procedural tracks (tracks built, poses drawn, expert labels, frames rendered), end to end;
* ``make_dataset, every world feature on``: the same with tape, centre lines, floor patterns,
  shadows, motion blur and wide camera changes switched on (skipped by code without worlds);
* ``render_batch``: frames only, on one already-built track (mountain), training appearance;
* ``render``: one frame per call (the simulator's way), default appearance;
* ``track build``: one ``Renderer`` (distance raster and floor texture) per track.

numpy and OpenCV run with ``--threads`` threads (the machine is shared; say how loaded it was).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(a.threads)
    import cv2
    import numpy as np

    cv2.setNumThreads(a.threads)
    from spn_torch.lane.render import Appearance, Renderer, make_dataset, mountain_track, random_track, sample_poses

    n = a.frames
    rows = []
    t = _best(lambda: make_dataset(n, seed=1, n_tracks=8), a.repeats)
    rows.append(("make_dataset", n, t))
    wide = {"centre_line_prob": 0.5, "tape_prob": 0.5, "other_floor_prob": 0.3,
            "floor_patterns": {"plain": 1, "planks": 1, "tiles": 1}, "shadow_count": [0, 2], "motion_blur_prob": 0.5,
            "camera_height_m": [0.08, 0.25], "camera_pitch_deg": [10, 32], "camera_roll_deg": [-8, 8],
            "camera_hfov_deg": [50, 110]}
    try:
        t = _best(lambda: make_dataset(n, seed=1, n_tracks=8, world=wide), a.repeats)
        rows.append(("make_dataset, every world feature on", n, t))
    except TypeError:  # a renderer without training worlds
        pass
    track = mountain_track()
    renderer = Renderer(track)
    poses = sample_poses(track, n, np.random.default_rng(0))
    t = _best(lambda: renderer.render_batch(poses, seed=2), a.repeats)
    rows.append(("render_batch", n, t))
    m = max(50, n // 10)
    app = Appearance()
    t = _best(lambda: [renderer.render(poses[i], i, app) for i in range(m)], a.repeats)
    rows.append(("render (one per call)", m, t))
    t = _best(lambda: [Renderer(random_track(s)) for s in range(8)], a.repeats)
    rows.append(("track build (8 tracks)", 8, t))
    print("| what | items | seconds | per second |\n|---|---|---|---|")
    for name, k, sec in rows:
        print(f"| {name} | {k} | {sec:.2f} | {k / sec:.0f} |")


if __name__ == "__main__":
    main()
