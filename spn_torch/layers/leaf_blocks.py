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

from spn_torch.layers.columns import gather_blocks

CHUNK: int = 8  # rows per embedding_bag bag


def width_classes(block_leaves: List[List[int]], leaf_var: np.ndarray) -> List[List[List[int]]]:
    """Blocks grouped by scope, the groups split into width classes (sizes in (w/2, w], w a power of two).

    Returns per class its groups, each a list of block indices (into ``block_leaves``) sharing
    one scope; a class becomes one :class:`LeafBlocks` table, so narrow groups do not pay for
    the width of the widest.
    """
    groups: dict[tuple, List[int]] = {}
    for b, leaves in enumerate(block_leaves):
        groups.setdefault(tuple(sorted(int(leaf_var[leaf]) for leaf in leaves)), []).append(b)
    classes: dict[int, List[List[int]]] = {}
    for members in groups.values():
        classes.setdefault(1 << (len(members) - 1).bit_length(), []).append(members)
    return [classes[w] for w in sorted(classes)]


def table_rows(extended: Tensor, row_leaf: Tensor, stride: int) -> Tensor:
    """``(rows * stride, width)`` lookup table: row ``(r, code)`` holds, for each of the ``width``
    slots of row ``r``, the ``code`` entry of leaf ``row_leaf[r, slot]`` in ``extended``
    ``(num_leaves, stride)`` (0 = log 1 where ``row_leaf`` is -1, an empty slot)."""
    rows, width = row_leaf.shape
    vals = extended.index_select(0, row_leaf.clamp(min=0).reshape(-1)).view(rows, width, stride)
    vals = torch.where((row_leaf >= 0).unsqueeze(2), vals, torch.zeros_like(vals))
    return vals.permute(0, 2, 1).reshape(rows * stride, width)


class LeafBlocks(nn.Module):
    """Values of products whose children are all categorical leaves, for groups of blocks with shared scopes.

    Args:
        groups: lists of block indices, the blocks of one list sharing one scope.
        block_leaves: per block, its leaf indices (indexed by the block indices of ``groups``).
        rows: per block, the buffer row its value goes to.
        leaf_var: ``(num_leaves,)`` variable of every leaf of the owning leaf layer.
        max_categories: ``K`` of the leaf table.
        dtype: float dtype of the table.
    """

    def __init__(self, groups: List[List[int]], block_leaves: List[List[int]], rows: np.ndarray, leaf_var: np.ndarray,
                 max_categories: int, dtype: torch.dtype) -> None:
        super().__init__()
        self.kind: str = "leaf_blocks"
        self.stride: int = max_categories + 2
        width = max((len(g) for g in groups), default=1)
        bag_var: List[int] = []
        offsets: List[int] = []
        chunk_group: List[int] = []
        row_leaf: List[List[int]] = []
        target: List[int] = []
        slot: List[int] = []
        for g, blocks in enumerate(groups):
            scope = sorted(int(leaf_var[leaf]) for leaf in block_leaves[blocks[0]])
            for start in range(0, len(scope), CHUNK):
                offsets.append(len(bag_var) + start)
                chunk_group.append(g)
            by_var = [{int(leaf_var[leaf]): leaf for leaf in block_leaves[b]} for b in blocks]
            for v in scope:
                bag_var.append(v)
                row_leaf.append([m[v] for m in by_var] + [-1] * (width - len(blocks)))
            target.extend(int(rows[b]) for b in blocks)
            slot.extend(g * width + j for j in range(len(blocks)))
        self.num_blocks: int = len(target)
        self.num_groups: int = len(groups)
        self.num_chunks: int = len(offsets)
        per = self.num_chunks // max(self.num_groups, 1)
        self.uniform_chunks: bool = all(-(-len(block_leaves[g[0]]) // CHUNK) == per for g in groups)
        self.width: int = width
        self.bag_length: int = len(bag_var)
        self.bag_in_order: bool = bag_var == list(range(len(bag_var)))  # read a prefix of the codes
        self.identity_slots: bool = slot == list(range(self.num_groups * width))
        self.first_row: int = target[0] if target else 0
        self.rows_in_order: bool = target == list(range(self.first_row, self.first_row + len(target)))
        self.register_buffer("bag_var", torch.tensor(bag_var, dtype=torch.long))
        self.register_buffer("bag_base", torch.arange(len(bag_var), dtype=torch.long) * self.stride)
        self.register_buffer("offsets", torch.tensor(offsets, dtype=torch.long))
        self.register_buffer("chunk_group", torch.tensor(chunk_group, dtype=torch.long))
        self.register_buffer("row_leaf", torch.tensor(row_leaf, dtype=torch.long).view(-1, width))
        self.register_buffer("slot", torch.tensor(slot, dtype=torch.long))
        self.register_buffer("target", torch.tensor(target, dtype=torch.long))
        self.register_buffer("table", torch.zeros(len(bag_var) * self.stride, width, dtype=dtype))

    def refresh(self, extended: Tensor) -> None:
        """Rebuild the table from the leaf layer's ``(num_leaves, K + 2)`` extended log-probabilities (call without grad)."""
        if self.bag_length == 0:
            return
        self.table.copy_(table_rows(extended, self.row_leaf, self.stride))

    def write(self, buf: Tensor, codes: Tensor, zeroed: bool = False) -> None:
        """Write the block values into their rows of the node-major ``buf`` (codes ``(batch, num_vars)``;
        ``zeroed``: those rows already hold 0, unused here)."""
        if self.rows_in_order:
            buf.narrow(0, self.first_row, self.num_blocks).copy_(self.forward(codes))
        else:
            buf.index_copy_(0, self.target, self.forward(codes))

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
            else:  # chunk sums added per group in float64, chunks outermost (fast index_add rows)
                parts = out.view(batch, self.num_chunks, self.width).transpose(0, 1).reshape(self.num_chunks, batch * self.width)
                total = torch.zeros(self.num_groups, batch * self.width, dtype=torch.float64, device=out.device)
                total.index_add_(0, self.chunk_group, parts.double())
                out = total.to(self.table.dtype).view(self.num_groups, batch, self.width).transpose(0, 1)
        out = out.reshape(batch, self.num_groups * self.width)
        if not self.identity_slots:
            out = out.index_select(1, self.slot)
        return out.t()


class RowBlocks(nn.Module):
    """The same block values for narrow groups (scopes shared by few blocks), via per-variable rows.

    The leaves of the blocks are grouped by variable into table rows ``(variable, value)``
    holding all of that variable's leaves, so a frame reads one contiguous row per variable
    (cache-friendly when most leaves sit in blocks of their own, and the gathered rows stay in
    cache); each block then sums its leaves out of those rows like a product layer: blocks
    sorted by size in a few padded buckets, one gather and one ``sum`` each (padding reads a
    slot that is always 0).

    Args: as :class:`LeafBlocks`.
    """

    def __init__(self, groups: List[List[int]], block_leaves: List[List[int]], rows: np.ndarray, leaf_var: np.ndarray,
                 max_categories: int, dtype: torch.dtype) -> None:
        super().__init__()
        from spn_torch.layers.product import plan_buckets

        self.kind: str = "leaf_blocks"
        self.stride: int = max_categories + 2
        blocks = sorted((b for g in groups for b in g), key=lambda b: len(block_leaves[b]))
        leaves = np.array([leaf for b in blocks for leaf in block_leaves[b]], dtype=np.int64)
        row_var, pos = np.unique(leaf_var[leaves], return_inverse=True)
        counts = np.bincount(pos, minlength=len(row_var))
        width = int(counts.max()) + int((counts == counts.max()).all())  # keep one slot that is always 0
        order = np.argsort(pos, kind="stable")
        slot = np.empty(len(leaves), dtype=np.int64)  # position of each leaf among the gathered rows
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot[order] = pos[order] * width + (np.arange(len(leaves)) - starts[pos[order]])
        row_leaf = np.full((len(row_var), width), -1, dtype=np.int64)
        row_leaf.reshape(-1)[slot] = leaves
        zero = int(np.flatnonzero(row_leaf.reshape(-1) < 0)[0])
        sizes = np.array([len(block_leaves[b]) for b in blocks], dtype=np.int64)
        flat: List[int] = []
        bucket_sizes: List[int] = []
        bucket_widths: List[int] = []
        first, at = 0, 0
        for n, w in plan_buckets(sizes):
            idx = np.full((w, n), zero, dtype=np.int64)  # width-major, like ProductLayer
            for i in range(n):
                k = sizes[first + i]
                idx[:k, i] = slot[at : at + k]
                at += k
            flat.extend(idx.reshape(-1).tolist())
            bucket_sizes.append(n)
            bucket_widths.append(w)
            first += n
        target = [int(rows[b]) for b in blocks]
        # single frames: every gathered slot added straight into its block's buffer row (padding
        # slots hold 0 at every code and land on row 0, which holds log 1 = 0)
        slot_row = np.zeros(len(row_var) * width, dtype=np.int64)
        slot_row[slot] = np.repeat(np.asarray(target, dtype=np.int64), sizes)
        self.num_blocks: int = len(blocks)
        self.num_rows: int = len(row_var)
        self.width: int = width
        self.bucket_sizes: List[int] = bucket_sizes
        self.bucket_widths: List[int] = bucket_widths
        self.first_row: int = target[0] if target else 0
        self.rows_in_order: bool = target == list(range(self.first_row, self.first_row + len(target)))
        self.register_buffer("row_var", torch.from_numpy(row_var.astype(np.int64)))
        self.register_buffer("row_base", torch.arange(len(row_var), dtype=torch.long) * self.stride)
        self.register_buffer("row_leaf", torch.from_numpy(row_leaf))
        self.register_buffer("flat_slot", torch.tensor(flat, dtype=torch.long))
        self.register_buffer("target", torch.tensor(target, dtype=torch.long))
        self.register_buffer("slot_row", torch.from_numpy(slot_row))
        self.register_buffer("table", torch.zeros(len(row_var) * self.stride, width, dtype=dtype))

    def refresh(self, extended: Tensor) -> None:
        """Rebuild the rows from the leaf layer's ``(num_leaves, K + 2)`` extended log-probabilities (call without grad)."""
        if self.num_rows == 0:
            return
        self.table.copy_(table_rows(extended, self.row_leaf, self.stride))

    def write(self, buf: Tensor, codes: Tensor, zeroed: bool = False) -> None:
        """Write the block values into their rows of the node-major ``buf`` (codes ``(batch, num_vars)``).

        A single frame takes one scatter-add of the gathered rows into ``buf`` (a fixed handful
        of ops, whatever the blocks' sizes; ``zeroed``: the caller has set the blocks' rows to 0);
        a batch goes through the size buckets of :meth:`forward`.
        """
        if codes.shape[0] == 1 and buf.shape[1] == 1:
            picked = codes.view(-1).index_select(0, self.row_var) + self.row_base
            rows = self.table.index_select(0, picked)  # (rows, width)
            flat = buf.view(-1)
            if zeroed:
                pass
            elif self.rows_in_order:
                flat.narrow(0, self.first_row, self.num_blocks).zero_()
            else:
                flat.index_fill_(0, self.target, 0.0)
            flat.index_add_(0, self.slot_row, rows.view(-1))
            return
        if self.rows_in_order:
            buf.narrow(0, self.first_row, self.num_blocks).copy_(self.forward(codes))
        else:
            buf.index_copy_(0, self.target, self.forward(codes))

    def forward(self, codes: Tensor) -> Tensor:
        """Block log-values ``(num_blocks, batch)`` from codes ``(batch, num_vars)`` (blocks sorted by size)."""
        batch = codes.shape[0]
        picked = codes.index_select(1, self.row_var) + self.row_base  # (batch, rows)
        if batch == 1:
            leaves = self.table.index_select(0, picked.view(-1)).view(-1, 1)
        else:
            rows = self.table.index_select(0, picked.t().reshape(-1))  # (rows * batch, width)
            leaves = rows.view(self.num_rows, batch, self.width).transpose(1, 2).reshape(self.num_rows * self.width, batch)
        out = leaves.new_empty(self.num_blocks, batch)
        start = 0
        row = 0
        for n, w in zip(self.bucket_sizes, self.bucket_widths):
            idx = self.flat_slot.narrow(0, start, n * w)
            out.narrow(0, row, n).copy_(gather_blocks(leaves, idx, w, n).sum(0))
            start += n * w
            row += n
        return out
