"""Choose and report the appearance factor of log P(frame) (docs/benchmarks.md, "Out-of-distribution evidence" I and II).

    python benchmarks/bench_appearance.py RUN_S0 RUN_S1 RUN_S2            # tuning grid (seeds >= 3000)
    python benchmarks/bench_appearance.py RUN_S0 RUN_S1 RUN_S2 --report   # reported seeds and real frames, once

Each RUN is a ``train.py`` run folder of the default SPN. Per run the pixel factor log P(pixels)
(the policy's own) and the appearance features (versions 2 and 3) of every frame set are computed
once and cached in ``RUN/appearance_sets3.npz`` (``appearance_report3.npz`` for ``--report``);
candidate appearance models are refitted on the run's augmented training frames. Tuning sets: hand
frames of seeds 3000 and 3001, the same with sensor grain on the blob (``hand_grain``), dark frames
of seed 3002; false alarms at two thresholds, the 1 % quantile of the validation frames (``v``: on
the run's calibration frames and on ``make_dataset(400, seed=5000 + seed, n_tracks=20)``) and of the
calibration frames (``c``, what ``train.py`` writes since features version 3: on the test frames
and the other worlds). ``--report``: hand / hand_grain seed 1005, dark seed 1002 and the real robot
frames (as ``bench_convspn.py``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from spn_torch.lane import ood
from spn_torch.lane.augment import augment_frames
from spn_torch.lane.datasets import load_lane_data
from spn_torch.lane.frame_stats import DEFAULT_GRID, frame_features
from spn_torch.lane.pipeline import check_config
from spn_torch.lane.policy import load_policy
from spn_torch.lane.render import make_dataset
from spn_torch.lane.splits import with_validation
from spn_torch.layers.gaussian import fit_low_rank_gaussian, fit_multivariate_gaussian

SHARED = Path(__file__).resolve().parents[2] / "shared"


def frame_sets(folder: Path, report: bool) -> dict[str, np.ndarray]:
    """``{name_pix, name_feat2, name_feat3}`` of every frame set of one run (cached in the folder)."""
    cache = folder / ("appearance_report3.npz" if report else "appearance_sets3.npz")
    if cache.is_file():
        return dict(np.load(cache))
    cfg = json.loads((folder / "metrics.json").read_text())["config"]
    seed = int(cfg["seed"])
    policy, _ = load_policy(folder / "policy.pt")
    data = load_lane_data(cfg["data"])
    data = with_validation(data, float(cfg["data"].get("validation_fraction", 0.0) or 0.0), seed,
                           str(cfg["data"].get("validation_split", "frames")))
    train, _ = augment_frames(data.train_frames, data.train_labels, check_config(cfg), seed=seed)
    sets = {"train": train, "valid": data.valid_frames, "test": data.test_frames[:300], "calib": data.calib_frames}
    if report:
        sets.update(hand=ood.shifted_frames("hand", 200, 1005), hand_grain=ood.shifted_frames("hand_grain", 200, 1005),
                    dark=ood.shifted_frames("dark", 200, 1002), real=ood.load_real_frames(SHARED))
    else:
        sets.update(other=make_dataset(400, seed=5000 + seed, n_tracks=20)[0],
                    hand=np.concatenate([ood.shifted_frames("hand", 200, 3000), ood.shifted_frames("hand", 200, 3001)]),
                    hand_grain=np.concatenate([ood.shifted_frames("hand_grain", 200, 3000),
                                               ood.shifted_frames("hand_grain", 200, 3001)]),
                    dark=ood.shifted_frames("dark", 200, 3002))
    out = {}
    for name, frames in sets.items():
        out[name + "_pix"] = ood.evidence_part_scores(policy, frames, 0)
        for version in (2, 3):
            out[f"{name}_feat{version}"] = torch.cat([
                frame_features(torch.from_numpy(np.ascontiguousarray(frames[i:i + 512])), *DEFAULT_GRID, version)
                for i in range(0, len(frames), 512)]).numpy()
    np.savez(cache, **out)
    return out


def evaluate(sets: dict[str, np.ndarray], density, version: int) -> dict[str, float]:
    """AUCs of log P(x) = pixels + appearance and false alarms (%) at the validation (``v``) and the
    calibration-frame (``c``) 1 % quantile."""
    names = [k[:-4] for k in sets if k.endswith("_pix")]
    total = {n: sets[n + "_pix"] + density(torch.from_numpy(sets[f"{n}_feat{version}"])).numpy() for n in names}
    res = {f"auc_{n}": ood.roc_auc(total["test"], total[n]) for n in ("hand", "hand_grain", "dark", "real")
           if n in total and len(total[n])}
    thr_v, thr_c = np.quantile(total["valid"], 0.01), np.quantile(total["calib"], 0.01)
    res.update({f"fa_v_{n}": 100.0 * float(np.mean(total[n] < thr_v)) for n in ("test", "calib", "other") if n in total})
    res.update({f"fa_c_{n}": 100.0 * float(np.mean(total[n] < thr_c)) for n in ("test", "other") if n in total})
    for n in ("real", "hand", "dark"):
        if n in total and len(total[n]):
            res[f"flag_c_{n}"] = 100.0 * float(np.mean(total[n] < thr_c))
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--report", action="store_true", help="the reported seeds and the real frames (once, after the choice)")
    ap.add_argument("--versions", type=int, nargs="*", default=[2, 3], help="features versions of the grid")
    ap.add_argument("--ranks", type=int, nargs="*", default=[10, 20, 40, 80])
    ap.add_argument("--shrinkages", type=float, nargs="*", default=[0.0, 0.1, 0.2, 0.4])
    ap.add_argument("--cap", type=float, default=3.0)
    args = ap.parse_args()
    sets = [frame_sets(folder, args.report) for folder in args.runs]
    models = {"v2 diagonal": (2, lambda z: fit_multivariate_gaussian(z, 1.0)),
              "v2 rank 40, cap 3, shrinkage 0.4": (2, lambda z: fit_low_rank_gaussian(z, 40, 3.0, 0.4))}
    if args.report:
        models["v3 rank 20, cap 3, shrinkage 0"] = (3, lambda z: fit_low_rank_gaussian(z, 20, 3.0, 0.0))
        models["v3 rank 20, cap 3, shrinkage 0.4"] = (3, lambda z: fit_low_rank_gaussian(z, 20, 3.0, 0.4))
    else:
        for v in args.versions:
            for r in args.ranks:
                for a in args.shrinkages:
                    models[f"v{v} rank {r}, cap {args.cap:g}, shrinkage {a:g}"] = (
                        v, lambda z, r=r, a=a: fit_low_rank_gaussian(z, r, args.cap, a))
    for name, (version, fit) in models.items():
        per_seed = [evaluate(s, fit(torch.from_numpy(s[f"train_feat{version}"])), version) for s in sets]
        keys = per_seed[0].keys()
        print(f"{name}: " + " | ".join(f"{k} " + " / ".join(f"{p[k]:.3f}" if k.startswith("auc") else f"{p[k]:.1f}" for p in per_seed)
                                       for k in keys), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
