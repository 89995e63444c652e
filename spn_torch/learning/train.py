"""The weight-learning entry point :func:`train_weights`."""

from __future__ import annotations

import time
from typing import Any, Iterator, Optional, Tuple, Union

import torch
from torch import Tensor

from spn_torch.learning.config import WeightLearningConfig
from spn_torch.learning.data import Rows, check_rows, split_validation
from spn_torch.learning.history import History
from spn_torch.learning.model import FullModel, ReducedModel
from spn_torch.learning.monitor import ProgressBar, log_epoch, log_start, log_step
from spn_torch.learning.protocols import TrainableModel
from spn_torch.learning.reduce import reduce_network, reduced_edges
from spn_torch.learning.tensorized import TensorizedModel
from spn_torch.learning.weights import floor_weights, restore, snapshot
from spn_torch.network import CompiledSPN
from spn_torch.tensorized.network import TensorizedSPN

Network = Union[CompiledSPN, TensorizedSPN]
_clock = time.perf_counter  # the wall clock of epoch times and of the time budget (tests replace it)


def make_model(spn: Network, class_var: int, num_classes: int, config: WeightLearningConfig) -> TrainableModel:
    """What the loop trains: a tensorized network's model; for a compiled network the reduced
    model when ``config.reduce``, the leaves stay fixed and the reduction pays, else the full one.

    The reduction pays when the small network, run once per class value, has fewer edges than
    the full network (:func:`reduction_pays`); both models compute the same objectives.
    """
    if isinstance(spn, TensorizedSPN):
        return TensorizedModel(spn, class_var, num_classes)
    if config.reduce and not config.learn_leaves and config.method != "s" and reduction_pays(spn, num_classes):
        red = reduce_network(spn, class_var)
        if red is not None:
            return ReducedModel(spn, red, class_var, num_classes)
    return FullModel(spn, class_var, num_classes)


def reduction_pays(spn: CompiledSPN, num_classes: int) -> bool:
    """Whether the reduced network, evaluated for each of the ``num_classes`` class values over
    precomputed block values, is smaller than the full network: true for LearnSPN networks
    (big sum-free products of pixel leaves), false for the clustering architecture (a sum above
    every mixture of pixel leaves; reducing its 1.04M edges kept 0.91M, so every evaluation
    cost 3x a full pass and the block values of 2,000 rows took 7 GB)."""
    return num_classes * reduced_edges(spn) < spn.num_edges()


def _take(data: Any, idx: Tensor, what: str) -> Any:
    """Rows ``idx`` of a prepared data set (a tensor or a tuple of tensors with rows first)."""
    if isinstance(data, Tensor):
        return data.index_select(0, idx.to(data.device))
    if isinstance(data, tuple) and all(isinstance(t, Tensor) for t in data):
        return tuple(t.index_select(0, idx.to(t.device)) for t in data)
    raise ValueError(f"weight learning field {what!r} needs the rows as a tensor, not {type(data).__name__}; "
                     f"pass a tensor or set {what}=0")


def _num_rows(data: Any, what: str) -> int:
    """Rows of a prepared data set that :func:`_take` can index (else the error naming ``what``)."""
    _take(data, torch.zeros(0, dtype=torch.long), what)
    return int(data.shape[0]) if isinstance(data, Tensor) else int(data[0].shape[0])


def _head(data: Any, n: int) -> Any:
    """The first ``n`` rows of a prepared data set (a tensor or a tuple of tensors; 0: all of it)."""
    if n <= 0:
        return data
    if isinstance(data, Tensor):
        return data[:n]
    if isinstance(data, tuple) and all(isinstance(t, Tensor) for t in data):
        return tuple(t[:n] for t in data)
    return data


def _val_subset(data: Any, n: int, seed: int) -> Any:
    """A fixed random subset of ``n`` validation rows, in their original order (0 or ``n`` >= all: all rows)."""
    if n <= 0 or data is None:
        return data
    total = _num_rows(data, "val_rows")
    if n >= total:
        return data
    gen = torch.Generator().manual_seed(seed + 7919)
    idx = torch.randperm(total, generator=gen)[:n].sort().values
    return _take(data, idx, "val_rows")


class _EpochRows:
    """Row indices of each epoch when ``epoch_rows`` caps them: consecutive slices of a running
    shuffled order over all ``total`` rows, reshuffled (with ``gen``) when it is used up."""

    def __init__(self, total: int, per_epoch: int, gen: torch.Generator) -> None:
        self.total, self.per_epoch, self.gen = total, per_epoch, gen
        self.order = torch.randperm(total, generator=gen)
        self.pos = 0

    def next(self) -> Tensor:
        parts, need = [], min(self.per_epoch, self.total)
        while need > 0:
            if self.pos >= self.total:
                self.order, self.pos = torch.randperm(self.total, generator=self.gen), 0
            take = self.order[self.pos : self.pos + need]
            parts.append(take)
            self.pos += int(take.shape[0])
            need -= int(take.shape[0])
        return torch.cat(parts)


def _batches(model: TrainableModel, data: Any, cfg: WeightLearningConfig, gen: torch.Generator,
             epoch_rows: Optional[_EpochRows]) -> Iterator[Any]:
    """The mini-batches of one epoch: the model's own over all rows, or ``batch_size`` slices of
    the epoch's capped rows (``epoch_rows``), moved to the model's device."""
    if epoch_rows is None:
        yield from model.batches(data, cfg.batch_size, gen)
        return
    idx = epoch_rows.next()
    for start in range(0, int(idx.shape[0]), cfg.batch_size):
        batch = _take(data, idx[start : start + cfg.batch_size], "epoch_rows")
        yield tuple(t.to(model.device) for t in batch) if isinstance(batch, tuple) else batch.to(model.device)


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
    clock = _clock()  # the start of the time budget (max_seconds)
    history = History()
    log_start(writer, spn, cfg.to_dict())
    if cfg.method != "s" and cfg.epochs > 0 and isinstance(spn, CompiledSPN):
        floor_weights(spn, cfg.min_weight, cfg.renormalize)
    model = make_model(spn, class_var, num_classes, cfg)
    train_data = model.prepare(x)
    val_data = _val_subset(model.prepare(x_val), cfg.val_rows, cfg.seed) if x_val is not None else None
    history.setup_seconds = _clock() - clock

    monitor = _head(train_data, cfg.monitor_rows)
    eval_seconds = 0.0  # what the last per-epoch evaluation took: kept back from the budget

    def measure(epoch: int, seconds: float, rows: int) -> dict:
        nonlocal eval_seconds
        t0 = _clock()
        train = model.evaluate(monitor)
        val = model.evaluate(val_data) if val_data is not None else None
        rec = history.append(epoch, train, val, seconds, cfg.lr, rows)
        log_epoch(writer, model.net, rec)
        eval_seconds = _clock() - t0
        return rec

    def out_of_time() -> bool:
        return cfg.max_seconds > 0 and _clock() - clock + eval_seconds >= cfg.max_seconds

    rec = measure(0, 0.0, 0)
    if cfg.method == "s" or cfg.epochs == 0:
        history.stopped = "no_optimization" if cfg.method == "s" else "epochs"
        return spn, history

    learner = model.make_learner(cfg)
    gen = torch.Generator().manual_seed(cfg.seed)
    epoch_rows = _EpochRows(_num_rows(train_data, "epoch_rows"), cfg.epoch_rows, gen) if cfg.epoch_rows > 0 else None
    # the best validation parameters are kept with early stopping and with a time budget
    keep_best = val_data is not None and (cfg.patience > 0 or cfg.max_seconds > 0)
    best, best_state, bad, step = rec[f"val_{key}"], snapshot(model.net) if keep_best else None, 0, 0
    prev = rec[f"train_{key}"]
    bar = ProgressBar(cfg.epochs, cfg.method, progress)
    device = model.device
    try:
        for epoch in range(1, cfg.epochs + 1):
            start = _clock()
            rows_done, timed_out = 0, False
            for batch in _batches(model, train_data, cfg, gen, epoch_rows):
                if out_of_time():
                    timed_out = True
                    break
                rows = int(batch[0].shape[0]) if isinstance(batch, tuple) else int(batch.shape[0])
                log_step(writer, step, learner.step(batch), rows)
                step += 1
                rows_done += rows
            if timed_out and rows_done == 0:  # nothing learned since the last measurement
                history.stopped = "time_budget"
                break
            learner.end_epoch()
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            rec = measure(epoch, _clock() - start, rows_done)
            bar.update(rec)
            history.best_epoch = epoch
            if keep_best:
                if rec[f"val_{key}"] > best:
                    best, best_state, bad = rec[f"val_{key}"], snapshot(model.net), 0
                else:
                    bad += 1
                    history.best_epoch = epoch - bad
            if timed_out:
                history.stopped = "time_budget"
                break
            if cfg.patience > 0 and val_data is not None and bad >= cfg.patience:
                history.stopped = "early_stopping"
                break
            if cfg.tol > 0 and abs(rec[f"train_{key}"] - prev) < cfg.tol:
                history.stopped = "converged"
                break
            prev = rec[f"train_{key}"]
    finally:
        bar.close()
        learner.close()
        if keep_best and best_state is not None:
            restore(model.net, best_state)
        model.finish()
    return spn, history
