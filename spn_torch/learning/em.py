"""Hard (Viterbi) EM "em": w_nj proportional to c_nj + smoothing, c accumulated over an epoch.

The E-step is the batched MPE top-down pass with the label observed (the same counts as "hg");
the M-step runs once per epoch from the counts of all batches under the epoch's starting
weights. A sum node that no MPE tree reached keeps its weights when ``smoothing`` is 0.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, List, Optional, Union

import torch
from torch import Tensor

from spn_torch.learning.config import WeightLearningConfig
from spn_torch.learning.weights import all_weights, write_weights

if TYPE_CHECKING:
    from spn_torch.learning.model import FullModel, ReducedModel


class HardEM:
    """Accumulate counts with :meth:`step`, apply the M-step with :meth:`end_epoch`."""

    def __init__(self, model: Union["FullModel", "ReducedModel"], config: WeightLearningConfig) -> None:
        self.model, self.cfg = model, config
        self.spn = model.net
        self.counts: Optional[List[Tensor]] = None

    def close(self) -> None:
        """Nothing to restore."""

    @torch.no_grad()
    def step(self, x: Any) -> Optional[float]:
        """E-step on a batch of the model's data: add its MPE edge counts; returns None."""
        c = self.model.counts(x, False)
        self.counts = c if self.counts is None else [a + b for a, b in zip(self.counts, c)]
        return None

    @torch.no_grad()
    def end_epoch(self) -> None:
        """M-step: w = (c + smoothing) / sum, floored at ``min_weight``; resets the counts (``lr``, ``l2`` unused)."""
        if self.counts is None:
            return
        cfg = self.cfg
        new = []
        for layer, c, w in zip(self.spn.sum_layers(), self.counts, all_weights(self.spn)):
            target = torch.where(layer.mask, c + cfg.smoothing, torch.zeros_like(c))
            total = target.sum(dim=1, keepdim=True)
            target = torch.where(total > 0, target / total.clamp(min=1e-300), w / w.sum(dim=1, keepdim=True))
            new.append(target)
        write_weights(self.spn, new, cfg.min_weight, True)
        self.counts = None
