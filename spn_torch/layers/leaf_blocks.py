"""Products of categorical leaves evaluated straight from the input codes: one ``embedding_bag``.

In a LearnSPN network most edges join pixel leaves into fully factorized products ("blocks"),
and the children of one sum are often blocks over the same scope. Blocks are grouped by scope;
group ``g`` with variables ``V_g`` and ``k_g`` blocks gets table rows ``(v, value)`` for every
``v`` in ``V_g`` and every value ``0 .. K + 1`` (``K`` real values, then the missing value under
sum-product and max-product, as in :class:`~spn_torch.layers.CategoricalLeafLayer`), each row
holding the ``k_g`` blocks' leaf log-values (padded to the widest group). A frame is then one
bag per group: ``embedding_bag`` sums the rows picked by the frame's codes, so every block
value comes out without writing the leaf values anywhere, which keeps batches in cache.

``embedding_bag`` adds a bag's rows one after the other, so a bag of thousands of float32 rows
would lose precision; bags are therefore cut into chunks of at most :data:`CHUNK` rows, and the
chunk sums are added per group by ``torch.sum`` (when every group has the same number of
chunks) or in float64 (a 3,600-leaf float32 product stays within 1e-6 relative error).

The table is derived from the leaf layer's ``log_probs`` by :meth:`LeafBlocks.refresh`; the
owning :class:`~spn_torch.layers.CategoricalLeafLayer` keeps it current.
"""

from __future__ import annotations

from typing import List

import numpy as np
import torch
from torch import Tensor, nn

CHUNK: int = 8  # rows per embedding_bag bag


class LeafBlocks(nn.Module):
    """Block values of products whose children are all categorical leaves.

    Args:
        block_leaves: per block (in the order of the product layer's nodes), its leaf indices.
        leaf_var: ``(num_leaves,)`` variable of every leaf of the owning leaf layer.
        max_categories: ``K`` of the leaf table.
        dtype: float dtype of the table.
    """

    def __init__(self, block_leaves: List[List[int]], leaf_var: np.ndarray, max_categories: int, dtype: torch.dtype) -> None:
        super().__init__()
        self.kind: str = "leaf_blocks"
        self.num_blocks: int = len(block_leaves)
        self.stride: int = max_categories + 2
        groups: dict[tuple, list[int]] = {}
        for b, leaves in enumerate(block_leaves):
            groups.setdefault(tuple(sorted(int(leaf_var[leaf]) for leaf in leaves)), []).append(b)
        width = max((len(bs) for bs in groups.values()), default=1)
        bag_var: List[int] = []
        offsets: List[int] = []
        chunk_group: List[int] = []
        row_leaf: List[List[int]] = []
        block_slot = np.zeros(self.num_blocks, dtype=np.int64)
        for g, (scope, blocks) in enumerate(groups.items()):
            for start in range(0, len(scope), CHUNK):
                offsets.append(len(bag_var) + start)
                chunk_group.append(g)
            by_var = [{int(leaf_var[leaf]): leaf for leaf in block_leaves[b]} for b in blocks]
            for v in scope:
                bag_var.append(v)
                row_leaf.append([m[v] for m in by_var] + [-1] * (width - len(blocks)))
            block_slot[blocks] = g * width + np.arange(len(blocks))
        self.num_groups: int = len(groups)
        self.num_chunks: int = len(offsets)
        self.uniform_chunks: bool = self.num_chunks == self.num_groups * (self.num_chunks // max(self.num_groups, 1)) and all(
            -(-len(scope) // CHUNK) == self.num_chunks // max(self.num_groups, 1) for scope in groups)
        self.width: int = width
        self.bag_length: int = len(bag_var)
        self.bag_in_order: bool = bag_var == list(range(len(bag_var)))  # read a prefix of the codes
        self.identity_slots: bool = bool((block_slot == np.arange(self.num_blocks)).all() and
                                         self.num_groups * width == self.num_blocks)
        self.register_buffer("bag_var", torch.tensor(bag_var, dtype=torch.long))
        self.register_buffer("bag_base", torch.arange(len(bag_var), dtype=torch.long) * self.stride)
        self.register_buffer("offsets", torch.tensor(offsets, dtype=torch.long))
        self.register_buffer("chunk_group", torch.tensor(chunk_group, dtype=torch.long))
        self.register_buffer("row_leaf", torch.tensor(row_leaf, dtype=torch.long).view(-1, width))
        self.register_buffer("block_slot", torch.from_numpy(block_slot))
        self.register_buffer("table", torch.zeros(len(bag_var) * self.stride, width, dtype=dtype))

    def refresh(self, extended: Tensor) -> None:
        """Rebuild the table from the leaf layer's ``(num_leaves, K + 2)`` extended log-probabilities (call without grad)."""
        if self.bag_length == 0:
            return
        leaf = self.row_leaf.clamp(min=0)
        vals = extended.index_select(0, leaf.reshape(-1)).view(self.bag_length, self.width, self.stride)
        vals = torch.where((self.row_leaf >= 0).unsqueeze(2), vals, torch.zeros_like(vals))
        self.table.copy_(vals.permute(0, 2, 1).reshape(self.bag_length * self.stride, self.width))

    def forward(self, codes: Tensor) -> Tensor:
        """Block log-values ``(num_blocks, batch)`` (node-major) from codes ``(batch, num_vars)``.

        ``codes`` are the leaf-table codes (value, or ``K`` / ``K + 1`` for a missing variable).
        """
        batch = codes.shape[0]
        if self.bag_in_order:
            picked = codes.narrow(1, 0, self.bag_length)
        elif batch == 1:
            picked = codes.view(-1).index_select(0, self.bag_var).unsqueeze(0)
        else:
            picked = codes.index_select(1, self.bag_var)
        idx = (picked + self.bag_base).view(-1)
        if batch == 1:
            starts = self.offsets
        else:
            starts = ((torch.arange(batch, device=codes.device) * self.bag_length).unsqueeze(1) + self.offsets).view(-1)
        out, _, _, _ = torch.embedding_bag(self.table, idx, starts, False, 0, False, None, False)
        if self.num_chunks > self.num_groups:
            if self.uniform_chunks:
                out = out.view(batch, self.num_groups, self.num_chunks // self.num_groups, self.width).sum(2)
            else:
                parts = out.view(batch, self.num_chunks, self.width).double()
                total = parts.new_zeros(batch, self.num_groups, self.width).index_add_(1, self.chunk_group, parts)
                out = total.to(self.table.dtype)
        out = out.reshape(batch, self.num_groups * self.width)
        if not self.identity_slots:
            out = out.index_select(1, self.block_slot)
        return out.t()
