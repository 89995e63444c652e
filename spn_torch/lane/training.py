"""Model training steps of the main job: an SPN (structure from the registry, then weights) or a
neural baseline, on the run's training rows, with early stopping on its validation rows.

The structure learner is looked up by name in :data:`spn_torch.structure.LEARNERS` and its
options class in :data:`spn_torch.structure.CONFIGS` (``register_learner`` adds one); a graph
learner's result is compiled, a tensorized one (``convspn``) is already a network.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Tuple

import numpy as np
import torch

from spn_torch.compile import compile_graph
from spn_torch.lane.baselines import NETS, NetTrainConfig, train_net
from spn_torch.lane.policy import NetPolicy, SPNPolicy, TensorizedPolicy, policy_metadata
from spn_torch.lane.preprocess import Preprocess
from spn_torch.logspace import LOG_ZERO
from spn_torch.tensorized import TensorizedSPN
from spn_torch.tensorized.export import save_tensorized

from deploy.spec import CLASS_VAR, FRAME_HEIGHT, FRAME_WIDTH
from deploy.spec import NUM_ACTIONS as NUM_CLASSES

IMAGE_SHAPE = (FRAME_HEIGHT, FRAME_WIDTH)
# 'weights': the structure's weight-learning defaults; 'search': a grid of options tried on validation
STRUCTURE_ONLY_FIELDS = ("name", "weights", "search")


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


def structure_candidates(cfg: Mapping[str, Any]) -> Tuple[str, list]:
    """``(learner name, [(overrides, validated options), ...])`` of the ``structure`` group.

    Without ``structure.search`` there is one candidate (no overrides). ``search`` maps option
    names to lists of values; every combination is a candidate (validated here, before any data
    is loaded; a tensorized structure is also checked against the 45x80 image).
    """
    from spn_torch.structure import CONFIGS, LEARNERS
    from spn_torch.tensorized import ConvSPNConfig, plan_stages

    scfg = dict(cfg["structure"])
    name = scfg.get("name", "learnspn")
    if name not in LEARNERS or name not in CONFIGS:
        raise ConfigError(f"structure.name: unknown learner {name!r} ({', '.join(sorted(LEARNERS))})")
    search = scfg.get("search") or {}
    if not isinstance(search, Mapping) or not all(isinstance(v, (list, tuple)) and v for v in search.values()):
        raise ConfigError(f"structure.search must map option names to non-empty lists of values, got {search!r}")
    known = {f.name for f in dataclasses.fields(CONFIGS[name])}
    unknown = sorted(set(search) - known)
    if unknown:
        raise ConfigError(f"structure.search: unknown field(s) {unknown}; {CONFIGS[name].__name__} accepts {sorted(known)}")
    keys = sorted(search)
    out = []
    for values in itertools.product(*[list(search[k]) for k in keys]):
        overrides = dict(zip(keys, values))
        conf = dataclass_from(CONFIGS[name], {**scfg, **overrides}, "structure", ignore=STRUCTURE_ONLY_FIELDS)
        if isinstance(conf, ConvSPNConfig):
            try:
                plan_stages(conf, IMAGE_SHAPE[0], IMAGE_SHAPE[1], NUM_CLASSES)
            except ValueError as err:
                raise ConfigError(f"structure: {err}") from None
        out.append((overrides, conf))
    return name, out


def structure_config(cfg: Mapping[str, Any]) -> Tuple[str, Any]:
    """``(learner name, validated options)`` of the ``structure`` group (the first search candidate)."""
    name, cands = structure_candidates(cfg)
    return name, cands[0][1]


def weights_config(cfg: Mapping[str, Any]):
    from spn_torch.learning import WeightLearningConfig

    return dataclass_from(WeightLearningConfig, {**dict(cfg["weights"]), "seed": int(cfg.get("seed", 0))}, "weights")


def rows_of(levels: torch.Tensor, labels: np.ndarray) -> torch.Tensor:
    """``(n, 3601)`` int64: the pixel levels with the label as the last column."""
    return torch.cat([levels, torch.as_tensor(labels, dtype=torch.long).view(-1, 1)], 1)


def network_metrics(spn: torch.nn.Module) -> dict[str, int]:
    """``edges``, ``sum_nodes``, ``sum_weights`` and ``parameters`` (sum weights + leaf table entries)."""
    if isinstance(spn, TensorizedSPN):
        st = spn.size_stats()
        return {"edges": st["edges"], "sum_nodes": st["sum_nodes"], "sum_weights": st["sum_weights"],
                "parameters": st["parameters"]}
    layers = spn.sum_layers()
    sum_weights = sum(int(layer.mask.sum()) for layer in layers)
    leaf_entries = int((spn.categorical.log_probs > LOG_ZERO).sum()) + 2 * spn.gaussian.num_leaves
    return {"edges": int(spn.num_edges()), "sum_nodes": sum(int(m.num_nodes) for m in layers),
            "sum_weights": sum_weights, "parameters": sum_weights + leaf_entries}


def _fit(name: str, conf: Any, cfg: Mapping[str, Any], levels: dict, labels: dict, pre: Preprocess, writer: Any,
         restart: int = 0) -> dict:
    """Structure + weights of one candidate from the init seed of ``restart`` (restart 0: the
    run's ``seed``): the network, how to save it and the timings."""
    from spn_torch.learning import train_weights
    from spn_torch.structure import learn_structure

    progress = bool(cfg.get("progress", False))
    wcfg = weights_config(cfg)
    seed = wcfg.restart_seed(restart)
    wcfg = wcfg.with_(seed=seed) if seed != wcfg.seed else wcfg
    dtype = {"float32": torch.float32, "float64": torch.float64}.get(str(cfg["model"].get("dtype", "float32")))
    if dtype is None:
        raise ConfigError(f"model.dtype must be float32 or float64, got {cfg['model'].get('dtype')!r}")
    t0 = time.perf_counter()
    result = learn_structure(name, levels["train"].numpy(), num_categories=[pre.num_levels] * CLASS_VAR,
                             labels=labels["train"], num_classes=NUM_CLASSES, config=conf, seed=seed,
                             progress=progress, image_shape=IMAGE_SHAPE)
    out: dict = {"result": result, "structure_seconds": time.perf_counter() - t0}
    t0 = time.perf_counter()
    if result.network is not None:
        spn, comp = result.network.to(dtype), None
    else:
        comp = compile_graph(result.graph, dtype, class_var=CLASS_VAR)
        spn = comp.spn
    out["compile_seconds"] = time.perf_counter() - t0
    train_x = rows_of(levels["train"], labels["train"])
    val_x = rows_of(levels["valid"], labels["valid"]) if len(labels["valid"]) else None
    t0 = time.perf_counter()
    spn, history = train_weights(spn, train_x, CLASS_VAR, NUM_CLASSES, wcfg, x_val=val_x, writer=writer, progress=progress)
    out.update(spn=spn, comp=comp, history=history, weights=wcfg, weight_seconds=time.perf_counter() - t0)
    best = history.best_epoch
    out["val_acc"], out["val_cll"] = history.val_acc[best], history.val_cll[best]
    out["restart"], out["init_seed"] = int(restart), int(seed)
    return out


def restart_score(fit: Mapping[str, Any], select: str) -> Tuple[float, float]:
    """The sort key a restart is chosen by (larger is better): ``(acc, cll)`` for ``select``
    ``val_acc`` / ``sel_acc``, ``(cll, acc)`` for ``val_cll`` / ``sel_cll``, from the fit's
    validation (``val_``) or selection-set (``sel_``) scores."""
    where, what = select.split("_")
    acc, cll = float(fit[f"{where}_acc"]), float(fit[f"{where}_cll"])
    return (acc, cll) if what == "acc" else (cll, acc)


def selection_scores(spn: torch.nn.Module, levels: torch.Tensor, labels: np.ndarray) -> dict[str, float]:
    """``sel_acc`` and ``sel_cll`` (mean log P(y | x)) of a trained SPN on preprocessed frames
    ``levels`` ``(n, 3600)`` with ``labels`` ``(n,)``."""
    from spn_torch.learning import WeightLearningConfig
    from spn_torch.learning.train import make_model

    model = make_model(spn, CLASS_VAR, NUM_CLASSES, WeightLearningConfig(method="s"))
    with torch.no_grad():
        ev = model.evaluate(model.prepare(rows_of(levels, labels)))
    return {"sel_acc": float(ev["acc"]), "sel_cll": float(ev["cll"])}


def _fit_restarts(name: str, conf: Any, cfg: Mapping[str, Any], levels: dict, labels: dict, pre: Preprocess,
                  writer: Any) -> Tuple[dict, list]:
    """``weights.restarts`` fits of one candidate (restarts ``first_restart ..``), each from the
    same global torch RNG state; returns the fit with the best ``weights.restart_select`` score
    (first on ties), with the RNG state that fit left, and one record per restart."""
    wcfg = weights_config(cfg)
    ks = range(wcfg.first_restart, wcfg.first_restart + wcfg.restarts)
    if wcfg.restarts == 1:
        fit = _fit(name, conf, cfg, levels, labels, pre, writer, restart=ks[0])
        return fit, []
    if not len(labels["valid"]):
        raise ConfigError("weights.restarts > 1 needs a validation split (data.validation_fraction > 0)")
    on_selection_set = wcfg.restart_select.startswith("sel_")
    if on_selection_set and not len(labels.get("select", ())):
        raise ConfigError(f"weights.restart_select={wcfg.restart_select} needs selection frames (data=synthetic: "
                          "data.calibration_frames > 0)")
    start_state, best, records = torch.get_rng_state(), None, []
    for k in ks:
        torch.set_rng_state(start_state)
        fit = _fit(name, conf, cfg, levels, labels, pre, None, restart=k)
        fit["rng_state"] = torch.get_rng_state()
        t0 = time.perf_counter()
        if on_selection_set:
            fit.update(selection_scores(fit["spn"], levels["select"], labels["select"]))
        records.append({"restart": k, "init_seed": fit["init_seed"], "val_acc": float(fit["val_acc"]),
                        "val_cll": float(fit["val_cll"]), "best_epoch": int(fit["history"].best_epoch),
                        **({key: fit[key] for key in ("sel_acc", "sel_cll")} if on_selection_set else {}),
                        "seconds": fit["structure_seconds"] + fit["weight_seconds"] + time.perf_counter() - t0})
        if best is None or restart_score(fit, wcfg.restart_select) > restart_score(best, wcfg.restart_select):
            best = fit
    torch.set_rng_state(best.pop("rng_state"))
    return best, records


def train_spn(cfg: Mapping[str, Any], levels: dict[str, torch.Tensor], labels: dict[str, np.ndarray],
              pre: Preprocess, writer: Any, metrics: dict) -> Tuple[SPNPolicy, Callable[[Path], Path]]:
    """Structure + weights for an SPN policy; fills ``metrics``.

    With ``structure.search`` every candidate is trained and the one with the best validation
    accuracy (ties: validation CLL) is kept; ``metrics["structure_search"]`` lists them all.
    With ``weights.restarts`` N > 1 each candidate is trained N times on the same frames from the
    init seeds ``seed + 1000 k`` (structure and weights) and the restart with the best
    ``weights.restart_select`` score is kept; ``metrics["restarts"]`` lists every restart's
    scores and the chosen index.

    Args:
        levels / labels: ``train`` (possibly augmented) and ``valid`` preprocessed frames
            ``(n, 3600)`` and labels ``(n,)``; ``select``: the frames ``weights.restart_select``
            ``sel_acc`` / ``sel_cll`` scores the restarts on (optional otherwise).
    Returns:
        the policy and a function writing the trained network to a path (``structure.json``:
        the node graph with the trained weights, or a tensorized network's file + weights).
    """
    name, cands = structure_candidates(cfg)
    if len(cands) > 1 and not len(labels["valid"]):
        raise ConfigError("structure.search needs a validation split (data.validation_fraction > 0)")
    best, tried = None, []
    for overrides, conf in cands:
        fit, restarts = _fit_restarts(name, conf, cfg, levels, labels, pre, writer if len(cands) == 1 else None)
        stats = fit["result"].stats
        tried.append({"overrides": overrides, "val_acc": fit["val_acc"], "val_cll": fit["val_cll"],
                      "sum_nodes": network_metrics(fit["spn"])["sum_nodes"], "nodes": int(stats.get("nodes", 0)),
                      "seconds": fit["structure_seconds"] + fit["weight_seconds"]})
        if restarts:
            tried[-1]["restarts"] = restarts
        if best is None or (fit["val_acc"], fit["val_cll"]) > (best["val_acc"], best["val_cll"]):
            best = fit
            best["overrides"] = overrides
            best["restart_records"] = restarts
    if len(cands) > 1:
        metrics["structure_search"] = tried
        metrics["structure_search_best"] = best["overrides"]
        metrics["search_seconds"] = sum(t["seconds"] for t in tried)
    if best["restart_records"]:
        recs = best["restart_records"]
        metrics["restarts"] = {"select": weights_config(cfg).restart_select, "chosen": best["restart"],
                               "chosen_init_seed": best["init_seed"], "runs": recs,
                               "seconds": sum(r["seconds"] for r in recs)}
    spn, result, comp, wcfg = best["spn"], best["result"], best["comp"], best["weights"]
    for key in ("structure_seconds", "compile_seconds", "weight_seconds"):
        metrics[key] = best[key]  # of the kept candidate
    metrics["structure"] = dict(result.stats)
    metrics["weight_history"] = best["history"].to_dict()
    metrics["nodes"] = int(result.stats.get("nodes", 0))
    metrics.update(network_metrics(spn))
    meta = policy_metadata(pre, "spn", dict(cfg), structure=name, weights=wcfg.method)
    if isinstance(spn, TensorizedSPN):
        return TensorizedPolicy(pre, spn, meta), lambda path: save_tensorized(spn, path)

    def save_graph(path: Path) -> Path:
        comp.write_weights(result.graph).save(path)  # the trained weights, not the learner's
        return Path(path)

    return SPNPolicy(pre, spn, meta), save_graph


def spn_test_scores(spn: torch.nn.Module, levels: torch.Tensor, labels: np.ndarray, method: str = "d") -> dict[str, float]:
    """Mean test log-likelihood log P(x, y) and conditional log-likelihood log P(y | x) of an SPN."""
    from spn_torch.learning import WeightLearningConfig
    from spn_torch.learning.train import make_model

    model = make_model(spn, CLASS_VAR, NUM_CLASSES, WeightLearningConfig(method="s"))
    ev = model.evaluate(model.prepare(rows_of(levels, labels)))
    return {"test_log_likelihood": float(ev["ll"]), "test_conditional_log_likelihood": float(ev["cll"])}


def net_config(cfg: Mapping[str, Any]) -> NetTrainConfig:
    mcfg = dict(cfg["model"])
    return dataclass_from(NetTrainConfig, {**mcfg, "seed": int(cfg.get("seed", 0))}, "model", ignore=("name", "dtype"))


def train_baseline(cfg: Mapping[str, Any], train: Tuple[np.ndarray, np.ndarray], valid: Tuple[np.ndarray, np.ndarray],
                   pre: Preprocess, metrics: dict) -> NetPolicy:
    """A DFN or CNN policy on the same preprocessing, frames and validation split; fills ``metrics``."""
    name = cfg["model"]["name"]
    conf = net_config(cfg)
    torch.manual_seed(int(cfg.get("seed", 0)))
    net = NETS[name]()
    policy = NetPolicy(pre, net, policy_metadata(pre, name, dict(cfg)))

    def inputs(frames: np.ndarray) -> torch.Tensor:
        return policy.inputs(torch.from_numpy(np.ascontiguousarray(frames)))

    y = torch.as_tensor(train[1], dtype=torch.long)
    x_val = inputs(valid[0]) if len(valid[1]) else None
    y_val = torch.as_tensor(valid[1], dtype=torch.long) if len(valid[1]) else None
    t0 = time.perf_counter()
    history = train_net(net, inputs(train[0]), y, conf, progress=bool(cfg.get("progress", False)), x_val=x_val, y_val=y_val)
    metrics["weight_seconds"] = time.perf_counter() - t0
    metrics["structure_seconds"] = 0.0
    metrics["weight_history"] = history
    metrics["parameters"] = int(sum(p.numel() for p in net.parameters()))
    metrics["nodes"] = metrics["edges"] = metrics["sum_nodes"] = None
    return policy
