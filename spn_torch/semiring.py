"""The two semirings every layer evaluates in: :class:`Semiring`, an ``IntEnum`` TorchScript knows.

A layer's ``forward(values, semiring)`` takes one of

* ``Semiring.SUM_PRODUCT`` (0): log-sum-exp at sum nodes, sum of log-values at product nodes; a
  missing variable's leaf gives log 1 = 0 (it is summed out). Probabilities, marginals, sampling.
* ``Semiring.MAX_PRODUCT`` (1): max at sum nodes, products unchanged; a missing variable's leaf gives
  its largest log-probability. MPE (Viterbi) values and hard edge counts.

TorchScript compiles enum arguments, defaults and comparisons (a scripted ``policy.pt`` stores
the enum's definition, so it loads without this package), ``torch.export`` resolves them while
tracing, and in eager Python an ``IntEnum`` also compares equal to 0 / 1. Scripted methods must
be called with the enum (``spn.values(x, None, Semiring.MAX_PRODUCT)``), not a bare int.
:data:`SUM_PRODUCT` / :data:`MAX_PRODUCT` are module-level aliases for Python callers; code that
is scripted spells ``Semiring.SUM_PRODUCT`` (TorchScript does not resolve global aliases).

A layer selects its reduction with one ``if``; :func:`semiring_sum` is that reduction for any
tensor, so other layer families (dense region / patch layers) adopt the semiring by calling it
for their sum nodes and :func:`missing_fill` for the leaves of missing variables.
"""

from __future__ import annotations

from enum import IntEnum

import torch
from torch import Tensor


class Semiring(IntEnum):
    """Which (+, x) the layers compute in log space (see the module docstring)."""

    SUM_PRODUCT = 0
    MAX_PRODUCT = 1



SUM_PRODUCT = Semiring.SUM_PRODUCT
MAX_PRODUCT = Semiring.MAX_PRODUCT


def as_semiring(value: object) -> Semiring:
    """``value`` as a :class:`Semiring` (from the enum, 0 or 1); ``ValueError`` names the bad value.

    Bools are refused: the old ``use_max`` flags must not pass silently for a semiring.
    """
    if isinstance(value, Semiring):
        return value
    if isinstance(value, int) and not isinstance(value, bool) and value in (0, 1):
        return Semiring(value)
    raise ValueError(f"semiring must be Semiring.SUM_PRODUCT or Semiring.MAX_PRODUCT, got {value!r}")


def require_semiring(value: object, where: str) -> Semiring:
    """``value`` itself when it is a :class:`Semiring`; else ``ValueError`` naming ``where`` and the value.

    Stricter than :func:`as_semiring`: bare ints are refused too, as scripted methods refuse
    them, so eager and scripted callers see the same interface. Entry points of the dense
    (tensorized) network call it, where an old ``use_max`` bool would otherwise pass as 0 / 1.
    """
    if isinstance(value, Semiring):
        return value
    hint = " (a bool: pass Semiring.MAX_PRODUCT for the old use_max=True)" if isinstance(value, bool) else ""
    raise ValueError(f"{where}: semiring must be Semiring.SUM_PRODUCT or Semiring.MAX_PRODUCT, got {value!r}{hint}")


def semiring_sum(scores: Tensor, dim: int, semiring: Semiring) -> Tensor:
    """The semiring's sum of log-values over ``dim``: log-sum-exp (sum-product) or ``amax`` (max-product).

    Up to four terms are folded with ``torch.logaddexp`` (one kernel per term, cheaper than a
    reduction on small layers); more terms subtract the (detached) maximum first. Both give the
    exact softmax gradient. All entries must be finite (the engine uses ``LOG_ZERO`` /
    ``LOG_PAD`` instead of ``-inf``).
    """
    if semiring == Semiring.MAX_PRODUCT:
        return scores.amax(dim)
    if scores.shape[dim] <= 4:
        terms = scores.unbind(dim)
        out = terms[0]
        for t in terms[1:]:
            out = torch.logaddexp(out, t)
        return out
    top = scores.amax(dim, keepdim=True).detach()
    return (scores - top).exp().sum(dim).log() + top.squeeze(dim)


def missing_fill(log_probs: Tensor, semiring: Semiring) -> Tensor:
    """Log-value of a leaf whose variable is missing: 0 (summed out) or the leaf's best log-probability.

    ``log_probs``: ``(num_leaves, num_categories)``; returns ``(num_leaves,)``.
    """
    if semiring == Semiring.MAX_PRODUCT:
        return log_probs.amax(dim=1)
    return torch.zeros(log_probs.shape[0], dtype=log_probs.dtype, device=log_probs.device)
