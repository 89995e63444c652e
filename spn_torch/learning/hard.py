"""Hard gradient methods "hg" and "hd": edge counts of max-product (MPE) trees, update in w-space.

Generative ("hg"): Δw = lr * c / w, with c the number of rows of the batch whose MPE tree
(label observed) uses edge n->j; this is the gradient of sum_b log M(x_b, y_b), M the
max-product value. Discriminative ("hd"): Δw = lr * (c_obs - c_unobs) / w, where c_unobs are
the counts of the MPE trees with the class variable unobserved (the max over it), the gradient of
sum_b [log M(x_b, y_b) - log M(x_b)]. Counts come from one batched top-down pass per query.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, List, Optional, Union

import torch
from torch import Tensor

from spn_torch.learning.config import WeightLearningConfig
from spn_torch.learning.evaluate import labels_of
from spn_torch.learning.weights import all_weights, gradient_step
from spn_torch.network import CompiledSPN

if TYPE_CHECKING:
    from spn_torch.learning.model import FullModel, ReducedModel


def hide_class(x: Tensor, class_var: int) -> Tensor:
    """A copy of ``x`` ``(batch, num_vars)`` with the class column set to -1 (unobserved)."""
    out = x.clone()
    out[:, class_var] = -1
    return out


@torch.no_grad()
def hard_counts(spn: CompiledSPN, x: Tensor, class_var: int, num_classes: int, discriminative: bool) -> List[Tensor]:
    """Per sum layer ``(num_nodes, max_children)`` counts c (or c_obs - c_unobs when discriminative)."""
    labels_of(x, class_var, num_classes)
    observed = spn.mpe_counts(x)
    if not discriminative:
        return observed
    hidden = spn.mpe_counts(hide_class(x, class_var))
    return [a - b for a, b in zip(observed, hidden)]


@torch.no_grad()
def hard_objective(spn: CompiledSPN, x: Tensor, class_var: int, discriminative: bool) -> Tensor:
    """Per-row ``(batch,)`` log M(x, y), or log M(x, y) - log M(x) when discriminative."""
    obj = spn.log_max(x)
    if discriminative:
        obj = obj - spn.log_max(hide_class(x, class_var))
    return obj


class HardLearner:
    """One hard-gradient update per mini-batch: w += lr * counts / w, L2, floor, renormalize."""

    def __init__(self, model: Union["FullModel", "ReducedModel"], config: WeightLearningConfig) -> None:
        if config.learn_leaves:
            raise ValueError(f"learn_leaves with method {config.method!r} on a compiled network: its leaves are "
                             "learned by the soft methods 'g'/'d' and by hard EM 'em'")
        if config.optimizer != "sgd":
            raise ValueError(f"method {config.method!r} on a compiled network updates in w-space with 'sgd'; "
                             f"optimizer {config.optimizer!r} is for its soft methods 'g' and 'd'")
        self.model, self.cfg = model, config
        self.spn = model.net

    def end_epoch(self) -> None:
        """Nothing happens between epochs."""

    def close(self) -> None:
        """Nothing to restore."""

    @torch.no_grad()
    def step(self, x: Any) -> Optional[float]:
        """Update on a batch of the model's data; returns None (no batch objective comes for free)."""
        cfg = self.cfg
        counts = self.model.counts(x, cfg.discriminative)
        grads = [c / w.clamp(min=cfg.min_weight * 1e-3) for c, w in zip(counts, all_weights(self.spn))]
        gradient_step(self.spn, grads, cfg.lr, cfg.l2, cfg.min_weight, cfg.renormalize)
        return None
