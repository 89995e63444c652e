"""The root of a class-conditional tensorized SPN: a sum over the classes weighted by P(y)."""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from spn_torch.layers.dense_reduce import choose_last, reduce_last
from spn_torch.semiring import Semiring


class ClassRootLayer(nn.Module):
    """``S(x, y) = sum_c [y = c] P(c) S_c(x)``: one sub-network value per class, an indicator
    leaf per class value and the prior ``softmax(logits)`` ``(num_classes,)``.

    Args:
        num_classes: number of class values (>= 2).
        logits: optional initial prior logits ``(num_classes,)`` (default uniform).
    """

    def __init__(self, num_classes: int, logits: Optional[Tensor] = None) -> None:
        super().__init__()
        assert num_classes >= 2, f"a class root needs at least 2 classes, got {num_classes}"
        self.num_classes: int = int(num_classes)
        if logits is None:
            logits = torch.zeros(self.num_classes)
        assert tuple(logits.shape) == (self.num_classes,), f"prior logits must be ({self.num_classes},)"
        self.logits = nn.Parameter(logits.clone())

    def log_prior(self) -> Tensor:
        """log P(y) ``(num_classes,)``."""
        return torch.log_softmax(self.logits, dim=0)

    def joint(self, class_values: Tensor, class_leaves: Tensor, log_prior: Tensor) -> Tensor:
        """Per-class children of the root ``(batch, num_classes)``: log P(c) + log S_c(x) + indicator."""
        torch._assert(class_values.dim() == 2 and class_values.shape[1] == self.num_classes,
                      "class values must be (batch, num_classes)")
        return class_values + log_prior + class_leaves

    def forward(self, class_values: Tensor, class_leaves: Tensor, semiring: Semiring, log_prior: Tensor) -> Tensor:
        """Root log-value ``(batch,)`` from ``class_values`` ``(batch, num_classes)`` (log S_c(x)) and
        the indicator leaves ``class_leaves`` ``(batch, num_classes)`` (0 or log 0), in ``semiring``."""
        return reduce_last(self.joint(class_values, class_leaves, log_prior), semiring)

    def backtrack(self, class_values: Tensor, class_leaves: Tensor, sample: bool, log_prior: Tensor) -> Tensor:
        """The class ``(batch,)`` int64 the root follows (``sample=False``: the best, MPE; ``sample=True``: drawn)."""
        return choose_last(self.joint(class_values, class_leaves, log_prior), sample)
