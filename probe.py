"""Measure what only a probabilistic policy can do, on trained run folders.

    python probe.py outputs/.../ --cnn outputs/.../ [--extra outputs/.../ ...]

The first folder holds an SPN ``policy.pt`` (and the ``metrics.json`` whose data config
regenerates its train/test frames); ``--cnn`` a network baseline, ``--extra`` more SPN runs
for the calibration table. Writes ``probe.json``, ``probe/reliability.png`` and the insight
PNGs (``insight/``, also to TensorBoard) into the SPN run folder and prints markdown tables:
OOD AUC per shift, accuracy vs occlusion, ECE per method.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List

import numpy as np
import torch

from spn_torch.lane import calibration, insight, occlusion, ood
from spn_torch.lane.datasets import load_lane_data
from spn_torch.lane.pipeline import predict, preprocess_frames
from spn_torch.lane.policy import load_policy
from spn_torch.lane.progress import Steps, bar

DEFAULT_SHARED = Path(__file__).resolve().parent.parent / "shared"


class Run:
    """A trained run folder: the scripted policy, its metadata and its (regenerated) data."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        for name in ("policy.pt", "metrics.json"):
            if not (self.folder / name).is_file():
                raise FileNotFoundError(f"{self.folder}: no {name} (is this a train.py run folder?)")
        self.policy, self.meta = load_policy(self.folder / "policy.pt")
        self.metrics = json.loads((self.folder / "metrics.json").read_text())
        self.model = str(self.meta.get("model", "?"))
        parts = ([self.meta.get("structure"), self.meta.get("weights")] if self.model == "spn" else [self.model])
        self.label = "/".join(str(p) for p in parts + [self.meta.get("preprocess")] if p)  # learnspn/s/binarize
        self.is_spn = hasattr(self.policy, "log_evidence")

    def data(self):
        return load_lane_data(self.metrics["config"]["data"])


def _limit(frames: np.ndarray, labels: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    return frames[:n], labels[:n]


def probe(spn_dir: str, cnn_dir: str | None = None, extra: List[str] = (), n: int = 300, shift_n: int = 200,
          shared: Path | None = DEFAULT_SHARED, fractions=(0.0, 0.25, 0.5, 0.75, 0.9, 0.97),
          do_insight: bool = True, seed: int = 0, progress: bool = False) -> Dict[str, Any]:
    """Run every measurement; returns the JSON-ready results (also written to ``probe.json``).
    ``progress``: a line per step and bars over the long ones, on stderr."""
    run = Run(spn_dir)
    if not run.is_spn:
        raise ValueError(f"{spn_dir}: the first run must be an SPN policy (got model {run.model!r})")
    cnn = Run(cnn_dir) if cnn_dir else None
    steps = Steps(7 if do_insight else 6, "probe", progress)
    steps.next(f"regenerating the run's frames ({run.metrics['config']['data'].get('source', '?')} data)")
    data = run.data()
    test_x, test_y = _limit(data.test_frames, data.test_labels, n)
    train_x = data.train_frames
    out: Dict[str, Any] = {"spn_run": str(run.folder), "cnn_run": str(cnn.folder) if cnn else None, "n_test": len(test_y)}

    # ---- OOD
    scorers = {f"{run.label} log P(x)": lambda f: ood.log_evidence_scores(run.policy, f)}
    if hasattr(run.policy, "log_evidence_parts") and run.meta.get("appearance", {}).get("enabled"):
        # the two factors of log P(x): the pixel network and the appearance model (docs/probabilistic.md)
        scorers[f"{run.label} log P(pixels)"] = lambda f: ood.evidence_part_scores(run.policy, f, 0)
        scorers[f"{run.label} log p(appearance)"] = lambda f: ood.evidence_part_scores(run.policy, f, 1)
    scorers[f"{run.label} max-softmax"] = lambda f: ood.max_softmax_scores(run.policy, f)
    if cnn is not None:
        scorers[f"{cnn.label} max-softmax"] = lambda f: ood.max_softmax_scores(cnn.policy, f)
    steps.next(f"rendering {shift_n} frames for each of {len(ood.SHIFTS)} shifts")
    shifts = {}
    for i, name in enumerate(bar(ood.SHIFTS, "shifted frames", "shift", progress)):
        shifts[name] = ood.shifted_frames(name, shift_n, seed=1000 + i)
    if shared is not None and Path(shared).is_dir():
        shifts["real_robot"] = ood.load_real_frames(shared)
    steps.next(f"OOD scores of {', '.join(scorers)}")
    out["ood_auc"] = ood.ood_table(scorers, test_x, shifts, progress)
    steps.next("OOD threshold from the training frames and flag rates")
    meta = ood.calibrate_ood(run.policy, train_x)
    thr = meta["ood_threshold"]
    out["ood_calibration"] = meta
    # log P(x) of each in-distribution and shifted set, once, for both thresholds
    sets = {"test (in-distribution)": test_x, "unseen worlds (in-distribution)": data.calib_frames, **shifts}
    scores = {name: ood.log_evidence_scores(run.policy, frames) for name, frames in sets.items() if len(frames)}
    # (the unseen worlds: frames of worlds neither trained nor tested on, so false alarms there)
    out["ood_flag_rate"] = {name: float(np.mean(sc < thr)) for name, sc in scores.items()}
    if "ood_threshold" in run.meta:  # the threshold the policy carries (calibrated by train.py on validation frames)
        own = float(run.meta["ood_threshold"])
        out["ood_flag_rate_policy_threshold"] = {"threshold": own, **{name: float(np.mean(sc < own)) for name, sc in scores.items()}}

    # ---- occlusion
    steps.next(f"accuracy under occlusion ({len(fractions)} fractions, random and block)")
    levels = preprocess_frames(run.policy.preprocess, test_x)
    train_levels = preprocess_frames(run.policy.preprocess, train_x)
    same_pre = cnn is not None and cnn.meta.get("preprocess") == run.meta.get("preprocess")
    methods = occlusion.policy_methods(run.policy, cnn.policy if same_pre else None, train_levels)
    out["occlusion"] = {kind: occlusion.occlusion_curve(methods, levels, test_y, fractions, kind, seed, progress=progress)
                        for kind in ("random", "block")}

    # ---- calibration
    others = [Run(folder) for folder in extra] + ([cnn] if cnn is not None else [])
    steps.next("calibration" + (f" (regenerating the test frames of {len(others)} more runs)" if others else ""))
    preds = {run.label: (predict(run.policy, test_x), test_y)}
    for other in others:
        other_data = other.data()
        ox, oy = _limit(other_data.test_frames, other_data.test_labels, n)
        preds[other.label] = (predict(other.policy, ox), oy)
    out["calibration"] = calibration.calibration_report(preds)
    (run.folder / "probe").mkdir(exist_ok=True)
    out["reliability_png"] = str(calibration.reliability_diagram(preds, run.folder / "probe" / "reliability.png"))

    # ---- pictures
    if do_insight:
        from torch.utils.tensorboard import SummaryWriter

        steps.next("pictures: MPE frames, samples, completions, sensitivity maps")
        writer = SummaryWriter(str(run.folder / "tensorboard"))
        try:
            out["insight"] = insight.write_insight(run.policy, test_x, test_y, run.folder / "insight", writer, seed=seed)
        finally:
            writer.close()
    (run.folder / "probe.json").write_text(json.dumps(out, indent=2))
    steps.close()
    return out


def written(res: Dict[str, Any]) -> List[str]:
    """What :func:`probe` wrote: ``wrote PATH`` lines."""
    folder = Path(res["spn_run"])
    lines = [f"wrote {folder / 'probe.json'}", f"wrote {res['reliability_png']}"]
    if "insight" in res:
        files = res["insight"]["files"]
        lines.append(f"wrote {folder / 'insight'}/: {len(files)} pictures ({', '.join(Path(f).name for f in files)})")
        lines.append(f"wrote TensorBoard images insight/* into {folder / 'tensorboard'}")
    return lines


def format_tables(res: Dict[str, Any]) -> str:
    """Markdown tables of a :func:`probe` result."""
    lines: List[str] = []
    auc = res["ood_auc"]
    cols = list(next(iter(auc.values())))
    lines += ["OOD detection, ROC AUC (in: test frames; higher is better)", "",
              "| shift | " + " | ".join(cols) + " | SPN flagged at threshold |",
              "|---|" + "---|" * (len(cols) + 1)]
    for shift, row in auc.items():
        lines.append(f"| {shift} | " + " | ".join(f"{row[c]:.3f}" for c in cols)
                     + f" | {100 * res['ood_flag_rate'].get(shift, float('nan')):.0f} % |")
    unseen = res["ood_flag_rate"].get("unseen worlds (in-distribution)")
    lines.append(f"\nthreshold {res['ood_calibration']['ood_threshold']:.1f} (the policy's quantile of its threshold frames below); "
                 f"test frames flagged: {100 * res['ood_flag_rate']['test (in-distribution)']:.1f} %"
                 + (f"; frames of unseen worlds flagged: {100 * unseen:.1f} %" if unseen is not None else "") + "\n")
    own = res.get("ood_flag_rate_policy_threshold")
    if own:
        lines.append(f"at the policy's own threshold {own['threshold']:.1f}: " + ", ".join(
            f"{name} {100 * v:.1f} %" for name, v in own.items() if name != "threshold") + "\n")
    for kind, curve in res["occlusion"].items():
        fr = list(next(iter(curve.values())))
        lines += [f"Accuracy vs {kind} occlusion (fraction of pixels missing)", "",
                  "| method | " + " | ".join(f"{f:g}" for f in fr) + " |", "|---|" + "---|" * len(fr)]
        for m, row in curve.items():
            lines.append(f"| {m} | " + " | ".join(f"{row[f]:.3f}" for f in fr) + " |")
        lines.append("")
    lines += ["Calibration of P(action | frame) (10 equal-width bins)", "",
              "| method | accuracy | mean confidence | ECE | NLL |", "|---|---|---|---|---|"]
    for m, r in res["calibration"].items():
        lines.append(f"| {m} | {r['accuracy']:.3f} | {r['mean_confidence']:.3f} | {r['ece']:.3f} | {r['nll']:.3f} |")
    return "\n".join(lines)


def main(argv: List[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spn_run", help="run folder of an SPN policy (policy.pt + metrics.json)")
    ap.add_argument("--cnn", help="run folder of a network baseline (max-softmax, zero-filling, ECE)")
    ap.add_argument("--extra", nargs="*", default=[], help="more SPN run folders for the calibration table")
    ap.add_argument("--n", type=int, default=300, help="test frames used (default 300)")
    ap.add_argument("--shift-n", type=int, default=200, help="frames per synthetic shift (default 200)")
    ap.add_argument("--shared", type=Path, default=DEFAULT_SHARED, help="folder with data/robot_frames etc.")
    ap.add_argument("--no-insight", action="store_true", help="skip the pictures")
    ap.add_argument("--no-progress", action="store_true", help="no progress lines and bars on stderr")
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    try:
        res = probe(args.spn_run, args.cnn, args.extra, args.n, args.shift_n, args.shared,
                    do_insight=not args.no_insight, progress=not args.no_progress)
    except (FileNotFoundError, ValueError) as err:
        print(f"probe: {err}", file=sys.stderr)
        return 2
    print(format_tables(res))
    print("\n".join(written(res)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
