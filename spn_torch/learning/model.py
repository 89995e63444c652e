"""What the learners train: the full network over rows, or the reduced network over block values.

Both classes offer the same operations on a *data set* (from :meth:`prepare`) and on its
mini-batches (from :meth:`batches`): the soft objective, the hard edge counts and the
evaluation. ``net`` is the :class:`CompiledSPN` whose sum layers the learners update;
:meth:`finish` puts the learned weights into the caller's network.
"""

from __future__ import annotations

from typing import Any, Dict, Iterator, List, Tuple

import torch
from torch import Tensor

from spn_torch.learning.config import HARD_METHODS, SOFT_METHODS, WeightLearningConfig
from spn_torch.learning.data import Rows, iter_batches
from spn_torch.learning.em import HardEM
from spn_torch.learning.evaluate import _batches, evaluate, labels_of
from spn_torch.learning.hard import HardLearner, hard_counts
from spn_torch.learning.protocols import WeightLearner
from spn_torch.learning.reduce import ReducedNetwork, block_values
from spn_torch.learning.soft import SoftLearner, soft_objective
from spn_torch.network import CompiledSPN

EVAL_BATCH: int = 256


def compiled_learner(model: "FullModel | ReducedModel", config: WeightLearningConfig) -> WeightLearner:
    """The per-batch updater of ``config.method`` for a compiled network's model."""
    if config.method in SOFT_METHODS:
        return SoftLearner(model, config)
    if config.method in HARD_METHODS:
        return HardLearner(model, config)
    if config.method == "em":
        return HardEM(model, config)
    raise ValueError(f"method {config.method!r} has no learner (method 's' keeps the weights)")


class FullModel:
    """Objectives of the full network ``spn`` on rows ``(batch, num_vars)`` (labels in ``class_var``)."""

    def __init__(self, spn: CompiledSPN, class_var: int, num_classes: int) -> None:
        self.spn = self.net = spn
        self.class_var, self.num_classes = class_var, num_classes
        self.device = next(spn.buffers()).device

    def prepare(self, rows: Rows) -> Rows:
        return rows

    def batches(self, data: Rows, batch_size: int, gen: torch.Generator) -> Iterator[Tensor]:
        return iter_batches(data, batch_size, gen, self.device)

    def objective(self, batch: Tensor, discriminative: bool) -> Tensor:
        return soft_objective(self.spn, batch, self.class_var, self.num_classes, discriminative)

    def counts(self, batch: Tensor, discriminative: bool) -> List[Tensor]:
        return hard_counts(self.spn, batch, self.class_var, self.num_classes, discriminative)

    def evaluate(self, data: Rows) -> Dict[str, float]:
        return evaluate(self.spn, data, self.class_var, self.num_classes, EVAL_BATCH)

    def make_learner(self, config: WeightLearningConfig) -> WeightLearner:
        return compiled_learner(self, config)

    def finish(self) -> None:
        """Nothing to copy: ``net`` is the caller's network."""


class ReducedModel:
    """Objectives of a :class:`ReducedNetwork` on precomputed block values (leaves fixed).

    A data set is ``(blocks (n, num_classes, num_blocks), labels (n,))``; a batch is a slice of it.
    """

    def __init__(self, spn: CompiledSPN, red: ReducedNetwork, class_var: int, num_classes: int) -> None:
        self.spn, self.red, self.net = spn, red, red.net
        self.class_var, self.num_classes = class_var, num_classes
        self.device = next(spn.buffers()).device

    def prepare(self, rows: Rows) -> Tuple[Tensor, Tensor]:
        """Block values of every row for every class (one full pass per class), checked labels."""
        def checked() -> Iterator[Tensor]:
            for xb in _batches(rows, EVAL_BATCH):
                xb = xb.to(self.device)
                labels_of(xb, self.class_var, self.num_classes)
                yield xb
        return block_values(self.spn, self.red, checked(), self.class_var, self.num_classes)

    def batches(self, data: Tuple[Tensor, Tensor], batch_size: int, gen: torch.Generator) -> Iterator[Any]:
        v, y = data
        perm = torch.randperm(v.shape[0], generator=gen).to(v.device)
        for start in range(0, v.shape[0], batch_size):
            idx = perm[start : start + batch_size]
            yield v.index_select(0, idx), y.index_select(0, idx)

    def _log_z(self, v: Tensor) -> Tensor:
        return self.red.root(v.new_zeros(1, self.red.num_blocks))[0]

    def _joint(self, v: Tensor) -> Tensor:
        b, c, k = v.shape
        return self.red.root(v.reshape(b * c, k)).view(b, c)

    @staticmethod
    def _observed(v: Tensor, y: Tensor) -> Tensor:
        return v[torch.arange(v.shape[0], device=v.device), y]

    def objective(self, batch: Tuple[Tensor, Tensor], discriminative: bool) -> Tensor:
        v, y = batch
        if discriminative:
            joint = self._joint(v)
            return joint.gather(1, y.unsqueeze(1)).squeeze(1) - torch.logsumexp(joint, dim=1)
        return self.red.root(self._observed(v, y)) - self._log_z(v)

    @torch.no_grad()
    def counts(self, batch: Tuple[Tensor, Tensor], discriminative: bool) -> List[Tensor]:
        v, y = batch
        _, observed = self.net.top_down(self.red.propagate(self._observed(v, y), True), False)
        if not discriminative:
            return observed
        _, hidden = self.net.top_down(self.red.propagate(v.amax(dim=1), True), False)
        return [a - b for a, b in zip(observed, hidden)]

    @torch.no_grad()
    def evaluate(self, data: Tuple[Tensor, Tensor]) -> Dict[str, float]:
        v_all, y_all = data
        log_z = self._log_z(v_all)
        ll = cll = 0.0
        correct = 0
        for start in range(0, v_all.shape[0], EVAL_BATCH):
            v, y = v_all[start : start + EVAL_BATCH], y_all[start : start + EVAL_BATCH]
            joint = self._joint(v)
            picked = joint.gather(1, y.unsqueeze(1)).squeeze(1)
            ll += float((picked - log_z).sum())
            cll += float((picked - torch.logsumexp(joint, dim=1)).sum())
            correct += int((joint.argmax(dim=1) == y).sum())
        n = int(v_all.shape[0])
        return {"ll": ll / n, "cll": cll / n, "acc": correct / n, "n": n}

    def make_learner(self, config: WeightLearningConfig) -> WeightLearner:
        return compiled_learner(self, config)

    def finish(self) -> None:
        """Copy the learned weights into the caller's network."""
        self.red.push_weights(self.spn)
