"""A layer of product nodes: gather the children's log-values, add them per node.

Nodes are sorted by fan-in and cut into *buckets*; a bucket pads its nodes to its widest
fan-in, so it is one row gather and one dense ``sum`` over a ``(width, nodes, batch)`` view.
Padding slots read buffer column 0, which always holds log 1 = 0. :func:`plan_buckets`
chooses the cuts that minimize padded slots plus a fixed cost per bucket (a bucket costs a few
dispatched ops), so a layer of equal fan-ins is one bucket and a layer of fan-ins 2 .. 3,600
gets a handful. The compiler orders a layer's nodes by fan-in, so bucket outputs are
consecutive rows of the layer's block. The product is the same in both semirings.
"""

from __future__ import annotations

from typing import List, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from spn_torch.layers.columns import add_rows_, gather_blocks
from spn_torch.semiring import Semiring

BUCKET_COST: int = 2048  # fixed cost of one bucket, in padded child slots


def plan_buckets(fan_in: np.ndarray, bucket_cost: int = BUCKET_COST) -> List[Tuple[int, int]]:
    """Cut nodes sorted by ``fan_in`` (ascending) into buckets ``[(num_nodes, width), ...]``.

    Minimizes ``sum over buckets (num_nodes * width + bucket_cost)`` by dynamic programming
    over the distinct fan-ins.
    """
    fan_in = np.asarray(fan_in, dtype=np.int64)
    assert (np.diff(fan_in) >= 0).all(), "fan-ins must be sorted"
    if fan_in.size == 0:
        return []
    widths, counts = np.unique(fan_in, return_counts=True)
    before = np.concatenate([[0], np.cumsum(counts)])  # nodes with a smaller fan-in
    m = len(widths)
    best = np.zeros(m + 1)
    cut = np.zeros(m + 1, dtype=np.int64)
    for j in range(1, m + 1):  # bucket = distinct widths [i, j), padded to widths[j - 1]
        cost = best[:j] + (before[j] - before[:j]) * widths[j - 1] + bucket_cost
        i = int(np.argmin(cost))
        best[j], cut[j] = cost[i], i
    out: List[Tuple[int, int]] = []
    j = m
    while j > 0:
        i = int(cut[j])
        out.append((int(before[j] - before[i]), int(widths[j - 1])))
        j = i
    return out[::-1]


class ProductLayer(nn.Module):
    """``num_nodes`` product nodes in fan-in buckets, over a node-major buffer.

    Args:
        children: per node (in column order), the buffer rows of its children. Nodes must be
            sorted by fan-in.
        offset: first buffer row of this layer's outputs.
        bucket_cost: see :func:`plan_buckets`.
    """

    def __init__(self, children: List[List[int]], offset: int, bucket_cost: int = BUCKET_COST) -> None:
        super().__init__()
        fan = np.array([len(c) for c in children], dtype=np.int64)
        assert (np.diff(fan) >= 0).all(), "product nodes must be sorted by fan-in"
        assert fan.size > 0 and fan.min() > 0, "a product node needs children"
        assert max(max(c) for c in children) < offset, "a product child must come before the layer"
        self.kind: str = "product"
        self.num_nodes: int = len(children)
        self.num_edges: int = int(fan.sum())
        self.offset: int = int(offset)
        flat: List[int] = []
        sizes: List[int] = []
        widths: List[int] = []
        node = 0
        for n, w in plan_buckets(fan, bucket_cost):
            block = np.zeros((w, n), dtype=np.int64)  # width-major: slot s of every node, then s + 1
            for i, c in enumerate(children[node : node + n]):
                block[: len(c), i] = c
            flat.extend(block.reshape(-1).tolist())
            sizes.append(n)
            widths.append(w)
            node += n
        self.bucket_sizes: List[int] = sizes
        self.bucket_widths: List[int] = widths
        self.register_buffer("flat_child", torch.tensor(flat, dtype=torch.long))
        self.register_buffer("fan_in", torch.from_numpy(fan))

    def forward(self, values: Tensor, semiring: Semiring) -> Tensor:
        """``(num_columns, batch) -> (num_nodes, batch)``: sum of the children's log-values."""
        out = values.new_empty(self.num_nodes, values.shape[1])
        self._compute(values, out, 0)
        return out

    def write(self, buf: Tensor, semiring: Semiring) -> None:
        """Compute the layer from ``buf`` and store it in ``buf[offset : offset + num_nodes]``."""
        self._compute(buf, buf, self.offset)

    def _compute(self, values: Tensor, out: Tensor, row: int) -> None:
        start = 0
        for n, w in zip(self.bucket_sizes, self.bucket_widths):
            idx = self.flat_child.narrow(0, start, n * w)
            out.narrow(0, row, n).copy_(gather_blocks(values, idx, w, n).sum(0))
            start += n * w
            row += n

    def backtrack(self, values: Tensor, active: Tensor, noise: bool) -> Tuple[Tensor, Tensor]:
        """Top-down pass: every child of an active product becomes active.

        Args:
            values: ``(num_columns, batch)`` upward log-values (unused by products).
            active: ``(num_columns, batch)`` 0/1 membership in the induced trees so far.
        Returns:
            ``active`` updated in place (padding lands on column 0, which is no node), and an
            empty tensor (products have no edge choices).
        """
        batch = active.shape[1]
        start = 0
        row = self.offset
        for n, w in zip(self.bucket_sizes, self.bucket_widths):
            idx = self.flat_child.narrow(0, start, n * w)
            share = active.narrow(0, row, n).unsqueeze(0).expand(w, n, batch).reshape(w * n, batch)
            add_rows_(active, idx, share)
            start += n * w
            row += n
        return active, active.new_zeros(0)

    def edges(self) -> Tuple[Tensor, Tensor]:
        """The real edges as ``(child row (E,), local parent index (E,))``, padding dropped."""
        child, parent = [], []
        start = node = 0
        for n, w in zip(self.bucket_sizes, self.bucket_widths):
            block = self.flat_child[start : start + n * w].view(w, n)
            slot = torch.arange(w).unsqueeze(1).expand(w, n)
            local = torch.arange(node, node + n).unsqueeze(0).expand(w, n)
            real = slot < self.fan_in[node : node + n].unsqueeze(0)
            child.append(block[real])
            parent.append(local[real])
            start += n * w
            node += n
        return torch.cat(child), torch.cat(parent)
