"""Fast path for learning sum weights with fixed leaves: the network above its sum-free blocks.

With the leaves fixed, every node whose sub-network has no sum node (in a LearnSPN network: the
big factorized products of pixel leaves, most of the ~50k edges) has a log-value that depends
on the row only. :func:`reduce_network` folds each sum-containing product's sum-free children
into one *block* and each sum-free child of a sum into its own block, and compiles the small
network of the sum-containing nodes over the blocks. :func:`block_values` evaluates the blocks
of all rows once, for every class value, with the full network; an epoch then only runs the
small network. Max-product with the class unobserved uses the max over the class values of a
block (a sum-free block holds the class variable in at most one leaf).

Relies on :func:`spn_torch.export.spn_arrays` for the structure and on
``CompiledSPN.propagate`` to run the compiled small network over block values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, List, Optional

import numpy as np
import torch
from torch import Tensor

from spn_torch.compile import compile_graph
from spn_torch.export import spn_arrays
from spn_torch.graph import Categorical, Graph, Node, Product, Sum
from spn_torch.network import CompiledSPN
from spn_torch.semiring import Semiring


@dataclass
class ReducedNetwork:
    """The small network and how it maps to the full one.

    Attributes:
        net: compiled network over ``num_blocks`` placeholder leaves (block ``b`` is variable ``b``).
        block_cols: ``(num_block_edges,)`` buffer columns of ``spn`` summed into blocks.
        block_of: ``(num_block_edges,)`` block of each of those columns.
        num_blocks: number of blocks.
        leaf_block: ``(net leaves,)`` block feeding each leaf column of ``net``.
        block_class_leaf: ``(num_blocks,)`` categorical leaf of the class variable inside each
            block (-1: the block does not hold the class variable).
        weight_map: per ``net`` sum layer, ``(num_nodes, max_children)`` int64 position in the
            flattened sum log-weights of ``spn`` (-1 at padding).
    """

    net: CompiledSPN
    block_cols: Tensor
    block_of: Tensor
    num_blocks: int
    leaf_block: Tensor
    weight_map: List[Tensor]
    block_class_leaf: Tensor

    def propagate(self, blocks: Tensor, semiring: Semiring) -> Tensor:
        """All node log-values of ``net`` from block values ``(batch, num_blocks)``."""
        return self.net.propagate(blocks.index_select(1, self.leaf_block), semiring)

    def root(self, blocks: Tensor, semiring: Semiring = Semiring.SUM_PRODUCT) -> Tensor:
        """``(batch,)`` root log-value from block values ``(batch, num_blocks)``."""
        return self.propagate(blocks, semiring)[:, -1]

    @torch.no_grad()
    def pull_weights(self, spn: CompiledSPN) -> None:
        """Copy the sum log-weights of ``spn`` into ``net``."""
        flat = _flat_log_weights(spn)
        for layer, idx in zip(self.net.sum_layers(), self.weight_map):
            layer.log_weights.copy_(torch.where(idx >= 0, flat[idx.clamp(min=0)], layer.log_weights))

    @torch.no_grad()
    def push_weights(self, spn: CompiledSPN) -> None:
        """Copy the sum log-weights of ``net`` back into ``spn`` (padding untouched)."""
        flat = _flat_log_weights(spn).clone()
        for layer, idx in zip(self.net.sum_layers(), self.weight_map):
            keep = idx >= 0
            flat[idx[keep]] = layer.log_weights[keep]
        start = 0
        for layer in spn.sum_layers():
            n = layer.log_weights.numel()
            layer.log_weights.copy_(flat[start : start + n].view_as(layer.log_weights))
            start += n


def _flat_log_weights(spn: CompiledSPN) -> Tensor:
    return torch.cat([m.log_weights.detach().reshape(-1) for m in spn.sum_layers()])


def reduced_edges(spn: CompiledSPN) -> int:
    """Edges the network of :func:`reduce_network` would have, counted without building it.

    Every sum edge stays (its child is a node of the small network or a block); a product whose
    sub-network holds a sum keeps one edge per sum-containing child plus one to the block of its
    sum-free children; sum-free products disappear into blocks. Vectorized over the layers, so
    :func:`spn_torch.learning.train.make_model` can skip a reduction that would not pay (networks
    with sums right above the leaves, such as the clustering architecture).
    """
    arr = spn_arrays(spn)
    num_leaves = len(arr["cat_var"]) + len(arr["gauss_var"])
    num_layers = int(arr["num_layers"])
    sizes = [int(arr[f"layer{i}_num_nodes"]) for i in range(num_layers)]
    has_sum = np.zeros(num_leaves + sum(sizes), dtype=bool)
    start, edges = num_leaves, 0
    for i in range(num_layers):
        n, child = sizes[i], arr[f"layer{i}_child"]
        if str(arr[f"layer{i}_kind"]) == "sum":
            has_sum[start : start + n] = True
            edges += int(arr[f"layer{i}_mask"].sum())
        else:
            parent = arr[f"layer{i}_parent"]
            with_sum = np.bincount(parent, weights=has_sum[child], minlength=n)
            free = np.bincount(parent, minlength=n) - with_sum
            node_has = with_sum > 0
            has_sum[start : start + n] = node_has
            edges += int(with_sum[node_has].sum()) + int((free[node_has] > 0).sum())
        start += n
    return edges


def reduce_network(spn: CompiledSPN, class_var: int) -> Optional[ReducedNetwork]:
    """The :class:`ReducedNetwork` of ``spn``, or None when its root has no sum node below it."""
    arr = spn_arrays(spn)
    num_cat = len(arr["cat_var"])
    num_leaves = num_cat + len(arr["gauss_var"])
    num_layers = int(arr["num_layers"])
    sizes = [int(arr[f"layer{i}_num_nodes"]) for i in range(num_layers)]
    total = num_leaves + sum(sizes)
    has_sum = np.zeros(total, dtype=bool)
    class_leaf = np.full(total, -1, dtype=np.int64)  # class leaf inside a sum-free sub-network
    class_leaf[:num_cat] = np.where(arr["cat_var"] == class_var, np.arange(num_cat), -1)
    nodes: dict[int, Node] = {}
    blocks: List[np.ndarray] = []
    flat_pos = {}  # (full sum layer index, row) -> start of the row in the flat weights
    start, flat_start, sum_index = num_leaves, 0, 0
    origin: dict[int, tuple[int, np.ndarray]] = {}  # id(reduced Sum) -> (flat row start, real slots)

    def block(cols: np.ndarray) -> Node:
        blocks.append(cols)
        return Categorical(len(blocks) - 1, [1.0])

    for i in range(num_layers):
        off, n = start, sizes[i]
        child = arr[f"layer{i}_child"]
        if str(arr[f"layer{i}_kind"]) == "sum":
            mask = arr[f"layer{i}_mask"]
            width = mask.shape[1]
            has_sum[off : off + n] = True
            for row in range(n):
                slots = np.flatnonzero(mask[row])
                kids = [nodes[c] if has_sum[c] else block(np.array([c])) for c in child[row, slots]]
                s = Sum(kids, np.ones(len(kids)) / len(kids))
                nodes[off + row] = s
                origin[id(s)] = (flat_start + row * width, slots)
            flat_start += n * width
            sum_index += 1
        else:
            parent = arr[f"layer{i}_parent"]
            node_has = np.zeros(n, dtype=bool)
            np.logical_or.at(node_has, parent, has_sum[child])
            has_sum[off : off + n] = node_has
            node_cls = np.full(n, -1, dtype=np.int64)
            np.maximum.at(node_cls, parent, class_leaf[child])
            class_leaf[off : off + n] = node_cls
            order = np.argsort(parent, kind="stable")
            groups = np.split(child[order], np.cumsum(np.bincount(parent, minlength=n))[:-1])
            for row in np.flatnonzero(node_has):
                kids_cols = groups[row]
                inner = [nodes[c] for c in kids_cols if has_sum[c]]
                free = kids_cols[~has_sum[kids_cols]]
                nodes[off + row] = Product(inner + ([block(free)] if free.size else []))
        start += n
    root_col = total - 1
    if not has_sum[root_col]:
        return None
    graph = Graph(nodes[root_col], num_vars=len(blocks))
    comp = compile_graph(graph, spn.sum_layers()[0].log_weights.dtype, validate=False)
    weight_map = []
    for (ids, _), layer in zip(comp.sum_slots, comp.spn.sum_layers()):
        idx = torch.full(layer.log_weights.shape, -1, dtype=torch.long)
        for row, gid in enumerate(ids):
            base, slots = origin[id(graph.nodes[gid])]
            idx[row, : len(slots)] = torch.from_numpy(base + slots)
        weight_map.append(idx)
    sizes_b = [len(b) for b in blocks]
    device = next(spn.buffers()).device
    net = comp.spn.to(device)
    red = ReducedNetwork(
        net=net,
        block_cols=torch.from_numpy(np.concatenate(blocks) + 1).to(device),  # +1: buffer column 0 is log 1
        block_of=torch.repeat_interleave(torch.arange(len(blocks)), torch.tensor(sizes_b)).to(device),
        num_blocks=len(blocks),
        leaf_block=net.categorical.var.clone(),
        weight_map=[m.to(device) for m in weight_map],
        block_class_leaf=torch.tensor([int(class_leaf[b].max()) for b in blocks], dtype=torch.long, device=device),
    )
    red.pull_weights(spn)
    return red


@torch.no_grad()
def block_values(
    spn: CompiledSPN, red: ReducedNetwork, batches: Iterable[Tensor], class_var: int, num_classes: int
) -> tuple[Tensor, Tensor]:
    """Block log-values of every row for every class value, and the labels.

    One full pass per batch with the class unobserved: a block without the class variable has
    the same value for every class, and a block holding the class leaf l adds log p_l(c).

    Returns:
        ``(n, num_classes, num_blocks)`` block values with the class set to each class, and
        ``(n,)`` int64 labels from column ``class_var``.
    """
    leaf = red.block_class_leaf
    table = spn.categorical.log_probs.detach()
    if table.shape[1] < num_classes and bool((leaf >= 0).any()):
        raise ValueError(f"the class variable's leaves have {table.shape[1]} categories, fewer than {num_classes}")
    adjust = torch.where(
        (leaf >= 0).unsqueeze(1), table[leaf.clamp(min=0), :num_classes], torch.zeros((), dtype=table.dtype, device=table.device)
    ).t()  # (num_classes, num_blocks)
    out, labels = [], []
    for x in batches:
        labels.append(x[:, class_var].long())
        hidden = x.clone()
        hidden[:, class_var] = -1
        buf = spn.values(hidden)
        v = torch.zeros(x.shape[0], red.num_blocks, dtype=buf.dtype, device=buf.device)
        v.index_add_(1, red.block_of, buf.index_select(1, red.block_cols))
        out.append(v.unsqueeze(1) + adjust.unsqueeze(0))
    return torch.cat(out), torch.cat(labels)
