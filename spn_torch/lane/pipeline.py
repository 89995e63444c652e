"""The main job: data -> preprocessing -> structure -> weights -> policy -> metrics.

:func:`run` takes a plain nested dict (the resolved Hydra config, see ``configs/``) and a run
folder, trains a policy and writes ``policy.pt`` (+ ``policy.npz`` for SPNs), ``metrics.json``
and TensorBoard logs there. It does not import Hydra, so it can also be called from code.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from deploy.spec import ACTIONS, CLASS_VAR
from deploy.spec import NUM_ACTIONS as NUM_CLASSES
from spn_torch.compile import compile_graph
from spn_torch.logspace import LOG_ZERO
from spn_torch.lane.baselines import NETS, NetTrainConfig, train_net
from spn_torch.lane.closed_loop import closed_loop_metrics
from spn_torch.lane.config_check import check_config
from spn_torch.lane.dagger import dagger_metrics
from spn_torch.lane.datasets import LaneData, load_lane_data
from spn_torch.lane.ood import calibrate_ood
from spn_torch.lane.policy import NetPolicy, SPNPolicy, export_policy, policy_metadata, update_metadata
from spn_torch.lane.preprocess import Preprocess


class ConfigError(ValueError):
    """A configuration field is missing or invalid; the message names it."""


def dataclass_from(cls: type, fields: Mapping[str, Any], group: str, ignore: tuple[str, ...] = ("name",)):
    """Build the frozen config dataclass ``cls`` from a config group, naming unknown fields."""
    known = {f.name for f in dataclasses.fields(cls)}
    given = {k: v for k, v in fields.items() if k not in ignore}
    unknown = sorted(set(given) - known)
    if unknown:
        raise ConfigError(f"{group}: unknown field(s) {unknown}; {cls.__name__} accepts {sorted(known)}")
    try:
        return cls(**given)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{group}: {err}") from None


def _rows(levels: torch.Tensor, labels: np.ndarray) -> torch.Tensor:
    """``(n, 3601)`` int64: the pixel levels with the label as the last column."""
    return torch.cat([levels, torch.as_tensor(labels, dtype=torch.long).view(-1, 1)], 1)


def preprocess_frames(pre: Preprocess, frames: np.ndarray, batch: int = 2048) -> torch.Tensor:
    """Run the policy's own preprocessing over ``frames`` ``(n, 45, 80, 3)`` in chunks: ``(n, 3600)``."""
    out = [pre(torch.from_numpy(np.ascontiguousarray(frames[i : i + batch]))) for i in range(0, len(frames), batch)]
    return torch.cat(out) if out else torch.zeros(0, CLASS_VAR, dtype=torch.long)


def measure_latency(policy: torch.nn.Module, frame: np.ndarray, repeats: int) -> float:
    """Median milliseconds per single-frame call of the scripted ``policy`` on one thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        scripted = torch.jit.script(policy.eval())
        x = torch.from_numpy(np.ascontiguousarray(frame[None]))
        times = []
        with torch.inference_mode():
            for _ in range(10):
                scripted(x)
            for _ in range(max(1, repeats)):
                t0 = time.perf_counter()
                scripted(x)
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


def train_spn(cfg: Mapping[str, Any], data: LaneData, levels: dict[str, torch.Tensor], pre: Preprocess, writer, metrics: dict):
    """Structure + weights for an SPN policy; fills ``metrics`` and returns the policy."""
    from spn_torch.learning import WeightLearningConfig, evaluate, train_weights

    seed = int(cfg.get("seed", 0))
    progress = bool(cfg.get("progress", False))
    scfg = dict(cfg["structure"])
    name = scfg.get("name", "learnspn")
    train_x = _rows(levels["train"], data.train_labels)
    t0 = time.perf_counter()
    if name in ("learnspn", "learnspn_dbscan"):
        from spn_torch.structure import LearnSPNConfig, learn_spn

        conf = dataclass_from(LearnSPNConfig, scfg, "structure")
        cats = [pre.num_levels] * CLASS_VAR + [NUM_CLASSES]
        result = learn_spn(train_x.numpy(), cats, conf, seed=seed, progress=progress, class_var=CLASS_VAR)
    elif name == "clusterarch":
        from spn_torch.structure import ClusterArchConfig, learn_cluster_architecture

        conf = dataclass_from(ClusterArchConfig, scfg, "structure")
        result = learn_cluster_architecture(
            levels["train"].numpy(), data.train_labels, NUM_CLASSES, conf, seed=seed, progress=progress
        )
    else:
        raise ConfigError(f"structure.name: unknown learner {name!r} (learnspn, learnspn_dbscan, clusterarch)")
    metrics["structure_seconds"] = time.perf_counter() - t0
    metrics["structure"] = dict(result.stats)
    dtype = {"float32": torch.float32, "float64": torch.float64}.get(str(cfg["model"].get("dtype", "float32")))
    if dtype is None:
        raise ConfigError(f"model.dtype must be float32 or float64, got {cfg['model'].get('dtype')!r}")
    t0 = time.perf_counter()
    comp = compile_graph(result.graph, dtype, class_var=CLASS_VAR)
    metrics["compile_seconds"] = time.perf_counter() - t0
    spn = comp.spn
    wcfg = dataclass_from(WeightLearningConfig, {**dict(cfg["weights"]), "seed": seed}, "weights")
    val_x = _rows(levels["valid"], data.valid_labels) if len(data.valid_labels) else None
    t0 = time.perf_counter()
    spn, history = train_weights(
        spn, train_x, CLASS_VAR, NUM_CLASSES, wcfg, x_val=val_x, writer=writer, progress=progress
    )
    metrics["weight_seconds"] = time.perf_counter() - t0
    metrics["weight_history"] = history.to_dict()
    test_x = _rows(levels["test"], data.test_labels)
    ev = evaluate(spn, test_x, CLASS_VAR, NUM_CLASSES, batch_size=256)
    metrics["test_log_likelihood"] = float(ev["ll"])
    metrics["test_conditional_log_likelihood"] = float(ev["cll"])
    metrics["nodes"] = int(result.stats.get("nodes", 0))
    metrics["edges"] = int(spn.num_edges())
    sum_weights = sum(int(layer.mask.sum()) for layer in spn.sum_layers())
    leaf_entries = int((spn.categorical.log_probs > LOG_ZERO).sum()) + 2 * spn.gaussian.num_leaves
    metrics["sum_weights"] = sum_weights
    metrics["parameters"] = sum_weights + leaf_entries  # sum weights + leaf table entries (+ mean, std)
    meta = policy_metadata(pre, "spn", cfg, structure=name, weights=wcfg.method)
    return SPNPolicy(pre, spn, meta), result.graph


def train_baseline(cfg: Mapping[str, Any], data: LaneData, pre: Preprocess, metrics: dict):
    """A DFN or CNN policy on the same preprocessing; fills ``metrics``."""
    mcfg = dict(cfg["model"])
    name = mcfg.pop("name")
    torch.manual_seed(int(cfg.get("seed", 0)))
    net = NETS[name]()
    policy = NetPolicy(pre, net, policy_metadata(pre, name, cfg))
    x = policy.inputs(torch.from_numpy(np.ascontiguousarray(data.train_frames)))
    y = torch.as_tensor(data.train_labels, dtype=torch.long)
    conf = dataclass_from(NetTrainConfig, {**mcfg, "seed": int(cfg.get("seed", 0))}, "model", ignore=("dtype",))
    t0 = time.perf_counter()
    history = train_net(net, x, y, conf, progress=bool(cfg.get("progress", False)))
    metrics["weight_seconds"] = time.perf_counter() - t0
    metrics["structure_seconds"] = 0.0
    metrics["weight_history"] = history
    metrics["parameters"] = int(sum(p.numel() for p in net.parameters()))
    metrics["nodes"] = None
    metrics["edges"] = None
    return policy


def predict(policy: torch.nn.Module, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """Action probabilities ``(n, 3)`` of ``policy`` on ``frames`` ``(n, 45, 80, 3)``."""
    outs = []
    with torch.inference_mode():
        for i in range(0, len(frames), batch):
            outs.append(policy(torch.from_numpy(np.ascontiguousarray(frames[i : i + batch]))).numpy())
    return np.concatenate(outs) if outs else np.zeros((0, NUM_CLASSES))


def run(cfg: Mapping[str, Any], run_dir: str | Path) -> dict[str, Any]:
    """Train, export and measure one policy; returns (and writes) ``metrics.json``."""
    check_config(cfg, ConfigError)
    start = time.perf_counter()
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if int(cfg.get("threads", 0) or 0) > 0:
        torch.set_num_threads(int(cfg["threads"]))
    torch.manual_seed(int(cfg.get("seed", 0)))
    metrics: dict[str, Any] = {"status": "running", "config": cfg}

    t0 = time.perf_counter()
    data = load_lane_data(cfg["data"])
    metrics["data_seconds"] = time.perf_counter() - t0
    metrics["data"] = data.summary()
    pre = Preprocess(str(cfg["preprocess"]["method"]))
    t0 = time.perf_counter()
    levels = {
        "train": preprocess_frames(pre, data.train_frames),
        "test": preprocess_frames(pre, data.test_frames),
        "valid": preprocess_frames(pre, data.valid_frames),
    }
    metrics["preprocess_seconds"] = time.perf_counter() - t0
    writer = _writer(run_dir, bool(cfg.get("tensorboard", True)))
    model = cfg["model"]["name"]
    if model == "spn":
        policy, graph = train_spn(cfg, data, levels, pre, writer, metrics)
        graph.save(run_dir / "structure.json")
    elif model in NETS:
        policy = train_baseline(cfg, data, pre, metrics)
    else:
        raise ConfigError(f"model.name: unknown model {model!r} (spn, dfn, cnn)")

    probs = predict(policy, data.test_frames)
    metrics.update(classification_metrics(probs, data.test_labels))
    metrics["train_accuracy"] = classification_metrics(predict(policy, data.train_frames), data.train_labels)["accuracy"]
    # the out-of-distribution threshold travels with the policy (docs/probabilistic.md)
    calib = data.valid_frames if len(data.valid_labels) else data.train_frames
    ood = calibrate_ood(policy, calib, float(cfg.get("ood_quantile", 0.01)))
    update_metadata(policy, **ood)
    metrics["ood"] = ood
    pt_path, npz_path = export_policy(policy, run_dir / "policy.pt")
    metrics["policy"] = str(pt_path)
    metrics["policy_arrays"] = str(npz_path) if npz_path else None
    metrics["ms_per_frame"] = measure_latency(policy, data.test_frames[0], int(cfg.get("latency_repeats", 200)))
    metrics["closed_loop"] = closed_loop_metrics(pt_path, cfg, metrics["ms_per_frame"], writer)
    metrics.update(dagger_metrics(cfg, data, run_dir, metrics, writer, train=run))
    metrics["total_seconds"] = time.perf_counter() - start
    metrics["status"] = "ok"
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
