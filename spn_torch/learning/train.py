"""The weight-learning entry point :func:`train_weights`."""

from __future__ import annotations

import time
from typing import Any, Optional, Tuple, Union

import torch
from torch import Tensor

from spn_torch.learning.config import WeightLearningConfig
from spn_torch.learning.data import Rows, check_rows, split_validation
from spn_torch.learning.history import History
from spn_torch.learning.model import FullModel, ReducedModel
from spn_torch.learning.monitor import ProgressBar, log_epoch, log_start, log_step
from spn_torch.learning.protocols import TrainableModel
from spn_torch.learning.reduce import reduce_network
from spn_torch.learning.tensorized import TensorizedModel
from spn_torch.learning.weights import floor_weights, restore, snapshot
from spn_torch.network import CompiledSPN
from spn_torch.tensorized.network import TensorizedSPN

Network = Union[CompiledSPN, TensorizedSPN]


def make_model(spn: Network, class_var: int, num_classes: int, config: WeightLearningConfig) -> TrainableModel:
    """What the loop trains: a tensorized network's model; for a compiled network the reduced
    model when ``config.reduce`` and the leaves stay fixed, else the full one."""
    if isinstance(spn, TensorizedSPN):
        return TensorizedModel(spn, class_var, num_classes)
    if config.reduce and not config.learn_leaves and config.method != "s":
        red = reduce_network(spn, class_var)
        if red is not None:
            return ReducedModel(spn, red, class_var, num_classes)
    return FullModel(spn, class_var, num_classes)


def _head(data: Any, n: int) -> Any:
    """The first ``n`` rows of a prepared data set (a tensor or a tuple of tensors; 0: all of it)."""
    if n <= 0:
        return data
    if isinstance(data, Tensor):
        return data[:n]
    if isinstance(data, tuple) and all(isinstance(t, Tensor) for t in data):
        return tuple(t[:n] for t in data)
    return data


def _as_config(config: Any) -> WeightLearningConfig:
    if isinstance(config, WeightLearningConfig):
        return config
    if hasattr(config, "items"):
        return WeightLearningConfig.from_dict(config)
    raise ValueError(f"config must be a WeightLearningConfig or a mapping, got {type(config).__name__}")


def train_weights(
    spn: Network,
    x: Rows,
    class_var: int,
    num_classes: int,
    config: Union[WeightLearningConfig, Any],
    x_val: Optional[Rows] = None,
    writer: Any = None,
    progress: bool = False,
) -> Tuple[Network, History]:
    """Learn the parameters of ``spn`` in place with ``config.method``.

    Args:
        spn: a compiled network (its sum weights; with ``learn_leaves`` its leaves too) or a
            tensorized one (sum weights and class prior; with ``learn_leaves`` the leaves too,
            see docs/weights.md). Updated in place.
        x: ``(n, num_vars)`` training rows (integer codes) with the label in column
            ``class_var``, or a DataLoader yielding such batches. On the fast path
            (``config.reduce``) a DataLoader is read once to compute block values and the
            mini-batches are then drawn with ``batch_size``; on the full path its own batches
            are the mini-batches. ``validation_fraction`` needs a tensor.
        class_var: column of the class variable; num_classes: its number of values.
        config: a :class:`WeightLearningConfig` (or a mapping of its fields, e.g. from Hydra).
        x_val: validation rows (tensor or DataLoader); else ``validation_fraction`` of ``x``.
        writer: a ``SummaryWriter`` or None (see :mod:`spn_torch.learning.monitor` for tags).
        progress: show a tqdm bar over epochs.
    Returns:
        ``spn`` and the :class:`History` (entry 0 = before training). With ``patience`` and
        validation rows the network ends with the weights of the best validation objective
        (CLL for "d"/"hd", LL otherwise).
    """
    cfg = _as_config(config)
    if isinstance(x, Tensor):
        check_rows(x, spn.num_vars, class_var, num_classes, "x")
        if x_val is None:
            x, x_val = split_validation(x, cfg.validation_fraction, cfg.seed)
    elif x_val is None and cfg.validation_fraction > 0:
        raise ValueError("validation_fraction needs x as a tensor; pass x_val with a DataLoader")
    if isinstance(x_val, Tensor):
        check_rows(x_val, spn.num_vars, class_var, num_classes, "x_val")

    key = "cll" if cfg.discriminative else "ll"
    history = History()
    log_start(writer, spn, cfg.to_dict())
    setup = time.perf_counter()
    if cfg.method != "s" and cfg.epochs > 0 and isinstance(spn, CompiledSPN):
        floor_weights(spn, cfg.min_weight, cfg.renormalize)
    model = make_model(spn, class_var, num_classes, cfg)
    train_data = model.prepare(x)
    val_data = model.prepare(x_val) if x_val is not None else None
    history.setup_seconds = time.perf_counter() - setup

    monitor = _head(train_data, cfg.monitor_rows)

    def measure(epoch: int, seconds: float) -> dict:
        train = model.evaluate(monitor)
        val = model.evaluate(val_data) if val_data is not None else None
        rec = history.append(epoch, train, val, seconds, cfg.lr)
        log_epoch(writer, model.net, rec)
        return rec

    rec = measure(0, 0.0)
    if cfg.method == "s" or cfg.epochs == 0:
        history.stopped = "no_optimization" if cfg.method == "s" else "epochs"
        return spn, history

    learner = model.make_learner(cfg)
    gen = torch.Generator().manual_seed(cfg.seed)
    early = cfg.patience > 0 and val_data is not None
    best, best_state, bad, step = rec[f"val_{key}"], snapshot(model.net) if early else None, 0, 0
    prev = rec[f"train_{key}"]
    bar = ProgressBar(cfg.epochs, cfg.method, progress)
    device = model.device
    try:
        for epoch in range(1, cfg.epochs + 1):
            start = time.perf_counter()
            for batch in model.batches(train_data, cfg.batch_size, gen):
                rows = int(batch[0].shape[0]) if isinstance(batch, tuple) else int(batch.shape[0])
                log_step(writer, step, learner.step(batch), rows)
                step += 1
            learner.end_epoch()
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            rec = measure(epoch, time.perf_counter() - start)
            bar.update(rec)
            history.best_epoch = epoch
            if early:
                if rec[f"val_{key}"] > best:
                    best, best_state, bad = rec[f"val_{key}"], snapshot(model.net), 0
                else:
                    bad += 1
                    history.best_epoch = epoch - bad
                    if bad >= cfg.patience:
                        history.stopped = "early_stopping"
                        break
            if cfg.tol > 0 and abs(rec[f"train_{key}"] - prev) < cfg.tol:
                history.stopped = "converged"
                break
            prev = rec[f"train_{key}"]
    finally:
        bar.close()
        learner.close()
        if early and best_state is not None:
            restore(model.net, best_state)
        model.finish()
    return spn, history
