"""Fold a node graph once into the dense layer tensors of a :class:`CompiledSPN`.

Scheduling: internal nodes go to alternating product / sum *slots* as early as their children
allow (a product takes the first odd slot above all its children's slots, a sum the first even
one), and every slot is one layer. This merges all products (and all sums) that can run
together, whatever their height, so a network needs about one layer per alternation of node
kinds on its longest path instead of two per height.

Stages: with ``class_var`` given, the nodes whose scope holds the class variable form the
*spine*, scheduled after all other (*free*) nodes in their own slots; see
:mod:`spn_torch.network`. The work is numpy over edge arrays plus one Python pass over the
nodes while gathering their edge lists, done once at compile time.
"""

from __future__ import annotations

import numpy as np
import torch

from spn_torch.graph import Categorical, Gaussian, Graph, Indicator, Leaf, Product, Sum
from spn_torch.layers import CategoricalLeafLayer, GaussianLeafLayer, ProductLayer, SumLayer
from spn_torch.logspace import LOG_PAD, LOG_ZERO
from spn_torch.network import CompiledSPN


def _safe_log(p: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.maximum(np.log(p), LOG_ZERO)


class Compilation:
    """The result of :func:`compile_graph`: the module and where each graph node went.

    Attributes:
        spn: the compiled module.
        column: ``(num_graph_nodes,)`` public column of each graph node (see :mod:`spn_torch.network`).
        sum_slots: per sum layer, ``(graph_node_ids (n,), num_children (n,))`` so weights can be
            written back to the graph.
    """

    def __init__(self, spn: CompiledSPN, column: np.ndarray, sum_slots: list[tuple[np.ndarray, np.ndarray]]):
        self.spn = spn
        self.column = column
        self.sum_slots = sum_slots

    def write_weights(self, graph: Graph) -> Graph:
        """Copy the module's (normalized) sum weights back into ``graph``'s sum nodes."""
        layers = self.spn.sum_layers()
        for layer, (ids, nchild) in zip(layers, self.sum_slots):
            lw = layer.masked_log_weights().detach().double()
            w = torch.softmax(lw, dim=1).cpu().numpy()
            for row, (gid, k) in enumerate(zip(ids, nchild)):
                graph.nodes[gid].weights = w[row, :k].copy()
        return graph


def _slots(graph: Graph, kids: list[list[int]], counted: np.ndarray) -> np.ndarray:
    """ASAP slot of every internal node (leaves 0); children with ``counted`` False count as slot 0."""
    slot = np.zeros(len(graph.nodes), dtype=np.int64)
    for i, node in enumerate(graph.nodes):
        if isinstance(node, Leaf):
            continue
        ks = [slot[c] for c in kids[i] if counted[c]]
        m = max(ks) if ks else 0
        odd = isinstance(node, Product)
        slot[i] = m + 1 if (m % 2 == 0) == odd else m + 2
    return slot


def _leaf_tables(graph: Graph, cat_ids: list[int], gauss_ids: list[int], dtype: torch.dtype):
    """``(cat_var, log-probability table, Gaussian layer, num_categories)`` for leaves in that order."""
    nodes = graph.nodes
    num_categories = np.zeros(graph.num_vars, dtype=np.int64)
    max_k = max((nodes[i].num_categories for i in cat_ids), default=1)
    table = np.full((len(cat_ids), max_k), LOG_ZERO)
    cat_var = np.zeros(len(cat_ids), dtype=np.int64)
    for row, i in enumerate(cat_ids):
        leaf = nodes[i]
        table[row, : leaf.num_categories] = _safe_log(leaf.probs)
        cat_var[row] = leaf.var
        num_categories[leaf.var] = max(num_categories[leaf.var], leaf.num_categories)
    gaussian = GaussianLeafLayer(
        torch.tensor([nodes[i].var for i in gauss_ids], dtype=torch.long),
        torch.tensor([nodes[i].mean for i in gauss_ids], dtype=dtype),
        torch.tensor([nodes[i].std for i in gauss_ids], dtype=dtype),
    )
    return torch.from_numpy(cat_var), torch.tensor(table, dtype=dtype), gaussian, num_categories


def compile_graph(
    graph: Graph, dtype: torch.dtype = torch.float32, validate: bool = True, class_var: int = -1
) -> Compilation:
    """Compile ``graph`` into a :class:`CompiledSPN` (see :class:`Compilation`).

    Args:
        graph: a valid SPN graph.
        dtype: float dtype of weights and leaf parameters (float32 or float64).
        validate: run :meth:`Graph.validate` first.
        class_var: the class variable, if any: the nodes above its leaves form the spine, so
            :meth:`CompiledSPN.class_log_posterior` evaluates the rest once per frame.
    """
    if validate:
        graph.validate()
    nodes = graph.nodes
    num_nodes = len(nodes)
    kids = [graph.children_ids(n) for n in nodes]
    if not any(not isinstance(n, Leaf) for n in nodes):
        raise ValueError("graph has no sum or product node; wrap a single leaf in a product")

    on_class = np.zeros(num_nodes, dtype=bool)
    if class_var >= 0 and not any(isinstance(n, Gaussian) and n.var == class_var for n in nodes):
        for i, node in enumerate(nodes):
            on_class[i] = node.var == class_var if isinstance(node, Leaf) else bool(on_class[kids[i]].any())
    is_internal = np.array([not isinstance(n, Leaf) for n in nodes])
    is_sum = np.array([isinstance(n, Sum) for n in nodes])
    is_cat = np.array([isinstance(n, (Categorical, Indicator)) for n in nodes])
    free = is_internal & ~on_class
    spine = is_internal & on_class
    slot = np.where(free, _slots(graph, kids, free), _slots(graph, kids, spine))

    # products of categorical leaves in the first free layer are read from the codes (fused)
    first = np.flatnonzero(free & (slot == 1))
    fused = first.size > 0 and all(is_cat[kids[i]].all() for i in first)
    in_block = np.zeros(num_nodes, dtype=bool)
    if fused:
        in_block[first] = True
    needed = np.zeros(num_nodes, dtype=bool)
    for i in np.flatnonzero(is_internal & ~in_block):
        needed[kids[i]] = True
    cat_all = np.flatnonzero(is_cat)
    order = np.lexsort((cat_all, on_class[cat_all], ~needed[cat_all]))  # needed first, class last among them
    cat_ids = [int(i) for i in cat_all[order]]
    num_needed = int(needed[cat_ids].sum())
    num_class = int((needed & on_class)[cat_ids].sum())
    gauss_ids = [i for i, n in enumerate(nodes) if isinstance(n, Gaussian)]
    cat_var, table, gaussian, num_categories = _leaf_tables(graph, cat_ids, gauss_ids, dtype)
    num_leaves = len(cat_ids) + len(gauss_ids)
    column = np.full(num_nodes, -1, dtype=np.int64)  # public column = free-stage row
    column[cat_ids] = 1 + np.arange(len(cat_ids))
    column[gauss_ids] = 1 + len(cat_ids) + np.arange(len(gauss_ids))
    row = column.copy()
    next_col = 1 + num_leaves
    spine_ids = np.flatnonzero(spine)
    leaf_index = {c: k for k, c in enumerate(cat_ids)}

    def build(members: np.ndarray, rows: np.ndarray, start: int, layers: list, sum_slots: list) -> list:
        """Layers of ``members`` by slot; assigns public columns and stage rows from ``start``.

        Returns the graph ids of the first layer's nodes in row order.
        """
        nonlocal next_col
        pos = start
        first_ids: list = []
        for s in np.unique(slot[members]):
            group = members[slot[members] == s]
            if not is_sum[group[0]]:
                group = group[np.argsort([len(kids[i]) for i in group], kind="stable")]
                layers.append(ProductLayer([rows[kids[i]].tolist() for i in group], pos))
            else:
                fan = np.array([len(kids[i]) for i in group])
                width = int(fan.max())
                child = np.zeros((len(group), width), dtype=np.int64)
                logw = np.full((len(group), width), LOG_PAD)
                mask = np.arange(width)[None, :] < fan[:, None]
                child[mask] = rows[np.concatenate([kids[i] for i in group])]
                logw[mask] = _safe_log(np.concatenate([nodes[i].weights for i in group]))
                layers.append(SumLayer(torch.from_numpy(child), torch.from_numpy(mask), torch.tensor(logw, dtype=dtype), pos))
                sum_slots.append((group, fan))
            if not first_ids:
                first_ids = group.tolist()
            column[group] = next_col + np.arange(len(group))
            rows[group] = pos + np.arange(len(group))
            next_col += len(group)
            pos += len(group)
        return first_ids

    free_layers: list = []
    spine_layers: list = []
    sum_slots: list = []
    first_ids = build(np.flatnonzero(free), row, next_col, free_layers, sum_slots)
    # spine inputs: row 0, the free rows the spine reads, then the class leaves it reads
    read = sorted({c for i in spine_ids for c in kids[i] if not on_class[c]})
    cls = sorted({c for i in spine_ids for c in kids[i] if on_class[c] and isinstance(nodes[c], Leaf)})
    free_rows = [0] + sorted({int(row[c]) for c in read} - {0})
    spine_row = np.full(num_nodes, -1, dtype=np.int64)
    where = {r: k for k, r in enumerate(free_rows)}
    for c in read:
        spine_row[c] = where[int(row[c])]
    spine_row[cls] = len(free_rows) + np.arange(len(cls))
    build(spine_ids, spine_row, len(free_rows) + len(cls), spine_layers, sum_slots)
    blocks = [[leaf_index[c] for c in kids[i]] for i in first_ids] if fused else None
    block_rows = [int(row[i]) for i in first_ids] if fused else None
    categorical = CategoricalLeafLayer(cat_var, table, num_needed, num_class, blocks, block_rows)
    spn = CompiledSPN(
        graph.num_vars, categorical, gaussian, free_layers, torch.from_numpy(num_categories), class_var,
        spine_layers=spine_layers,
        spine_inputs=torch.tensor(free_rows + [int(row[c]) for c in cls], dtype=torch.long),
        spine_class_leaves=torch.tensor([leaf_index[c] for c in cls], dtype=torch.long),
    )
    assert spn.num_columns == next_col and column[-1] == next_col - 1, "the root must be the last column"
    return Compilation(spn, column, sum_slots)


def compile_spn(graph: Graph, dtype: torch.dtype = torch.float32, class_var: int = -1) -> CompiledSPN:
    """Shorthand: the compiled module of ``graph``."""
    return compile_graph(graph, dtype, class_var=class_var).spn
