"""The main job: data -> validation split -> augmentation -> preprocessing -> structure ->
weights -> calibration -> policy -> metrics.

:func:`run` takes a plain nested dict (the resolved Hydra config, see ``configs/``) and a run
folder, trains a policy and writes ``policy.pt`` (+ ``policy.npz`` for SPNs), ``metrics.json``,
``structure.json`` (SPNs: the trained network) and TensorBoard logs there. Every config group
is validated before any data is loaded. It does not import Hydra, so it can also be called
from code.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from deploy.spec import ACTIONS
from deploy.runtime import frozen_copy
from spn_torch.lane.augment import augment_config, augment_frames
from spn_torch.lane.config_check import check_config as check_config_keys
from spn_torch.lane.baselines import NETS
from spn_torch.lane.closed_loop import closed_loop_metrics
from spn_torch.lane.dagger import dagger_metrics
from spn_torch.lane.datasets import load_lane_data
from spn_torch.lane.frame_stats import fit_frame_appearance
from spn_torch.lane.ood import calibrate_ood
from spn_torch.lane.policy import export_policy, update_metadata
from spn_torch.lane.preprocess import Preprocess
from spn_torch.lane.splits import SPLITS, with_validation
from spn_torch.lane.temperature import (calibration_metrics, check_calibration_fit, check_calibration_map,
                                        fit_evidence_temperature, fit_set, fit_temperature)
from spn_torch.lane.training import (CLASS_VAR, NUM_CLASSES, ConfigError, dataclass_from, net_config,
                                     spn_test_scores, structure_config, train_baseline, train_spn, weights_config)
from spn_torch.lane.progress import Steps, bar

__all__ = ["ConfigError", "dataclass_from", "run", "predict", "preprocess_frames", "write_metrics"]


def preprocess_frames(pre: Preprocess, frames: np.ndarray, batch: int = 2048) -> torch.Tensor:
    """Run the policy's own preprocessing over ``frames`` ``(n, 45, 80, 3)`` in chunks: ``(n, 3600)``."""
    out = [pre(torch.from_numpy(np.ascontiguousarray(frames[i : i + batch]))) for i in range(0, len(frames), batch)]
    return torch.cat(out) if out else torch.zeros(0, CLASS_VAR, dtype=torch.long)


def measure_latency(policy: torch.nn.Module, frame: np.ndarray, repeats: int, progress: bool = False,
                    with_evidence: bool = False) -> float:
    """Median milliseconds per single-frame call of the scripted ``policy`` on one thread, run as
    the robot's runtime runs it (:func:`deploy.runtime.frozen_copy`; ``progress``: a bar over the
    calls when they take more than a second). ``with_evidence``: time ``probs_and_evidence`` (the
    posterior and log P(frame) in one pass, what the driver calls when the policy has an OOD
    threshold) instead of ``forward``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        scripted = frozen_copy(torch.jit.script(policy.eval()))
        call = scripted.probs_and_evidence if with_evidence else scripted
        x = torch.from_numpy(np.ascontiguousarray(frame[None]))
        times = []
        with torch.inference_mode():
            for _ in range(10):
                call(x)
            for _ in bar(range(max(1, repeats)), "timing single-frame calls", "call", enabled=progress):
                t0 = time.perf_counter()
                call(x)
                times.append(time.perf_counter() - t0)
        return 1e3 * float(np.median(times))
    finally:
        torch.set_num_threads(threads)


def classification_metrics(probs: np.ndarray, labels: np.ndarray) -> dict[str, Any]:
    """Accuracy, per-class accuracy and the confusion matrix (rows: true, columns: predicted)."""
    pred = probs.argmax(1)
    conf = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    np.add.at(conf, (labels, pred), 1)
    per_class = {
        name: (float(conf[i, i] / conf[i].sum()) if conf[i].sum() else None)
        for i, name in enumerate(ACTIONS)
    }
    return {
        "accuracy": float((pred == labels).mean()) if len(labels) else None,
        "per_class_accuracy": per_class,
        "confusion_matrix": conf.tolist(),
    }


def _writer(run_dir: Path, enabled: bool):
    if not enabled:
        return None
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(str(run_dir / "tensorboard"))


def predict(policy: torch.nn.Module, frames: np.ndarray, batch: int = 256, progress: bool = False) -> np.ndarray:
    """Action probabilities ``(n, 3)`` of ``policy`` on ``frames`` ``(n, 45, 80, 3)`` (``progress``:
    a bar over the batches when they take more than a second)."""
    outs = []
    with torch.inference_mode():
        for i in bar(range(0, len(frames), batch), "predicting", "batch", enabled=progress):
            outs.append(policy(torch.from_numpy(np.ascontiguousarray(frames[i : i + batch]))).numpy())
    return np.concatenate(outs) if outs else np.zeros((0, NUM_CLASSES))


def check_config(cfg: Mapping[str, Any]):
    """Validate every config group before any work; returns the augmentation options.

    Raises:
        ConfigError: naming the group and field.
    """
    model = cfg["model"]["name"]
    if model == "spn":
        structure_config(cfg)
        weights_config(cfg)
    elif model in NETS:
        net_config(cfg)
    else:
        raise ConfigError(f"model.name: unknown model {model!r} (spn, {', '.join(NETS)})")
    try:
        aug = augment_config(cfg.get("augment"))
    except ValueError as err:
        raise ConfigError(str(err)) from None
    frac = cfg["data"].get("validation_fraction", 0.0) or 0.0
    if not (isinstance(frac, (int, float)) and 0.0 <= float(frac) < 1.0):
        raise ConfigError(f"data.validation_fraction = {frac!r} must be in [0, 1)")
    split = cfg["data"].get("validation_split", "frames")
    if split not in SPLITS:
        raise ConfigError(f"data.validation_split = {split!r} must be one of {', '.join(SPLITS)}")
    try:
        check_calibration_fit(cfg["data"])
        check_calibration_map(cfg["data"])
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return aug


def class_scores(policy: torch.nn.Module, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """Uncalibrated log P(y | frame) ``(n, 3)`` (the policy's temperature must still be 1)."""
    outs = []
    with torch.inference_mode():
        for i in range(0, len(frames), batch):
            outs.append(policy.log_posterior(torch.from_numpy(np.ascontiguousarray(frames[i : i + batch]))).double().numpy())
    return np.concatenate(outs) if outs else np.zeros((0, NUM_CLASSES))


def top_scores(policy: torch.nn.Module, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """An SPN policy's top class score max_y log S(x, y) ``(n,)`` float64 (the feature of an
    evidence temperature map, :class:`~spn_torch.lane.temperature.EvidenceTemperature`)."""
    outs = []
    with torch.inference_mode():
        for i in range(0, len(frames), batch):
            outs.append(policy._joint(torch.from_numpy(np.ascontiguousarray(frames[i : i + batch]))).amax(1).double().numpy())
    return np.concatenate(outs) if outs else np.zeros(0)


def run(cfg: Mapping[str, Any], run_dir: str | Path) -> dict[str, Any]:
    """Train, calibrate, export and measure one policy; returns (and writes) ``metrics.json``."""
    start = time.perf_counter()
    check_config_keys(cfg, ConfigError)  # unknown keys, types, counts (names the group and field)
    aug = check_config(cfg)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if int(cfg.get("threads", 0) or 0) > 0:
        torch.set_num_threads(int(cfg["threads"]))
    seed = int(cfg.get("seed", 0))
    torch.manual_seed(seed)
    metrics: dict[str, Any] = {"status": "running", "config": cfg}
    closed_loop_on = bool((cfg.get("closed_loop") or {}).get("enabled", True))
    steps = Steps(7 + closed_loop_on, "train", enabled=bool(cfg.get("progress", False)))  # a bar naming the step running now

    src = cfg["data"].get("source", "")
    steps.next(f"rendering {cfg['data'].get('n_train')} training and {cfg['data'].get('n_test')} test frames"
               if src == "synthetic" else f"loading the {src} data")
    t0 = time.perf_counter()
    data = load_lane_data(cfg["data"])
    try:
        data = with_validation(data, float(cfg["data"].get("validation_fraction", 0.0) or 0.0), seed,
                               str(cfg["data"].get("validation_split", "frames")))
    except ValueError as err:
        raise ConfigError(str(err)) from None
    train_frames, train_labels = augment_frames(data.train_frames, data.train_labels, aug, seed=seed)
    metrics["data_seconds"] = time.perf_counter() - t0
    metrics["data"] = data.summary()
    metrics["augment"] = {**aug.to_dict(), "n_train_augmented": int(len(train_labels))}
    pre = Preprocess(str(cfg["preprocess"]["method"]))
    steps.next(f"preprocessing ({pre.method})")
    t0 = time.perf_counter()
    levels = {"train": preprocess_frames(pre, train_frames), "valid": preprocess_frames(pre, data.valid_frames)}
    model = cfg["model"]["name"]
    labels = {"train": train_labels, "valid": data.valid_labels}
    if model == "spn" and weights_config(cfg).restarts > 1 and weights_config(cfg).restart_select.startswith("sel_"):
        # the restarts' selection set: the calibration frames (held-out worlds; never test)
        levels["select"], labels["select"] = preprocess_frames(pre, data.calib_frames), data.calib_labels
    metrics["preprocess_seconds"] = time.perf_counter() - t0
    writer = _writer(run_dir, bool(cfg.get("tensorboard", True)))
    steps.next(f"learning the {model}")
    if model == "spn":
        policy, save_structure = train_spn(cfg, levels, labels, pre, writer, metrics)
        save_structure(run_dir / "structure.json")
        metrics.update(spn_test_scores(policy.spn, preprocess_frames(pre, data.test_frames), data.test_labels))
        # the appearance factor of log P(frame): what the preprocessing drops (docs/probabilistic.md)
        t0 = time.perf_counter()
        policy.appearance = fit_frame_appearance(train_frames)
        metrics["appearance"] = {**policy.appearance.describe(), "fit_frames": int(len(train_frames)),
                                 "seconds": time.perf_counter() - t0}
        update_metadata(policy, appearance=policy.appearance.describe())
    else:
        policy = train_baseline(cfg, (train_frames, train_labels), (data.valid_frames, data.valid_labels), pre, metrics)

    progress = bool(cfg.get("progress", False))
    steps.next(f"calibrating and evaluating on {len(data.test_labels)} test and {len(data.train_labels)} training frames")
    # calibration: a temperature fitted on held-out frames (data.calibration_fit), applied inside the policy
    has_val = len(data.valid_labels) > 0
    test_scores = class_scores(policy, data.test_frames)
    fit_frames, fit_labels, fitted_on = fit_set(data, str(cfg["data"].get("calibration_fit", "validation")))
    fit_scores = class_scores(policy, fit_frames)
    temperature = fit_temperature(fit_scores, fit_labels) if len(fit_labels) else 1.0
    policy.temperature = float(temperature)
    # data.calibration_map=evidence: the temperature a function of the frame's top class score (SPN policies)
    tmap, frame_t = None, None
    if check_calibration_map(cfg["data"]) == "evidence" and len(fit_labels) and hasattr(policy, "set_temperature_map"):
        tmap = fit_evidence_temperature(fit_scores, top_scores(policy, fit_frames), fit_labels)
        frame_t = np.exp(tmap.log_temperature(top_scores(policy, data.test_frames)))
        policy.set_temperature_map(tmap.log_t0, tmap.slope, tmap.ref, tmap.log_t_lo, tmap.log_t_hi)
    metrics["calibration"] = calibration_metrics(test_scores, data.test_labels, temperature, frame_temperatures=frame_t)
    if metrics["calibration"]["temperature_at_bound"]:
        warnings.warn(f"the temperature fit on the {fitted_on} frames ended at the end of its range (T = "
                      f"{temperature:.4g}): the calibrated probabilities are less calibrated than the range allows "
                      f"(metrics.json calibration.temperature_at_bound)", stacklevel=1)
    metrics["calibration"]["temperature_map"] = tmap.to_dict() if tmap is not None else None
    if frame_t is not None:
        metrics["calibration"]["test_temperature_median"] = float(np.median(frame_t))
    metrics["calibration"].update(fitted_on=fitted_on, n_fit=int(len(fit_labels)), n_calibration=int(len(data.calib_labels)),
                                  calibration_worlds=int(data.calib_worlds))
    probs = predict(policy, data.test_frames, progress=progress)
    metrics.update(classification_metrics(probs, data.test_labels))
    metrics["train_accuracy"] = classification_metrics(predict(policy, data.train_frames, progress=progress), data.train_labels)["accuracy"]
    metrics["validation_accuracy"] = (classification_metrics(predict(policy, data.valid_frames), data.valid_labels)["accuracy"]
                                      if has_val else None)
    # the out-of-distribution threshold travels with the policy (docs/probabilistic.md): a quantile of
    # log P(frame) on the calibration frames (held-out worlds) where the run has them, which the
    # robot's unseen floors resemble more than the training worlds' validation frames do
    ood_sets = (("calibration", data.calib_frames), ("validation", data.valid_frames), ("training", data.train_frames))
    ood_on, calib = next((name, frames) for name, frames in ood_sets if len(frames) or name == "training")
    steps.next(f"calibrating the out-of-distribution threshold on the {ood_on} frames")
    ood = calibrate_ood(policy, calib, float(cfg.get("ood_quantile", 0.01)))
    update_metadata(policy, temperature=float(temperature), temperature_map=tmap.to_dict() if tmap is not None else None,
                    **ood)
    metrics["ood"] = {**ood, "calibrated_on": ood_on}
    steps.next("exporting policy.pt")
    pt_path, npz_path = export_policy(policy, run_dir / "policy.pt")
    metrics["policy"] = str(pt_path)
    metrics["policy_arrays"] = str(npz_path) if npz_path else None
    # the latency of the file the robot loads
    steps.next(f"timing {int(cfg.get('latency_repeats', 200))} single-frame calls")
    loaded = torch.jit.load(str(pt_path))
    metrics["ms_per_frame"] = measure_latency(loaded, data.test_frames[0], int(cfg.get("latency_repeats", 200)), progress)
    # the driver's call on a policy with an OOD threshold: the posterior and log P(frame) in one pass (deploy/driver.py)
    metrics["ms_per_frame_with_evidence"] = (
        measure_latency(loaded, data.test_frames[0], int(cfg.get("latency_repeats", 200)), progress, with_evidence=True)
        if hasattr(loaded, "probs_and_evidence") and ood.get("ood_threshold") is not None else None)
    if closed_loop_on:
        steps.next(f"closed-loop score at the {cfg.get('device', {}).get('name', 'target')} device's latency")
    metrics["closed_loop"] = closed_loop_metrics(pt_path, cfg, metrics["ms_per_frame"], writer)  # never raises
    metrics.update(dagger_metrics(cfg, data, run_dir, metrics, writer, train=run))  # dagger.iterations=0: {}
    metrics["total_seconds"] = time.perf_counter() - start
    metrics["status"] = "ok"
    steps.close()
    if writer is not None:
        for key in ("accuracy", "ms_per_frame", "train_accuracy"):
            writer.add_scalar(f"final/{key}", metrics[key], 0)
        writer.close()
    write_metrics(run_dir, metrics)
    return metrics


def write_metrics(run_dir: Path, metrics: Mapping[str, Any]) -> Path:
    """Write ``metrics.json`` atomically (temporary file + rename)."""
    path = Path(run_dir) / "metrics.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(metrics, indent=2, default=_json_default))
    tmp.replace(path)
    return path


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)
