"""Extended Baum-Welch (EBW) re-estimation of categorical distributions from hard counts.

The discriminative (MMI / conditional) counterpart of an EM M-step. With ``num`` the counts of
the MPE trees with the label observed and ``den`` those with the label unobserved (the trees of
the class the network currently picks), every distribution ``p`` becomes

    p_new(k) = (num(k) - den(k) + D p(k)) / (sum_k (num(k) - den(k)) + D)

with ``D = max(2 * D_min, E * max(sum_k num(k), sum_k den(k)))``, ``D_min`` the smallest
constant that keeps every ``p_new(k) >= 0`` (``max_k (den(k) - num(k)) / p(k)``). So every
updated distribution stays normalized and strictly positive (an entry can at most halve in one
update), and ``E`` bounds the step: a distribution that only the true-class trees use moves
the share ``1 / (1 + E)`` of the way to its counts. A row the network already classifies right
uses the same tree in both passes and contributes nothing; a misclassified row moves mass from
the predicted class's tree to the true class's tree (a perceptron-like, hard MMI step).
"""

from __future__ import annotations

import torch
from torch import Tensor


def ebw_update(log_p: Tensor, num: Tensor, den: Tensor, axis: int, e: float, floor: float = 1e-30) -> Tensor:
    """EBW-updated log-probabilities, the shape of ``log_p``, normalized along ``axis``.

    Args:
        log_p: normalized log-probabilities (any shape; each slice along ``axis`` is one distribution).
        num: numerator counts, the shape of ``log_p`` (label observed).
        den: denominator counts, the shape of ``log_p`` (label unobserved).
        axis: the axis the distributions are normalized over.
        e: the EBW constant E > 0 (larger: smaller steps).
        floor: every updated probability is at least this before the final renormalization.

    Computed in float64 (a probability that underflows in float32 would make ``D_min`` infinite).
    """
    assert num.shape == log_p.shape and den.shape == log_p.shape, "counts must have the parameter's shape"
    assert e > 0, "the EBW constant E must be > 0"
    p = log_p.double().exp().clamp_min(1e-300)
    num, den = num.double(), den.double()
    diff = num - den
    d_min = (-diff / p).amax(dim=axis, keepdim=True).clamp_min(0.0)
    occupancy = torch.maximum(num.sum(dim=axis, keepdim=True), den.sum(dim=axis, keepdim=True))
    d = torch.maximum(2.0 * d_min, e * occupancy)
    unreached = d <= 0  # no tree used this distribution: it keeps its values
    d = torch.where(unreached, torch.ones_like(d), d)
    fresh = (diff + d * p) / (diff.sum(dim=axis, keepdim=True) + d)
    fresh = torch.where(unreached, p, fresh)
    fresh = fresh.clamp_min(floor)
    fresh = fresh / fresh.sum(dim=axis, keepdim=True)
    return torch.log(fresh).to(log_p.dtype)
