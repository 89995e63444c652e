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
``--out`` (``scores_seed{S}.npz``, with each set's log P(pixels) and log p(appearance) and the
tuning set's world ids), so a rerun only recomputes the table.

Beyond one temperature (``--evidence``): a temperature of the frame's own evidence, ``log T(x) =
a + b z(x)`` (:func:`spn_torch.lane.temperature.fit_evidence_temperature`, NLL on the first
``--evidence-worlds`` pool worlds), for ``z`` the standardised top class score (what
``data.calibration_map=evidence`` applies), log P(pixels), log p(appearance), log P(frame)
(their sum) or the entropy of the uncalibrated posterior. ``--bootstrap R`` then draws R test-like
sets from the tuning set (8 of its worlds with replacement, 500 frames within them with
replacement; repeated frames make this draw pessimistic) and, without repeats, half of its
worlds with all their frames (about 500 frames of 16 worlds: milder than 8 worlds), and reports
how often the ECE is <= 0.05, also for labels drawn from the model's own probabilities (a
perfectly calibrated model with the same confidences: the floor that 500 frames and 10 bins set).
``--latency RUN`` times a run's ``policy.pt`` with its map against one temperature.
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
                   "data.calibration_fit=validation", "data.calibration_map=temperature", *(train_overrides or [])])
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


def _features(sc: dict, part: str) -> dict:
    """Per-frame features ``(n,)`` of set ``part`` (pool / tune / test / valid) for the evidence maps."""
    from scipy.special import log_softmax

    log_post = log_softmax(sc[f"{part}_s"], axis=1)  # the cached scores are the raw ones up to a shift per row
    e = sc[f"{part}_e"]
    return {"top class score (the default)": e[:, 0] + log_post.max(1), "log P(pixels)": e[:, 0],
            "log p(appearance)": e[:, 1], "log P(frame)": e[:, 0] + e[:, 1],
            "posterior entropy": -(np.exp(log_post) * log_post).sum(1)}


def evidence_table(scores: dict, worlds: int, bins: int, bootstrap: int) -> None:
    """Tuning-set calibration of one temperature against evidence maps, per seed; then test-like draws."""
    from spn_torch.lane.calibration import calibration_summary, expected_calibration_error
    from spn_torch.lane.temperature import fit_evidence_temperature, fit_temperature, softmax

    per: dict = {}
    probs: dict = {}
    for s, sc in scores.items():
        x, y = fit_rows(sc, {"fit": "calibration", "M": worlds, "N": None}, s)
        idx = np.flatnonzero(sc["pool_track"] < worlds)
        fit_f, tune_f, test_f = _features(sc, "pool"), _features(sc, "tune"), _features(sc, "test")
        t = fit_temperature(x, y)
        maps = {"one temperature (NLL)": (np.full(len(sc["tune_y"]), t), np.full(len(sc["test_y"]), t), f"T {t:.2f}")}
        for name in fit_f:
            m = fit_evidence_temperature(sc["pool_s"][idx], fit_f[name][idx], sc["pool_y"][idx])
            sd = float(fit_f[name][idx].std())
            maps[name] = (np.exp(m.log_temperature(tune_f[name])), np.exp(m.log_temperature(test_f[name])),
                          f"a {m.log_t0:+.2f} b {m.slope * sd:+.2f}")
        for name, (t_tune, t_test, coef) in maps.items():
            p_tune = softmax(sc["tune_s"] / t_tune[:, None])
            per.setdefault(name, []).append((calibration_summary(p_tune, sc["tune_y"], bins),
                                             calibration_summary(softmax(sc["test_s"] / t_test[:, None]), sc["test_y"], bins), coef))
            probs[(name, s)] = p_tune
    seeds = list(scores)
    print(f"seeds {seeds}; maps fitted (NLL) on all pool frames of the first {worlds} worlds; tuning set ECE {bins} bins")
    print("| map: log T = a + b z, z standardised | tuning ECE per seed | mean (max) | conf - acc mean (max abs) | tuning NLL | a, b per seed |")
    print("|---|---|---|---|---|---|")
    for name, rows in per.items():
        e = [r[0]["ece"] for r in rows]
        g = [r[0]["mean_confidence"] - r[0]["accuracy"] for r in rows]
        print(f"| {name} | {' / '.join(f'{v:.3f}' for v in e)} | {np.mean(e):.3f} ({np.max(e):.3f}) | {np.mean(g):+.3f} "
              f"({np.max(np.abs(g)):.3f}) | {np.mean([r[0]['nll'] for r in rows]):.4f} | {'; '.join(r[2] for r in rows)} |")
    print("\ntest split (for the record, after choosing): ECE per seed; conf - acc per seed; accuracy")
    for name, rows in per.items():
        ece = " / ".join(f"{r[1]['ece']:.3f}" for r in rows)
        gap = " / ".join(f"{r[1]['mean_confidence'] - r[1]['accuracy']:+.3f}" for r in rows)
        acc = " / ".join(f"{r[1]['accuracy']:.3f}" for r in rows)
        print(f"  {name:<30} ECE {ece} (mean {np.mean([r[1]['ece'] for r in rows]):.3f}); conf-acc {gap}; acc {acc}")
    if not bootstrap:
        return
    print(f"\ntest-like draws from the tuning set ({bootstrap} per seed: 8 worlds with replacement, 500 frames within them "
          "with replacement): median ECE, P(ECE <= 0.05); 'perfect': labels drawn from the model's own probabilities")
    for name in ("one temperature (NLL)", "top class score (the default)"):
        p_real, p_perfect, p_half = [], [], []
        for s, sc in scores.items():
            rng = np.random.default_rng(s)
            p, y, tr = probs[(name, s)], sc["tune_y"], sc["tune_track"]
            by = [np.flatnonzero(tr == w) for w in np.unique(tr)]
            real, perfect, half = [], [], []
            for _ in range(bootstrap):
                half_w = rng.choice(len(by), len(by) // 2, replace=False)  # distinct frames: half the worlds, all their frames
                i = np.concatenate([by[w] for w in half_w])
                half.append(expected_calibration_error(p[i], y[i], bins))
                ws = rng.choice(len(by), 8, replace=True)
                i = np.concatenate([rng.choice(by[w], 500 // 8 + (j < 500 % 8), replace=True) for j, w in enumerate(ws)])
                real.append(expected_calibration_error(p[i], y[i], bins))
                draw = (rng.random(len(i))[:, None] > np.cumsum(p[i], 1)).sum(1)  # a label from each frame's own posterior
                perfect.append(expected_calibration_error(p[i], draw, bins))
            real, perfect, half = np.array(real), np.array(perfect), np.array(half)
            p_real.append(np.mean(real <= 0.05))
            p_half.append(np.mean(half <= 0.05))
            p_perfect.append(np.mean(perfect <= 0.05))
            print(f"  {name:<30} seed {s}: real labels median {np.median(real):.3f}, P {p_real[-1]:.2f}; "
                  f"perfect median {np.median(perfect):.3f} (90th pct {np.quantile(perfect, 0.9):.3f}), P {p_perfect[-1]:.2f}; "
                  f"half the worlds, no repeats: median {np.median(half):.3f}, P {p_half[-1]:.2f}")
        print(f"  {name:<30} P(every seed <= 0.05): real labels {np.prod(p_real):.4f}, half the worlds {np.prod(p_half):.3f}, "
              f"perfectly calibrated {np.prod(p_perfect):.3f}")


def map_latency(run: Path, rounds: int, repeats: int = 300) -> None:
    """Single-frame ms of ``run``'s ``policy.pt`` with its evidence map against the same file with one
    temperature (``t_slope`` = 0), both frozen as ``deploy.runtime`` runs them, one thread, interleaved rounds."""
    import torch

    from deploy.runtime import frozen_copy
    from spn_torch.lane.world.dataset import make_dataset

    torch.set_num_threads(1)
    mapped, plain = torch.jit.load(str(run / "policy.pt")), torch.jit.load(str(run / "policy.pt"))
    if mapped.t_slope == 0.0:
        raise SystemExit(f"{run}/policy.pt has no evidence temperature map")
    plain.t_slope = 0.0
    policies = {"evidence map": frozen_copy(mapped), "one temperature": frozen_copy(plain)}
    x = torch.from_numpy(make_dataset(2, seed=5, n_tracks=1)[0][:1])
    ms: dict = {k: [] for k in policies}
    with torch.inference_mode():
        for _ in range(rounds):
            for name, pol in policies.items():
                for _ in range(20):
                    pol(x)
                t = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    pol(x)
                    t.append(time.perf_counter() - t0)
                ms[name].append(1e3 * float(np.median(t)))
    for name, v in ms.items():
        print(f"{name}: median of {rounds} round medians {np.median(v):.4f} ms ({' '.join(f'{m:.4f}' for m in v)})")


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
    ap.add_argument("--evidence", action="store_true", help="only the evidence temperature maps (and --bootstrap)")
    ap.add_argument("--evidence-worlds", type=int, default=32, help="pool worlds the maps are fitted on")
    ap.add_argument("--bootstrap", type=int, default=0, help="test-like draws from the tuning set (0: none)")
    ap.add_argument("--latency", type=Path, default=None, metavar="RUN",
                    help="only time RUN/policy.pt with its evidence map against one temperature (9 rounds)")
    args = ap.parse_args()
    if args.latency:
        map_latency(args.latency, 9)
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scores = {s: scores_for_seed(s, out, args.pool_tracks, args.pool_n, args.tune_n, args.tune_tracks, args.train)
              for s in args.seeds}
    if args.dense_tracks:
        for s, sc in scores.items():
            dense_for_seed(s, out, args.dense_tracks, args.dense_n, sc)
    if args.only_cache:
        return 0
    if args.evidence:
        evidence_table(scores, args.evidence_worlds, args.bins, args.bootstrap)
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
