"""The reductions the dense (tensorized) layers share: a semiring's sum over the last axis and
the child a top-down pass follows.

Upward passes take a :class:`~spn_torch.semiring.Semiring`, as the compiled layers do:
``SUM_PRODUCT`` reduces with log-sum-exp, ``MAX_PRODUCT`` with max (MPE values, hard counts).
Sampling is not a semiring: it is the sum-product upward pass followed by a top-down pass whose
:func:`choose_last` draws a child (``sample=True``) instead of taking the best one.
"""

import torch
from torch import Tensor

from spn_torch.semiring import Semiring


def gumbel_like(s: Tensor) -> Tensor:
    """Standard Gumbel noise of the shape and dtype of ``s`` (uses torch's global generator)."""
    u = torch.rand_like(s).clamp(1e-30, 1.0 - 1e-7)
    return -torch.log(-torch.log(u))


def reduce_last(s: Tensor, semiring: Semiring) -> Tensor:
    """Reduce the last dimension of log-values ``s`` ``(..., n)`` to ``(...)`` in ``semiring``:
    ``torch.logsumexp`` (sum-product) or max with the gradient to the first maximal entry
    (max-product)."""
    if semiring == Semiring.MAX_PRODUCT:
        return s.max(dim=-1).values
    return torch.logsumexp(s, dim=-1)


def choose_last(s: Tensor, sample: bool) -> Tensor:
    """Index ``(...)`` int64 of the entry of ``s`` ``(..., n)`` a top-down pass follows: the first
    maximum (``sample=False``, MPE) or a draw with probability proportional to ``exp(s)``
    (``sample=True``, Gumbel-max)."""
    if sample:
        return (s + gumbel_like(s)).argmax(dim=-1)
    return s.argmax(dim=-1)
