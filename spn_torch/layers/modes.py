"""Evaluation modes of the dense (tensorized) layers and the one reduction they share.

``SUM`` is the ordinary sum-product pass (log-sum-exp), ``MAX`` the max-product pass (MPE),
``SAMPLE`` the sum-product pass whose reduction also draws one child per sum node with
probability proportional to ``w_j S_j`` (Gumbel-max): the value stays the log-sum-exp, and the
gradient flows to the drawn child only, so autograd of the root marks one sampled induced tree.
"""

from enum import Enum

import torch
from torch import Tensor


class Mode(Enum):
    """Which pass a dense layer computes (a TorchScript-compatible enum)."""

    SUM = 0
    MAX = 1
    SAMPLE = 2


SUM = Mode.SUM
MAX = Mode.MAX
SAMPLE = Mode.SAMPLE


def gumbel_like(s: Tensor) -> Tensor:
    """Standard Gumbel noise of the shape and dtype of ``s`` (uses torch's global generator)."""
    u = torch.rand_like(s).clamp(1e-30, 1.0 - 1e-7)
    return -torch.log(-torch.log(u))


def reduce_last(s: Tensor, mode: Mode) -> Tensor:
    """Reduce the last dimension of log-values ``s`` ``(..., n)`` to ``(...)`` in ``mode``.

    ``SUM``: logsumexp; ``MAX``: max (gradient to the first maximal entry); ``SAMPLE``: the
    logsumexp value with the gradient of the Gumbel-drawn entry.
    """
    if mode == Mode.MAX:
        return s.max(dim=-1).values
    lse = torch.logsumexp(s, dim=-1)
    if mode == Mode.SAMPLE:
        idx = (s.detach() + gumbel_like(s)).argmax(dim=-1, keepdim=True)
        picked = s.gather(-1, idx).squeeze(-1)
        return lse.detach() + (picked - picked.detach())
    return lse


def choose_last(s: Tensor, mode: Mode) -> Tensor:
    """Index ``(...)`` int64 of the entry of ``s`` ``(..., n)`` a top-down pass follows:
    the first maximum (``MAX``) or a draw proportional to ``exp(s)`` (``SAMPLE``)."""
    if mode == Mode.SAMPLE:
        return (s + gumbel_like(s)).argmax(dim=-1)
    return s.argmax(dim=-1)
