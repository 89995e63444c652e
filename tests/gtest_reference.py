"""Reference G-tests for the tests: one pair at a time (numpy / scipy) and one dense block (torch).

They restate the statistic of :mod:`spn_torch.structure.independence` the slow, obvious way, so
the blocked, pruned oracle there can be checked against them (and them against scipy).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import special
from torch import Tensor


def _xlogx(t: Tensor) -> Tensor:
    return torch.special.xlogy(t, t)


def g_test(x: np.ndarray, y: np.ndarray) -> tuple[float, int, float]:
    """G statistic, degrees of freedom and p-value of one pair of integer columns ``(n,)``, ``(n,)``."""
    x = np.asarray(x, dtype=np.int64)
    y = np.asarray(y, dtype=np.int64)
    _, xi = np.unique(x, return_inverse=True)
    _, yi = np.unique(y, return_inverse=True)
    table = np.zeros((xi.max() + 1, yi.max() + 1))
    np.add.at(table, (xi, yi), 1.0)
    g, dof = g_statistic_table(table)
    p = 1.0 if dof == 0 else float(special.chdtrc(dof, g))
    return g, dof, p


def g_statistic_table(table: np.ndarray) -> tuple[float, int]:
    """G statistic and dof of one contingency table ``(ra, rb)`` (empty rows/columns ignored)."""
    t = np.asarray(table, dtype=np.float64)
    t = t[t.sum(1) > 0][:, t.sum(0) > 0]
    n = t.sum()
    ma, mb = t.sum(1), t.sum(0)
    g = 2.0 * (special.xlogy(t, t).sum() - special.xlogy(ma, ma).sum() - special.xlogy(mb, mb).sum()
               + special.xlogy(n, n))
    dof = (t.shape[0] - 1) * (t.shape[1] - 1)
    return float(max(g, 0.0)), int(dof)


def onehot(x: Tensor, k: int, dtype: torch.dtype = torch.float32) -> Tensor:
    """One-hot indicators ``(n, v) long -> (n, v, k)``."""
    out = torch.zeros(x.shape[0], x.shape[1], k, dtype=dtype)
    out.scatter_(2, x.unsqueeze(2), 1.0)
    return out


def pairwise_g(xa: Tensor, xb: Tensor, k: int, dtype: torch.dtype = torch.float64) -> tuple[Tensor, Tensor]:
    """G statistics and dofs of every pair between the columns of ``xa (n, va)`` and ``xb (n, vb)``.

    Returns ``(G (va, vb), dof (va, vb) long)``; values must lie in ``0..k-1``.
    """
    oa, ob = onehot(xa, k, dtype), onehot(xb, k, dtype)
    sa = _side(oa)
    sb = _side(ob)
    g = _g_block(oa, ob, sa[0], sb[0], float(xa.shape[0]))
    dof = (sa[1] - 1).unsqueeze(1) * (sb[1] - 1).unsqueeze(0)
    return g, dof


def _side(oh: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Per column of a one-hot block ``(n, v, k)``: ``sum m ln m``, values occurring, ``N*H`` (nats)."""
    m = oh.sum(0)
    n = float(oh.shape[0])
    smlm = _xlogx(m).sum(1)
    r = (m > 0).sum(1)
    return smlm, r, n * np.log(n) - smlm


def _g_block(oa: Tensor, ob: Tensor, sa: Tensor, sb: Tensor, n: float) -> Tensor:
    """G ``(va, vb)`` from one-hot blocks ``(n, va, k)``, ``(n, vb, k)`` and their ``sum m ln m``."""
    va, k = oa.shape[1], oa.shape[2]
    vb = ob.shape[1]
    joint = oa.reshape(oa.shape[0], va * k).T @ ob.reshape(ob.shape[0], vb * k)
    sxy = _xlogx(joint).view(va, k, vb, k).sum((1, 3))
    g = 2.0 * (sxy - sa.unsqueeze(1) - sb.unsqueeze(0) + n * np.log(n))
    return g.clamp_min_(0.0)
