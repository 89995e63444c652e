"""Where the weight-learning time goes at large n (issue 15): per-step cost against batch size,
and the cost of a per-epoch evaluation, for the default convspn on frames of an npy folder.

    python benchmarks/bench_weight_steps.py --dir /tmp/scale_out/data_56172_5000 [--frames 10000]
        [--threads 1] [--batches 50 100 200 500] [--rows 2000] [--eval-rows 5000]

Preprocesses the first ``--frames`` training frames (the default config's preprocessing),
learns the default structure on them, then times ``--rows`` rows of Adam steps of method ``d``
(the default's options, ``learn_leaves``) at each batch size, and one evaluation (LL, CLL,
accuracy: what each epoch measures on the validation rows) of ``--eval-rows`` rows. Prints wall
and CPU milliseconds per row (on a shared machine CPU time is the steadier figure).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dir", type=Path, required=True, help="npy folder (docs/data.md) with a train split")
    p.add_argument("--frames", type=int, default=10000)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--batches", type=int, nargs="+", default=[50, 100, 200, 500])
    p.add_argument("--rows", type=int, default=2000, help="rows of updates timed per batch size")
    p.add_argument("--eval-rows", type=int, default=5000)
    a = p.parse_args()
    import numpy as np
    import torch
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from spn_torch.lane.data import load_npy_split
    from spn_torch.lane.pipeline import preprocess_frames
    from spn_torch.lane.preprocess import Preprocess
    from spn_torch.lane.training import rows_of, structure_config, weights_config
    from spn_torch.learning.tensorized import TensorizedGradientLearner, TensorizedModel
    from spn_torch.structure import learn_structure

    torch.set_num_threads(a.threads)
    with initialize_config_dir(config_dir=str(REPO / "configs"), version_base=None):
        cfg = OmegaConf.to_container(compose("config"), resolve=True)
    name, conf = structure_config(cfg)
    wcfg = weights_config(cfg)
    frames, labels = load_npy_split(a.dir, "train")
    n = min(a.frames, len(labels))
    pre = Preprocess(str(cfg["preprocess"]["method"]))
    levels = preprocess_frames(pre, np.asarray(frames[:n]).reshape(n, 45, 80, 3))
    y = np.asarray(labels[:n]).astype(np.int64)
    t0 = time.perf_counter()
    res = learn_structure(name, levels.numpy(), num_categories=[pre.num_levels] * levels.shape[1], labels=y,
                          num_classes=3, config=conf, seed=0, image_shape=(45, 80))
    print(f"{n} frames, threads {a.threads}: structure {time.perf_counter() - t0:.1f} s")
    model = TensorizedModel(res.network, levels.shape[1], 3)
    data = model.prepare(rows_of(levels, y))
    for bs in a.batches:
        learner = TensorizedGradientLearner(model, wcfg.with_(batch_size=bs))
        it = model.batches(data, bs, torch.Generator().manual_seed(0))
        learner.step(next(it))  # warm-up
        steps = max(3, a.rows // bs)
        t, c = time.perf_counter(), time.process_time()
        for _ in range(steps):
            learner.step(next(it))
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        print(f"batch {bs:4d}: {wall / steps * 1e3:7.1f} ms/step, {wall / steps / bs * 1e3:.3f} ms/row wall, "
              f"{cpu / steps / bs * 1e3:.3f} ms/row CPU", flush=True)
        learner.close()
    m = min(a.eval_rows, n)
    t, c = time.perf_counter(), time.process_time()
    model.evaluate((data[0][:m], data[1][:m]))
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    print(f"evaluate {m} rows: {wall:.2f} s wall ({wall / m * 1e3:.3f} ms/row), {cpu:.2f} s CPU ({cpu / m * 1e3:.3f} ms/row)")


if __name__ == "__main__":
    main()
