"""Learning every parameter of a :class:`~spn_torch.tensorized.TensorizedSPN`: leaves, sums, prior.

The network is parametrized by logits (each distribution is a softmax), so every gradient
method is autograd of one batched objective plus an optimizer step on all logits:

* ``d``: mean log P(y | x) (+ ``hybrid`` * mean log P(x, y) / num_vars, a generative term
  that keeps log P(x) meaningful for out-of-distribution detection);
* ``g``: mean log P(x, y) / num_vars;
* ``hd``: the max-product counterpart of ``d``: mean [log M(x, y) - log sum_c M(x, c)] with
  M(x, c) the max-product value of class c (gradients flow along each class's MPE tree only:
  the derivative of a max is the indicator of its arg-max child). The paper's
  ``log M(x, y) - log max_c M(x, c)`` is 0 for every row as soon as all classes tie, and on
  a network whose classes share their lower layers gradient ascent finds exactly that (the
  measured accuracy stayed at the majority class); normalizing over the classes removes the
  degenerate optimum;
* ``hg``: mean log M(x, y) / num_vars.

``em`` is hard (Viterbi) EM: the E-step counts, over an epoch, how often each leaf category,
sum edge and class is used by the MPE trees of the training rows with the label observed
(:meth:`TensorizedSPN.mpe_counts`, one batched top-down pass); the M-step sets every
distribution to its counts plus ``smoothing``, normalized. With ``em_step`` < 1 it is stepwise
(mini-batch) EM: an M-step after every mini-batch moves each distribution the share ``em_step``
of the way to the batch's normalized counts + ``smoothing`` (in probability space).
"""

from __future__ import annotations

import math
from typing import Dict, Iterable, Iterator, List, Optional, Tuple

import torch
from torch import Tensor

from spn_torch.learning.config import WeightLearningConfig
from spn_torch.learning.ebw import ebw_update
from spn_torch.learning.evaluate import labels_of
from spn_torch.learning.protocols import WeightLearner
from spn_torch.semiring import Semiring
from spn_torch.tensorized.network import TensorizedSPN

EVAL_BATCH: int = 500
Data = Tuple[Tensor, Tensor]  # (levels (n, H, W) int64, labels (n,) int64)


class TensorizedModel:
    """A :class:`TensorizedSPN` and its objectives on ``(levels (n, H, W), labels (n,))`` data sets."""

    def __init__(self, net: TensorizedSPN, class_var: int, num_classes: int) -> None:
        if class_var != net.class_var or num_classes != net.num_classes:
            raise ValueError(f"the tensorized SPN has class_var={net.class_var} and {net.num_classes} classes, "
                             f"got class_var={class_var}, num_classes={num_classes}")
        self.net = net
        self.class_var, self.num_classes = class_var, num_classes
        self.device = next(net.parameters()).device

    def prepare(self, rows: Tensor | Iterable) -> Data:
        """Pixels ``(n, H, W)`` and checked labels ``(n,)`` of ``(n, num_vars)`` rows (a DataLoader is read once)."""
        if not isinstance(rows, Tensor):
            parts = [item[0] if isinstance(item, (tuple, list)) else item for item in rows]
            rows = torch.cat(parts) if parts else torch.zeros(0, self.net.num_vars, dtype=torch.long)
        rows = rows.to(self.device)
        y = labels_of(rows, self.class_var, self.num_classes)
        pixels = rows[:, : self.net.num_pixels].long()
        if bool((pixels < 0).any()) or bool((pixels >= self.net.num_values).any()):
            raise ValueError(f"training pixels must lie in 0..{self.net.num_values - 1} (no missing values)")
        return pixels.reshape(-1, self.net.height, self.net.width), y

    def batches(self, data: Data, batch_size: int, gen: torch.Generator) -> Iterator[Data]:
        levels, y = data
        perm = torch.randperm(levels.shape[0], generator=gen).to(levels.device)
        for start in range(0, levels.shape[0], batch_size):
            idx = perm[start : start + batch_size]
            yield levels.index_select(0, idx), y.index_select(0, idx)

    def joint(self, levels: Tensor, semiring: Semiring) -> Tensor:
        """log P(x, y = c) ``(batch, C)`` (``Semiring.MAX_PRODUCT``: the max-product values)."""
        return self.net.joint_from_levels(levels, None, semiring)

    @torch.no_grad()
    def evaluate(self, data: Data) -> Dict[str, float]:
        """LL from the sum-product joint; CLL and accuracy from the class scores the network
        classifies with (max-product ones with ``net.max_classes``)."""
        levels, y = data
        ll = cll = 0.0
        correct = 0
        for start in range(0, levels.shape[0], EVAL_BATCH):
            yb = y[start : start + EVAL_BATCH]
            lb = levels[start : start + EVAL_BATCH]
            joint = self.joint(lb, Semiring.SUM_PRODUCT)
            ll += float(joint.gather(1, yb.unsqueeze(1)).sum())
            scores = self.joint(lb, Semiring.MAX_PRODUCT) if self.net.max_classes else joint
            cll += float((scores.gather(1, yb.unsqueeze(1)).squeeze(1) - torch.logsumexp(scores, dim=1)).sum())
            correct += int((scores.argmax(dim=1) == yb).sum())
        n = max(int(levels.shape[0]), 1)
        return {"ll": ll / n, "cll": cll / n, "acc": correct / n, "n": int(levels.shape[0])}

    def make_learner(self, config: WeightLearningConfig) -> WeightLearner:
        """The learner of ``config.method``; the hard gradient methods also make the network classify
        by its max-product class scores (what they train; the sum-product posterior does not
        follow them: it stayed at the majority class in the measurements)."""
        self.net.max_classes = config.method in ("hd", "hg")
        if config.method == "em":
            return TensorizedHardEM(self, config)
        if config.method in ("d", "g", "hd", "hg"):
            return TensorizedGradientLearner(self, config)
        raise ValueError(f"method {config.method!r} has no learner (method 's' keeps the parameters)")

    def finish(self) -> None:
        """Nothing to copy: ``net`` is the caller's network."""


def batch_objective(model: TensorizedModel, batch: Data, method: str, hybrid: float) -> Tensor:
    """The per-row objective ``(batch,)`` that method ``method`` ascends (see the module doc)."""
    levels, y = batch
    semiring = Semiring.MAX_PRODUCT if method in ("hd", "hg") else Semiring.SUM_PRODUCT
    joint = model.joint(levels, semiring)
    picked = joint.gather(1, y.unsqueeze(1)).squeeze(1)
    scale = 1.0 / model.net.num_vars
    if method in ("g", "hg"):
        return picked * scale
    obj = picked - torch.logsumexp(joint, dim=1)
    if hybrid > 0:
        obj = obj + hybrid * scale * picked
    return obj


class TensorizedGradientLearner:
    """Adam (or plain SGD) on the logits of every parameter, one step per mini-batch.

    ``learn_leaves=False`` keeps the leaf logits fixed; ``l2`` adds ``l2 * sum(logits^2)`` of the
    sum and prior logits to the loss.
    """

    def __init__(self, model: TensorizedModel, config: WeightLearningConfig) -> None:
        self.model, self.cfg = model, config
        net = model.net
        self.params: List[torch.nn.Parameter] = [p for name, p in net.named_parameters()
                                                 if config.learn_leaves or not name.startswith("leaf.")]
        self._flags = [p.requires_grad for p in self.params]
        for p in self.params:
            p.requires_grad_(True)
        self.decayed = [p for name, p in net.named_parameters() if not name.startswith("leaf.")]
        if config.optimizer == "adam":
            self.opt: torch.optim.Optimizer = torch.optim.Adam(self.params, lr=config.lr)
        else:
            self.opt = torch.optim.SGD(self.params, lr=config.lr)

    def step(self, batch: Data) -> float:
        with torch.enable_grad():
            obj = batch_objective(self.model, batch, self.cfg.method, self.cfg.hybrid)
            loss = -obj.mean()
            if self.cfg.l2 > 0:
                loss = loss + self.cfg.l2 * sum(p.pow(2).sum() for p in self.decayed)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
        self.opt.step()
        return float(obj.detach().sum())

    def end_epoch(self) -> None:
        """Nothing happens between epochs."""

    def close(self) -> None:
        for p, flag in zip(self.params, self._flags):
            p.requires_grad_(flag)
            p.grad = None


class TensorizedHardEM:
    """Hard EM over every parameter: MPE counts per mini-batch (:meth:`step`), M-step in :meth:`end_epoch`
    (``em_step`` = 1) or after every mini-batch, mixed in with step size ``em_step`` (< 1, stepwise EM).

    ``em_objective="conditional"`` (after ``em_warmup`` joint epochs): after every mini-batch an
    extended Baum-Welch update (:func:`~spn_torch.learning.ebw.ebw_update`, constant ``em_ebw``)
    from the counts with the label observed minus those with the label unobserved, mixed in
    with ``em_step`` (the warm-up epochs are then batch EM). ``em_class_scores="max"`` makes the network classify by its max-product
    class scores. With ``learn_leaves=False`` the leaf tables keep their values.
    """

    def __init__(self, model: TensorizedModel, config: WeightLearningConfig) -> None:
        self.model, self.cfg = model, config
        self.counts: Optional[List[Tensor]] = None
        self.epoch = 0
        model.net.max_classes = config.em_class_scores == "max"

    @property
    def conditional(self) -> bool:
        """True once the conditional (EBW) updates are on."""
        return self.cfg.em_objective != "joint" and self.epoch >= self.cfg.em_warmup

    def _targets(self) -> List[Tuple[torch.nn.Parameter, int]]:
        """The logits of every distribution in :meth:`TensorizedSPN.mpe_counts` order and their normalized axis."""
        net = self.model.net
        return ([(net.leaf.logits, 2)] + [(stage.sum.logits, -1) for stage in net.stages] + [(net.root.logits, 0)])

    @torch.no_grad()
    def step(self, batch: Data) -> Optional[float]:
        levels, y = batch
        net = self.model.net
        rows = torch.cat([levels.reshape(levels.shape[0], -1), y.unsqueeze(1)], 1)
        observed = torch.zeros_like(rows, dtype=torch.bool)
        c = net.mpe_counts(rows, observed)
        if self.conditional:
            self._ebw_step(c, self._denominator(rows, observed))
            return None
        self.counts = c if self.counts is None else [a + b for a, b in zip(self.counts, c)]
        if self.cfg.em_step < 1 and self.cfg.em_objective == "joint":  # the warm-up of conditional EM is batch EM
            self._m_step(self.cfg.em_step)
        return None

    @torch.no_grad()
    def end_epoch(self) -> None:
        """Batch EM (``em_step`` = 1): every distribution becomes (counts + smoothing) normalized."""
        self._m_step(1.0)
        self.epoch += 1

    def _denominator(self, rows: Tensor, observed: Tensor) -> List[Tensor]:
        """Denominator counts of ``rows`` ``(batch, num_vars)``: ``conditional``: the MPE trees with the
        label unobserved; ``conditional_soft``: every class's MPE tree weighted by the max-product
        class posterior softmax_c log M(x, c) (the hard counterpart of log sum_c M(x, c), as ``hd``)."""
        net = self.model.net
        if self.cfg.em_objective == "conditional":
            unlabelled = observed.clone()
            unlabelled[:, net.class_var] = True
            return net.mpe_counts(rows, unlabelled)
        levels = rows[:, : net.num_pixels].reshape(-1, net.height, net.width)
        post = torch.softmax(self.model.joint(levels, Semiring.MAX_PRODUCT), dim=1)  # (batch, C)
        total: Optional[List[Tensor]] = None
        for c in range(net.num_classes):  # C passes over the batch (C = 3), not a loop over rows or nodes
            as_c = rows.clone()
            as_c[:, net.class_var] = c
            part = net.mpe_counts(as_c, observed, post[:, c])
            total = part if total is None else [a + b for a, b in zip(total, part)]
        assert total is not None
        return total

    def _ebw_step(self, num: List[Tensor], den: List[Tensor]) -> None:
        """p <- (1 - em_step) p + em_step EBW(p; num, den), per distribution."""
        eta = self.cfg.em_step
        for i, ((param, axis), n, d) in enumerate(zip(self._targets(), num, den)):
            if i == 0 and not self.cfg.learn_leaves:
                continue
            old = param - torch.logsumexp(param, dim=axis, keepdim=True)
            fresh = ebw_update(old, n, d, axis, self.cfg.em_ebw, self.cfg.min_weight)
            if eta < 1:
                fresh = torch.logaddexp(old + math.log1p(-eta), fresh + math.log(eta))
            param.copy_(fresh)

    def _m_step(self, eta: float) -> None:
        """p <- (1 - eta) p + eta (counts + smoothing) / sum, per distribution; resets the counts."""
        if self.counts is None:
            return
        s = self.cfg.smoothing
        for i, ((param, axis), c) in enumerate(zip(self._targets(), self.counts)):
            if i == 0 and not self.cfg.learn_leaves:
                continue
            total = c + s
            fresh = torch.log(total.clamp_min(1e-30)) - torch.log(total.sum(dim=axis, keepdim=True).clamp_min(1e-30))
            fresh = fresh.to(param.dtype)
            if eta < 1:  # mix in probability space; the logits may be unnormalized, so normalize them first
                old = param - torch.logsumexp(param, dim=axis, keepdim=True)
                fresh = torch.logaddexp(old + math.log1p(-eta), fresh + math.log(eta))
            # a distribution no tree reached (possible only with smoothing 0) keeps its values
            reached = (c.sum(dim=axis, keepdim=True) > 0) | (s > 0)
            param.copy_(torch.where(reached, fresh, param))
        self.counts = None

    def close(self) -> None:
        """Nothing to restore."""
