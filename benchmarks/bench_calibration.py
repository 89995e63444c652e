"""Choosing the calibration set and the temperature objective without the test split (issue #11).

    python benchmarks/bench_calibration.py --seeds 0 1 2 --out /tmp/calib_bench
    python benchmarks/bench_calibration.py --seeds 0 1 2 3 4 --pool-tracks 128 --pool-n 1280 \
        --dense-tracks 32 --dense-n 1280 --out /tmp/calib_bench      # the 2026-12-21 table

Per seed: trains the default policy (``python train.py`` with the closed loop off and no
calibration set, so the network is the one the default keeps: early stopping on the frame
validation split is untouched by calibration), then scores (uncalibrated log P(y | frame)):

* the validation split and the test split of that run;
* a calibration pool of ``--pool-tracks`` held-out worlds rendered the way
  ``data.calibration_frames`` renders them (seed ``CALIBRATION_SEED_OFFSET + seed``);
* a tuning set of ``--tune-n`` frames from ``--tune-tracks`` other worlds (seed 10_000 + seed).

With ``--dense-tracks`` a second pool (``--dense-n`` frames of that many more worlds, seed
1,500,000 + seed) measures more frames per world. ``--train OVERRIDE ...`` trains another
policy (a training-side choice; give it its own ``--out``).

Candidates (number of calibration worlds M and frames N taken from a pool, fit set
validation / calibration / pooled / dense, objective NLL, Brier, mean-confidence matching or
ECE with 5 / 10 / 15 bins) are scored on the tuning set only; the test figures are printed for the record, after the choice. Scores are cached in
``--out`` (``scores_seed{S}.npz``), so a rerun only recomputes the table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TUNE_SEED_OFFSET = 10_000


def _objectives() -> dict:
    from spn_torch.lane.temperature import FITS, fit_temperature_ece

    out = {"nll": FITS["nll"], "brier": FITS["brier"], "match": FITS["match"]}
    for b in (5, 10, 15):  # ECE fitted with b bins (always measured with --bins)
        out[f"ece{b}"] = lambda x, y, b=b: fit_temperature_ece(x, y, bins=b)
    return out


OBJECTIVES = ("nll", "brier", "match", "ece5", "ece10", "ece15")


def compose(overrides: list[str]) -> dict:
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(Path(__file__).resolve().parents[1] / "configs"), version_base=None):
        cfg = hydra_compose(config_name="config", overrides=overrides)
    return OmegaConf.to_container(cfg, resolve=True)


def scores_for_seed(seed: int, out: Path, pool_tracks: int, pool_n: int, tune_n: int, tune_tracks: int,
                    train_overrides: list[str] | None = None) -> dict:
    """Uncalibrated class scores of seed ``seed``'s default policy on every set (cached)."""
    path = out / f"scores_seed{seed}.npz"
    if path.exists():
        return dict(np.load(path))
    import torch

    from spn_torch.lane import pipeline
    from spn_torch.lane.datasets import CALIBRATION_SEED_OFFSET
    from spn_torch.lane.world.config import WorldConfig
    from spn_torch.lane.world.dataset import make_dataset

    cfg = compose([f"seed={seed}", "progress=false", "tensorboard=false", "closed_loop.enabled=false",
                   "latency_repeats=5", "data.calibration_frames=0",
                   "data.calibration_fit=validation", *(train_overrides or [])])
    captured = {}
    load = pipeline.load_lane_data

    def capture(dcfg):
        captured["data"] = load(dcfg)
        return captured["data"]

    pipeline.load_lane_data = capture  # the run's own splits, without rendering them twice
    t0 = time.perf_counter()
    metrics = pipeline.run(cfg, out / f"run_seed{seed}")
    pipeline.load_lane_data = load
    print(f"seed {seed}: trained in {time.perf_counter() - t0:.0f} s, test acc {metrics['accuracy']:.3f}", flush=True)
    policy = torch.jit.load(str(out / f"run_seed{seed}" / "policy.pt"))
    temp = float(metrics["calibration"]["temperature"])

    def score(frames: np.ndarray) -> np.ndarray:  # T * log_softmax(z / T) = z - const per row
        with torch.inference_mode():
            outs = [temp * policy.log_posterior(torch.from_numpy(np.ascontiguousarray(frames[i:i + 256]))).double().numpy()
                    for i in range(0, len(frames), 256)]
        return np.concatenate(outs)

    def parts(frames: np.ndarray) -> np.ndarray:  # (n, 2): log P(pixels), log p(appearance)
        with torch.inference_mode():
            outs = []
            for i in range(0, len(frames), 256):
                lp, la = policy.log_evidence_parts(torch.from_numpy(np.ascontiguousarray(frames[i:i + 256])))
                outs.append(np.stack([lp.double().numpy(), la.double().numpy()], 1))
        return np.concatenate(outs)

    data = captured["data"]
    from spn_torch.lane.splits import with_validation
    data = with_validation(data, float(cfg["data"]["validation_fraction"]), seed, cfg["data"]["validation_split"])
    world = WorldConfig.from_mapping(cfg["data"]["world"], where="data.world")
    t0 = time.perf_counter()
    pf, pl, info = make_dataset(pool_n, seed=CALIBRATION_SEED_OFFSET + seed, n_tracks=pool_tracks, world=world,
                                return_info=True)
    tf, tl, tinfo = make_dataset(tune_n, seed=TUNE_SEED_OFFSET + seed, n_tracks=tune_tracks, world=world,
                                 return_info=True)
    print(f"seed {seed}: rendered pool + tuning set in {time.perf_counter() - t0:.0f} s", flush=True)
    res = {"valid_s": score(data.valid_frames), "valid_y": data.valid_labels,
           "test_s": score(data.test_frames), "test_y": data.test_labels,
           "pool_s": score(pf), "pool_y": pl, "pool_track": np.asarray(info["track_index"]),
           "tune_s": score(tf), "tune_y": tl, "tune_track": np.asarray(tinfo["track_index"]),
           "valid_e": parts(data.valid_frames), "test_e": parts(data.test_frames), "pool_e": parts(pf),
           "tune_e": parts(tf)}
    np.savez(path, **res)
    return res


DENSE_SEED_OFFSET = 1_500_000


def dense_for_seed(seed: int, out: Path, tracks: int, n: int, sc: dict) -> None:
    """Adds ``dense_s``/``dense_y``/``dense_track`` to ``sc``: ``n`` frames of ``tracks`` more held-out
    worlds (more frames per world than the pool; seed 1,500,000 + seed), scored by the seed's policy (cached)."""
    path = out / f"dense_seed{seed}_{tracks}x{n}.npz"
    if not path.exists():
        import torch

        from spn_torch.lane.world.config import WorldConfig
        from spn_torch.lane.world.dataset import make_dataset

        run = out / f"run_seed{seed}"
        temp = float(json.loads((run / "metrics.json").read_text())["calibration"]["temperature"])
        policy = torch.jit.load(str(run / "policy.pt"))
        cfg = compose([f"seed={seed}"])
        world = WorldConfig.from_mapping(cfg["data"]["world"], where="data.world")
        t0 = time.process_time()
        f, y, info = make_dataset(n, seed=DENSE_SEED_OFFSET + seed, n_tracks=tracks, world=world, return_info=True)
        print(f"seed {seed}: dense pool ({n} frames, {tracks} worlds) rendered in {time.process_time() - t0:.1f} s CPU", flush=True)
        with torch.inference_mode():
            s = np.concatenate([temp * policy.log_posterior(torch.from_numpy(np.ascontiguousarray(f[i:i + 256]))).double().numpy()
                                for i in range(0, len(f), 256)])
        np.savez(path, dense_s=s, dense_y=y, dense_track=np.asarray(info["track_index"]))
    sc.update(dict(np.load(path)))


def candidates(pool_tracks: int, pool_n: int, dense_tracks: int = 0) -> list[dict]:
    """Fit on validation; or on all pool frames of the first M worlds, or N of the 64 worlds' frames."""
    out = [{"fit": "validation", "M": 0, "N": 0, "objective": o} for o in OBJECTIVES]
    sizes = [(m, None) for m in (8, 16, 32, 64, 128) if m <= pool_tracks] + [(pool_tracks, n) for n in (150, 300)]
    for m, n in sizes:
        for fit in ("calibration", "pooled"):
            for o in OBJECTIVES:
                out.append({"fit": fit, "M": m, "N": n, "objective": o})
    dense = [(m, None) for m in (4, 8, 16, 32, 64) if m <= dense_tracks]
    dense += [(dense_tracks, n) for n in (160, 320, 640) if dense_tracks]
    for m, n in dense:  # the dense pool: more frames per world
        for o in ("nll", "brier", "match"):
            out.append({"fit": "dense", "M": m, "N": n, "objective": o})
    return out


def fit_rows(sc: dict, cand: dict, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows a candidate fits on: validation, the first M pool worlds (N frames), or both."""
    parts = []
    if cand["fit"] in ("validation", "pooled"):
        parts.append((sc["valid_s"], sc["valid_y"]))
    if cand["fit"] in ("calibration", "pooled", "dense"):
        pool = "dense" if cand["fit"] == "dense" else "pool"
        idx = np.flatnonzero(sc[f"{pool}_track"] < cand["M"])
        idx = np.random.default_rng(seed).permutation(idx)[: cand["N"] or len(idx)]
        parts.append((sc[f"{pool}_s"][idx], sc[f"{pool}_y"][idx]))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def fit_temperature_bias(scores: np.ndarray, labels: np.ndarray) -> tuple[float, np.ndarray]:
    """``(T, b (C,))`` minimizing the NLL of ``softmax(scores / T + b)`` (b[0] = 0): a richer map than one T."""
    from scipy.optimize import minimize

    def nll(p: np.ndarray) -> float:
        z = scores / np.exp(p[0]) + np.concatenate([[0.0], p[1:]])
        z = z - z.max(1, keepdims=True)
        return float(-(z[np.arange(len(labels)), labels] - np.log(np.exp(z).sum(1))).mean())

    p = minimize(nll, np.zeros(scores.shape[1]), method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-7}).x
    return float(np.exp(p[0])), np.concatenate([[0.0], p[1:]])


def main() -> int:
    from spn_torch.lane.calibration import calibration_summary
    from spn_torch.lane.temperature import softmax

    fits = _objectives()

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    ap.add_argument("--out", default="/tmp/calib_bench")
    ap.add_argument("--pool-tracks", type=int, default=64)
    ap.add_argument("--pool-n", type=int, default=640)
    ap.add_argument("--tune-n", type=int, default=1000)
    ap.add_argument("--tune-tracks", type=int, default=32)
    ap.add_argument("--dense-tracks", type=int, default=0, help="a second pool with more frames per world (0: none)")
    ap.add_argument("--dense-n", type=int, default=1280)
    ap.add_argument("--bins", type=int, default=10)
    ap.add_argument("--train", nargs="*", default=[], metavar="OVERRIDE",
                    help="train.py overrides of the trained policy (training-side choices; use a separate --out)")
    ap.add_argument("--only-cache", action="store_true", help="train and score, print no table")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scores = {s: scores_for_seed(s, out, args.pool_tracks, args.pool_n, args.tune_n, args.tune_tracks, args.train)
              for s in args.seeds}
    if args.dense_tracks:
        for s, sc in scores.items():
            dense_for_seed(s, out, args.dense_tracks, args.dense_n, sc)
    if args.only_cache:
        return 0
    rows = []
    for cand in candidates(args.pool_tracks, args.pool_n, args.dense_tracks):
        per = []
        for s, sc in scores.items():
            x, y = fit_rows(sc, cand, s)
            t = fits[cand["objective"]](x, y)
            tune = calibration_summary(softmax(sc["tune_s"] / t), sc["tune_y"], args.bins)
            test = calibration_summary(softmax(sc["test_s"] / t), sc["test_y"], args.bins)
            per.append((t, tune, test))
        rows.append({**cand, "n_fit": int(len(fit_rows(sc, cand, s)[1])), "T": [p[0] for p in per],
                     "tune_ece": [p[1]["ece"] for p in per],
                     "tune_gap": [p[1]["mean_confidence"] - p[1]["accuracy"] for p in per],
                     "tune_nll": [p[1]["nll"] for p in per],
                     "test_ece": [p[2]["ece"] for p in per],
                     "test_gap": [p[2]["mean_confidence"] - p[2]["accuracy"] for p in per]})
    print(f"seeds {args.seeds}; tuning set {args.tune_n} frames / {args.tune_tracks} worlds per seed; ECE {args.bins} bins")
    raw = [calibration_summary(softmax(sc["tune_s"]), sc["tune_y"], args.bins) for sc in scores.values()]
    print("tuning accuracy per seed " + "/".join(f"{r['accuracy']:.3f}" for r in raw)
          + f" (mean {np.mean([r['accuracy'] for r in raw]):.3f}); uncalibrated tuning ECE "
          + "/".join(f"{r['ece']:.3f}" for r in raw) + f", conf-acc {np.mean([r['mean_confidence'] - r['accuracy'] for r in raw]):+.3f}")
    print("| fit on | M worlds | N frames | objective | T per seed | tuning ECE (mean, max) | tuning conf-acc (mean, max abs) | tuning NLL |")
    print("|---|---|---|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: np.mean(r["tune_ece"])):
        print(f"| {r['fit']} | {r['M'] or '-'} | {r['n_fit'] if r['M'] else '-'} | {r['objective']} | {'/'.join(f'{t:.2f}' for t in r['T'])} | "
              f"{np.mean(r['tune_ece']):.3f}, {np.max(r['tune_ece']):.3f} | {np.mean(r['tune_gap']):+.3f}, "
              f"{np.max(np.abs(r['tune_gap'])):.3f} | {np.mean(r['tune_nll']):.3f} |")
    oracle = []
    for s, sc in scores.items():  # a bound, not a candidate: T fitted (NLL) on the tuning set itself
        t = fits["nll"](sc["tune_s"], sc["tune_y"])
        oracle.append((t, calibration_summary(softmax(sc["tune_s"] / t), sc["tune_y"], args.bins)))
    print(f"| (bound: T fitted on the tuning set itself) | | | nll | {'/'.join(f'{t:.2f}' for t, _ in oracle)} | "
          f"{np.mean([o['ece'] for _, o in oracle]):.3f}, {np.max([o['ece'] for _, o in oracle]):.3f} | "
          f"{np.mean([o['mean_confidence'] - o['accuracy'] for _, o in oracle]):+.3f}, "
          f"{np.max([abs(o['mean_confidence'] - o['accuracy']) for _, o in oracle]):.3f} | "
          f"{np.mean([o['nll'] for _, o in oracle]):.3f} |")
    for m in sorted({16, args.pool_tracks}):  # a richer map, reported only: T and a bias per class (NLL)
        per = []
        for s, sc in scores.items():
            x, y = fit_rows(sc, {"fit": "calibration", "M": m, "N": None}, s)
            t, bias = fit_temperature_bias(x, y)
            per.append(calibration_summary(softmax(sc["tune_s"] / t + bias), sc["tune_y"], args.bins))
        print(f"| (richer map, not a candidate: T + bias per class) | {m} | | nll | | "
              f"{np.mean([p['ece'] for p in per]):.3f}, {np.max([p['ece'] for p in per]):.3f} | "
              f"{np.mean([p['mean_confidence'] - p['accuracy'] for p in per]):+.3f}, "
              f"{np.max([abs(p['mean_confidence'] - p['accuracy']) for p in per]):.3f} | "
              f"{np.mean([p['nll'] for p in per]):.3f} |")
    print("\ntest split (after choosing; never used to choose): ECE mean/max, conf-acc mean, per seed ECE")
    for r in sorted(rows, key=lambda r: np.mean(r["tune_ece"]))[:12] + [r for r in rows if r["fit"] == "validation"]:
        print(f"  {r['fit']:<11} M={r['M']:<3} n={r['n_fit']:<4} {r['objective']:<6} test ECE {np.mean(r['test_ece']):.3f} "
              f"(max {np.max(r['test_ece']):.3f}), conf-acc {np.mean(r['test_gap']):+.3f}; "
              f"{'/'.join(f'{e:.3f}' for e in r['test_ece'])}")
    (out / "candidates.json").write_text(json.dumps(rows, indent=1))
    print("\ntest figures of every candidate (for the record, not for choosing): candidates.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
