"""Issue 11's measurements: convspn against the baselines on the synthetic 500/500 protocol.

    python benchmarks/bench_convspn.py --out /tmp/bench_convspn --seeds 0 1 2 \
        --runs d em hd s cnn_b cnn_q4 [--set weights.hybrid=0.5 ...]

Each run is ``train.py``'s job (``spn_torch.lane.pipeline.run``) with the default config plus
the run's overrides, in ``<out>/<run>_s<seed>/`` (a finished run is reused). Then, per run:
test accuracy, calibration (ECE and mean confidence before/after the validation temperature),
accuracy on held-out worlds (frames of other tracks/appearance seeds and of a lower, flatter
camera) and on the real pi_car recording (25 labelled frames), the OOD ROC AUC of the policy's
own score (SPN: log P(frame), networks: max-softmax) for the real robot frames, hand-over-lens
and dark frames against the test frames, and the latency of every ``policy.pt`` measured in
this process, interleaved (one thread, median). Prints markdown tables; writes
``<out>/bench.json``. Selection happens on validation: nothing here feeds back into a config.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RUNS = {
    "d": ["weights=d"],
    "g": ["weights=g"],
    "hd": ["weights=hd"],
    "hg": ["weights=hg"],
    "em": ["weights=em"],
    "s": ["weights=s"],  # the untrained initialisation
    "cnn_b": ["model=cnn", "preprocess=binarize"],
    "cnn_q4": ["model=cnn", "preprocess=q4"],
    "dfn_b": ["model=dfn", "preprocess=binarize"],
    "learnspn_b": ["structure=learnspn", "weights=hd", "preprocess=binarize"],
    "learnspn_search": ["structure=learnspn_search", "weights=hd", "preprocess=binarize", "augment=none"],
    "d_noaug": ["weights=d", "augment=none"],
    "cnn_b_noaug": ["model=cnn", "preprocess=binarize", "augment=none"],
    "cnn_q4_noaug": ["model=cnn", "preprocess=q4", "augment=none"],
    "d_hybrid": ["weights=d", "weights.hybrid=1.0"],
    "d_q4": ["weights=d", "preprocess=q4"],
}
SHARED = Path(__file__).resolve().parents[2] / "shared"


def compose(overrides: list[str]) -> dict:
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(Path(__file__).resolve().parents[1] / "configs"), version_base=None):
        cfg = hydra_compose(config_name="config", overrides=overrides)
    return OmegaConf.to_container(cfg, resolve=True)


def train(name: str, seed: int, out: Path, extra: list[str]) -> Path:
    from spn_torch.lane.pipeline import run

    folder = out / f"{name}_s{seed}"
    done = folder / "metrics.json"
    if done.is_file() and json.loads(done.read_text()).get("status") == "ok":
        return folder
    cfg = compose(RUNS[name] + [f"seed={seed}", "progress=false", "tensorboard=false"] + extra)
    t0 = time.perf_counter()
    run(cfg, folder)
    print(f"trained {folder.name} in {time.perf_counter() - t0:.0f} s", flush=True)
    return folder


def held_out_worlds(n: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from spn_torch.lane.data import load_pi_car_recording
    from spn_torch.lane.render import Camera, make_dataset

    worlds = {
        "other_seed": make_dataset(n, seed=7777, n_tracks=8),
        "low_camera": make_dataset(n, seed=7778, n_tracks=8, camera=Camera(height=0.14, pitch=np.radians(14.0))),
    }
    rec = SHARED / "data" / "pi_car_recording"
    if rec.is_dir():
        frames, labels, _ = load_pi_car_recording(rec)
        worlds["pi_car_real"] = (frames, labels)
    return worlds


def evaluate(folder: Path, worlds: dict, shifts: dict) -> dict:
    from spn_torch.lane import ood
    from spn_torch.lane.datasets import load_lane_data
    from spn_torch.lane.pipeline import predict
    from spn_torch.lane.policy import load_policy

    m = json.loads((folder / "metrics.json").read_text())
    policy, meta = load_policy(folder / "policy.pt")
    data = load_lane_data(m["config"]["data"])
    res = {"accuracy": m["accuracy"], "validation_accuracy": m.get("validation_accuracy"),
           "calibration": m.get("calibration"), "weight_seconds": m.get("weight_seconds"),
           "total_seconds": m.get("total_seconds"), "edges": m.get("edges"), "parameters": m.get("parameters")}
    for name, (frames, labels) in worlds.items():
        res[f"acc_{name}"] = float((predict(policy, frames).argmax(1) == labels).mean())
    test_scores = ood.ood_scores(policy, data.test_frames)
    res["ood_auc"] = {name: ood.roc_auc(test_scores, ood.ood_scores(policy, frames)) for name, frames in shifts.items()}
    res["ood_score"] = "log P(x)" if hasattr(policy, "log_evidence") else "max-softmax"
    return res


def latencies(folders: list[Path], repeats: int, rounds: int = 3) -> dict[str, float]:
    """Median ms per frame of each policy.pt, interleaved over ``rounds`` so load hits all alike."""
    from spn_torch.lane.pipeline import measure_latency
    from spn_torch.lane.render import make_dataset

    frame = make_dataset(1, seed=3)[0][0]
    mods = {f.name: torch.jit.load(str(f / "policy.pt")) for f in folders}
    times: dict[str, list[float]] = {k: [] for k in mods}
    for _ in range(rounds):
        for k, mod in mods.items():
            times[k].append(measure_latency(mod, frame, repeats))
    return {k: float(np.median(v)) for k, v in times.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_convspn"))
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    ap.add_argument("--runs", nargs="*", default=["d", "em", "hd", "s", "cnn_b", "cnn_q4"])
    ap.add_argument("--set", nargs="*", default=[], help="extra overrides for every SPN run (e.g. weights.hybrid=0.5)")
    ap.add_argument("--n-world", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    folders = []
    for seed in args.seeds:
        for name in args.runs:
            extra = args.set if not name.startswith(("cnn", "dfn")) else []
            folders.append(train(name, seed, args.out, extra))
    from spn_torch.lane import ood

    worlds = held_out_worlds(args.n_world)
    shifts = {"real_robot": ood.load_real_frames(SHARED) if SHARED.is_dir() else np.zeros((0, 45, 80, 3), np.uint8),
              "hand": ood.shifted_frames("hand", 200, seed=1005), "dark": ood.shifted_frames("dark", 200, seed=1002)}
    shifts = {k: v for k, v in shifts.items() if len(v)}
    results = {f.name: evaluate(f, worlds, shifts) for f in folders}
    lat = latencies(folders, args.repeats)
    for k, v in lat.items():
        results[k]["ms_per_frame"] = v
    (args.out / "bench.json").write_text(json.dumps(results, indent=2))
    print(f"\n{time.strftime('%Y-%m-%d %H:%M')}, torch {torch.__version__}, {torch.get_num_threads()} thread\n")
    world_names = [k[4:] for k in next(iter(results.values())) if k.startswith("acc_")]
    shift_names = list(shifts)
    print("| run | test acc | val acc | " + " | ".join(f"acc {w}" for w in world_names)
          + " | ECE raw / cal | conf cal | " + " | ".join(f"AUC {s}" for s in shift_names) + " | ms/frame | train s |")
    print("|---" * (6 + len(world_names) + len(shift_names)) + "|")
    for name, r in results.items():
        cal = r["calibration"] or {}
        print(f"| {name} | {100 * r['accuracy']:.1f} | {100 * (r['validation_accuracy'] or float('nan')):.1f} | "
              + " | ".join(f"{100 * r['acc_' + w]:.1f}" for w in world_names)
              + f" | {cal.get('ece_raw', float('nan')):.3f} / {cal.get('ece', float('nan')):.3f} | "
              f"{cal.get('mean_confidence', float('nan')):.3f} | "
              + " | ".join(f"{r['ood_auc'].get(s, float('nan')):.3f}" for s in shift_names)
              + f" | {r['ms_per_frame']:.3f} | {r['weight_seconds']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
