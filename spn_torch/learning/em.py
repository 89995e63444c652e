"""Hard (Viterbi) EM "em": w_nj proportional to c_nj + smoothing, c accumulated over an epoch.

The E-step is the batched MPE top-down pass with the label observed (the same counts as "hg");
the M-step runs once per epoch from the counts of all batches under the epoch's starting
weights. A sum node that no MPE tree reached keeps its weights when ``smoothing`` is 0.

With ``learn_leaves`` the same trees also re-estimate the leaves: a categorical leaf (one
with at least two possible values; indicators stay fixed) becomes its MPE-assigned value counts
+ smoothing, normalized; a Gaussian leaf the mean and standard deviation of the values assigned
to it (kept when fewer than two rows reached it; std floored at exp(MIN_LOG_STD)).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, List, Optional, Union

import torch
from torch import Tensor

from spn_torch.learning.config import WeightLearningConfig
from spn_torch.learning.weights import all_weights, write_weights
from spn_torch.logspace import LOG_ZERO
from spn_torch.network import CompiledSPN
from spn_torch.semiring import Semiring

MIN_LOG_STD: float = -9.0

if TYPE_CHECKING:
    from spn_torch.learning.model import FullModel, ReducedModel


def leaf_statistics(spn: CompiledSPN, x: Tensor) -> tuple[List[Tensor], Tensor, Tensor]:
    """One MPE pass over rows ``x`` ``(batch, num_vars)`` (missing entries allowed).

    Returns:
        the edge counts per sum layer (as :meth:`CompiledSPN.mpe_counts`), categorical value
        counts ``(num_cat_leaves, max_categories)`` and Gaussian sums ``(3, num_gauss_leaves)``
        (count, sum of x, sum of x^2) of the observed values each active leaf explains.
    """
    missing = spn.default_missing(x)
    values = spn.values(x, missing, Semiring.MAX_PRODUCT)
    active, counts = spn.top_down(values, False)
    cat, gauss = spn.categorical, spn.gaussian
    nc, ng = cat.num_leaves, gauss.num_leaves
    leaf_active = active[:, 1 : 1 + nc + ng]
    xf = torch.where(missing, torch.zeros_like(x), x)
    w_cat = leaf_active[:, :nc] * (~missing.index_select(1, cat.var)).to(active.dtype)
    codes = xf.long().index_select(1, cat.var) + torch.arange(nc, device=x.device) * cat.max_categories
    cat_counts = torch.zeros(nc * cat.max_categories, dtype=active.dtype, device=x.device)
    cat_counts.index_add_(0, codes.reshape(-1), w_cat.reshape(-1))
    w_g = leaf_active[:, nc:] * (~missing.index_select(1, gauss.var)).to(active.dtype)
    xg = xf.to(active.dtype).index_select(1, gauss.var)
    gauss_sums = torch.stack([w_g.sum(0), (w_g * xg).sum(0), (w_g * xg * xg).sum(0)])
    return counts, cat_counts.view(nc, cat.max_categories), gauss_sums


class HardEM:
    """Accumulate counts with :meth:`step`, apply the M-step with :meth:`end_epoch`."""

    def __init__(self, model: Union["FullModel", "ReducedModel"], config: WeightLearningConfig) -> None:
        if config.em_step != 1:
            raise ValueError(f"weight learning field 'em_step' = {config.em_step!r}: stepwise hard EM is implemented "
                             "for tensorized networks (structure=convspn) only; use em_step=1")
        if config.em_objective != "joint" or config.em_class_scores != "sum":
            raise ValueError(f"weight learning field 'em_objective' = {config.em_objective!r} / 'em_class_scores' = "
                             f"{config.em_class_scores!r}: conditional hard EM and max-product class scores are "
                             "implemented for tensorized networks (structure=convspn) only; use the defaults")
        self.model, self.cfg = model, config
        self.spn = model.net
        self.counts: Optional[List[Tensor]] = None
        self.leaf_stats: Optional[List[Tensor]] = None
        if config.learn_leaves:
            assert model.net is getattr(model, "spn", None), "learn_leaves needs the full network"
            live = self.spn.categorical.log_probs.detach() > 0.5 * LOG_ZERO
            self.cat_mask = live & (live.sum(1, keepdim=True) >= 2)

    def close(self) -> None:
        """Nothing to restore."""

    @torch.no_grad()
    def step(self, x: Any) -> Optional[float]:
        """E-step on a batch of the model's data: add its MPE edge (and leaf) counts; returns None."""
        if self.cfg.learn_leaves:
            c, cat, gauss = leaf_statistics(self.spn, x)
            stats = [cat, gauss]
            self.leaf_stats = stats if self.leaf_stats is None else [a + b for a, b in zip(self.leaf_stats, stats)]
        else:
            c = self.model.counts(x, False)
        self.counts = c if self.counts is None else [a + b for a, b in zip(self.counts, c)]
        return None

    def end_epoch(self) -> None:
        """M-step: w = (c + smoothing) / sum, floored at ``min_weight``; resets the counts (``lr``, ``l2`` unused)."""
        if self.counts is None:
            return
        with torch.no_grad():
            cfg = self.cfg
            new = []
            for layer, c, w in zip(self.spn.sum_layers(), self.counts, all_weights(self.spn)):
                target = torch.where(layer.mask, c + cfg.smoothing, torch.zeros_like(c))
                total = target.sum(dim=1, keepdim=True)
                target = torch.where(total > 0, target / total.clamp(min=1e-300), w / w.sum(dim=1, keepdim=True))
                new.append(target)
            write_weights(self.spn, new, cfg.min_weight, True)
            if self.leaf_stats is not None:
                self._leaf_m_step(*self.leaf_stats)
        self.counts = None
        self.leaf_stats = None

    def _leaf_m_step(self, cat_counts: Tensor, gauss_sums: Tensor) -> None:
        cat = self.spn.categorical.log_probs
        m = self.cat_mask
        if cat.numel() > 0:
            target = torch.where(m, cat_counts + self.cfg.smoothing, torch.zeros_like(cat_counts))
            total = target.sum(1, keepdim=True)
            reached = total > 0
            fresh = torch.log(target.clamp(min=max(self.cfg.min_weight, 1e-300))) - torch.log(total.clamp(min=1e-300))
            cat.copy_(torch.where(m & reached, fresh.to(cat.dtype), cat))
        g = self.spn.gaussian
        if g.num_leaves:
            n, s1, s2 = gauss_sums
            ok = n >= 2
            mean = s1 / n.clamp(min=1)
            var = (s2 / n.clamp(min=1) - mean * mean).clamp(min=0)
            log_std = (0.5 * torch.log(var.clamp(min=1e-300))).clamp(min=MIN_LOG_STD)
            g.mean.copy_(torch.where(ok, mean.to(g.mean.dtype), g.mean))
            g.log_std.copy_(torch.where(ok, log_std.to(g.log_std.dtype), g.log_std))
