"""Blocked pairwise G-tests of independence and the connected components of the dependency graph.

For variables ``a`` and ``b`` over ``N`` instances with joint counts ``O_ab`` and marginals
``m_a``, ``m_b``::

    G = 2 * sum O ln(O N / (m_a m_b)) = 2 * (sum O ln O - sum m_a ln m_a - sum m_b ln m_b + N ln N)

with ``dof = (r_a - 1)(r_b - 1)``, ``r`` the number of values that occur in the instances at
hand. The pair is dependent when the chi-square survival function of ``G`` at ``dof`` is below
the p-value threshold; ``dof = 0`` (a constant column) means independent. The joint counts of a
block of pairs come from one matmul of one-hot indicator matrices,
``onehot(X_A)^T @ onehot(X_B)`` of shape ``(|A| K, |B| K)``, blocked so at most ``block`` cells
exist at once. Since ``G <= 2 N min(H_a, H_b)`` (mutual information is at most either entropy),
pairs whose bound cannot reach the critical value are declared independent without counting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy import stats
from torch import Tensor


def _xlogx(t: Tensor) -> Tensor:
    return torch.special.xlogy(t, t)


def chi2_critical(pvalue: float, max_dof: int) -> np.ndarray:
    """Critical G values ``(max_dof + 1,)``: dependent iff ``G > crit[dof]``; ``crit[0] = inf``."""
    crit = np.full(max_dof + 1, np.inf)
    if max_dof >= 1:
        crit[1:] = stats.chi2.isf(pvalue, np.arange(1, max_dof + 1))
    return crit


@dataclass
class GTestCounter:
    """Work done by the independence tests: pairs counted, pairs skipped by the entropy bound, blocks."""

    pairs_tested: int = 0
    pairs_pruned: int = 0
    blocks: int = 0


class DependencyOracle:
    """Blocked G-tests among the columns of one instance subset.

    Each variable's values are first renumbered to the ranks of the values that occur, and the
    one-hot matrix keeps only those: ``(n, R)`` with ``R = sum_v r_v``. A block of pairs is one
    matmul ``onehot_A^T @ onehot_B`` of shape ``(R_A, R_B)``, then ``x ln x`` of every cell
    summed per variable pair with two ``index_add``; a pair costs ``n * r_a * r_b``, not
    ``n * k**2`` (on small instance subsets most pixels take 2-3 of the 16 levels).

    Args:
        x: ``(n, v)`` long values in ``0..k-1`` (the instances and scope of one node).
        k: category bound (largest category count in the scope).
        critical: ``(max_dof + 1,)`` critical values from :func:`chi2_critical`.
        block: maximal number of contingency cells computed at once.
        dtype: float type of the counts (float32 is exact for counts below 2**24).
        counter: accumulates the work done.
    """

    def __init__(self, x: Tensor, k: int, critical: Tensor, block: int, dtype: torch.dtype,
                 counter: GTestCounter) -> None:
        n, v = x.shape
        self.n = float(n)
        self.v = v
        codes = x + torch.arange(v).unsqueeze(0) * k
        counts = torch.bincount(codes.flatten(), minlength=v * k).view(v, k)
        occurs = counts > 0
        rank = torch.cumsum(occurs.long(), 1) - 1
        self.r = occurs.sum(1)
        self.rmax = int(self.r.max())
        self.start = torch.cumsum(self.r, 0) - self.r
        self.col_var = torch.repeat_interleave(torch.arange(v), self.r)
        self.r_mean = float(self.r.sum()) / v
        local = torch.gather(rank, 1, x.T.contiguous()).T
        self.oh = torch.zeros(n, int(self.r.sum()), dtype=dtype)
        self.oh.scatter_(1, local + self.start.unsqueeze(0), 1.0)
        self.smlm = _xlogx(counts.to(dtype)).sum(1)
        self.ent = self.n * np.log(self.n) - self.smlm
        self.critical = critical.to(dtype)
        self.block = block
        self.counter = counter

    def _columns(self, var: Tensor) -> tuple[Tensor, Tensor]:
        """One-hot columns of the variables ``var`` and, per column, its position in ``var``."""
        r = self.r[var]
        seg = torch.repeat_interleave(torch.arange(var.numel()), r)
        offset = torch.arange(seg.numel()) - torch.repeat_interleave(torch.cumsum(r, 0) - r, r)
        return torch.repeat_interleave(self.start[var], r) + offset, seg

    def g(self, a: Tensor, b: Tensor | None) -> Tensor:
        """G statistics ``(len(a), len(b))`` of all pairs between variables ``a`` and ``b`` (None: all)."""
        cols_a, seg_a = self._columns(a)
        if b is None:
            ob, seg_b, nb = self.oh, self.col_var, self.v
        else:
            cols_b, seg_b = self._columns(b)
            ob, nb = self.oh[:, cols_b], b.numel()
        cells = self.oh[:, cols_a].T @ ob
        cells = cells.clamp_min(1.0).log_().mul_(cells)  # x ln x in place (0 ln 0 = 0)
        per_a = torch.zeros(a.numel(), cells.shape[1], dtype=cells.dtype).index_add_(0, seg_a, cells)
        sxy = torch.zeros(nb, a.numel(), dtype=cells.dtype).index_add_(0, seg_b, per_a.T.contiguous()).T
        sb = self.smlm if b is None else self.smlm[b]
        g = 2.0 * (sxy - self.smlm[a].unsqueeze(1) - sb.unsqueeze(0) + self.n * np.log(self.n))
        return g.clamp_min_(0.0)

    def dependent(self, a: Tensor, b: Tensor) -> Tensor:
        """Bool ``(len(a), len(b))``: pair ``(a[i], b[j])`` fails the independence test."""
        dof = (self.r[a] - 1).unsqueeze(1) * (self.r[b] - 1).unsqueeze(0)
        crit = self.critical[dof.clamp_max(self.critical.shape[0] - 1)]
        bound = 2.0 * torch.minimum(self.ent[a].unsqueeze(1), self.ent[b].unsqueeze(0))
        cand = (bound > crit) & (dof > 0)
        keep = cand.any(0)
        nkeep = int(keep.sum())
        self.counter.pairs_pruned += int(a.numel() * (b.numel() - nkeep))
        out = torch.zeros(a.numel(), b.numel(), dtype=torch.bool)
        if nkeep == 0:
            return out
        if 2 * nkeep > self.v:  # most columns: multiply by the whole block, no gather copy
            g = self.g(a, None)[:, b[keep]]
        else:
            g = self.g(a, b[keep])
        self.counter.pairs_tested += int(a.numel() * nkeep)
        self.counter.blocks += 1
        out[:, keep] = (g > crit[:, keep]) & cand[:, keep]
        return out

    def chunk_size(self, rest: int) -> int:
        """How many variables to test at once against ``rest`` others within the cell budget."""
        return max(1, int(self.block // max(1.0, rest * self.r_mean * self.r_mean)))


def connected_components(x: Tensor, k: int, critical: Tensor, block: int = 1 << 24,
                         dtype: torch.dtype = torch.float32, counter: GTestCounter | None = None) -> list[Tensor]:
    """Connected components of the pairwise dependency graph of the columns of ``x (n, v)``.

    Grows one component at a time: frontier variables are tested, a block at a time, only
    against variables not yet assigned to any component, so no pair already known to be
    connected is tested. A new component starts from a batch of unassigned seeds tested
    together against all unassigned variables: seeds with no dependency are singleton
    components at once (the common case on small instance subsets, which would otherwise cost
    one thin matmul per seed); the first seed with a dependency grows the next component, and
    the batch size adapts to how many seeds turned out isolated. Returns the sorted column
    indices of each component.
    """
    counter = counter if counter is not None else GTestCounter()
    v = x.shape[1]
    if v == 1:
        return [torch.zeros(1, dtype=torch.long)]
    oracle = DependencyOracle(x, k, critical, block, dtype, counter)
    unassigned = torch.ones(v, dtype=torch.bool)
    comps: list[Tensor] = []
    batch = 1
    while bool(unassigned.any()):
        rest = torch.nonzero(unassigned).flatten()
        rest = rest[torch.argsort(oracle.ent[rest], descending=True)]  # seeds: highest entropy first
        seeds = rest[: max(1, min(batch, oracle.chunk_size(rest.numel())))]
        dep = oracle.dependent(seeds, rest)
        dep[torch.arange(seeds.numel()), torch.arange(seeds.numel())] = False
        # a seed depending on an earlier seed of the batch is not isolated either
        isolated = ~dep.any(1) & ~dep[:, : seeds.numel()].any(0)
        for s in seeds[isolated].tolist():
            comps.append(torch.tensor([s]))
        unassigned[seeds[isolated]] = False
        batch = min(2 * batch, 1 << 12) if bool(isolated.all()) else max(1, batch // 4)
        if bool(isolated.all()):
            continue
        first = int(torch.nonzero(~isolated)[0])
        seed = seeds[first]
        found = rest[dep[first]]
        # expand high-entropy variables first: they have the most power to reveal dependencies
        found = found[torch.argsort(oracle.ent[found], descending=True)]
        unassigned[seed] = False
        unassigned[found] = False
        members = [seed.view(1), found]
        frontier = found
        while frontier.numel() > 0:
            rest = torch.nonzero(unassigned).flatten()
            if rest.numel() == 0:
                break
            take = oracle.chunk_size(rest.numel())
            chunk, frontier = frontier[:take], frontier[take:]
            new = rest[oracle.dependent(chunk, rest).any(0)]
            if new.numel():
                unassigned[new] = False
                members.append(new)
                frontier = torch.cat([frontier, new[torch.argsort(oracle.ent[new], descending=True)]])
        comps.append(torch.sort(torch.cat(members)).values)
    comps.sort(key=lambda c: int(c[0]))
    return comps
