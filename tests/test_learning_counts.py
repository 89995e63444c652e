"""Hard counts of the batched max-product top-down pass equal a brute-force MPE over induced trees."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from spn_torch import Categorical, Indicator, Product, Sum, compile_graph
from spn_torch.learning import hard_counts
from spn_factory import random_spn

CATS = [3, 2, 2, 3]


def induced_trees(graph, node, x):
    """All induced trees below ``node`` as (log value, set of (graph sum id, child slot)); a
    missing variable (negative) takes the leaf's best value."""
    if isinstance(node, (Categorical, Indicator)):
        p = np.log(np.maximum(node.probs, 1e-300))
        v = x[node.var]
        return [(float(p.max() if v < 0 else p[v]), frozenset())]
    if isinstance(node, Sum):
        nid = graph.node_id(node)
        out = []
        for j, (child, w) in enumerate(zip(node.children, node.weights)):
            for val, edges in induced_trees(graph, child, x):
                out.append((val + np.log(w), edges | {(nid, j)}))
        return out
    out = []
    for combo in itertools.product(*(induced_trees(graph, c, x) for c in node.children)):
        out.append((sum(v for v, _ in combo), frozenset().union(*(e for _, e in combo))))
    return out


def brute_counts(graph, comp, xs):
    """Per compiled sum layer ``(num_nodes, max_children)`` counts of the best trees of ``xs``."""
    counts = [torch.zeros_like(m.log_weights, dtype=torch.float64) for m in comp.spn.sum_layers()]
    where = {}
    for li, (ids, _) in enumerate(comp.sum_slots):
        for row, gid in enumerate(ids):
            where[int(gid)] = (li, row)
    for x in xs.tolist():
        trees = induced_trees(graph, graph.root, x)
        best = max(trees, key=lambda t: t[0])
        for gid, j in best[1]:
            li, row = where[gid]
            counts[li][row, j] += 1
    return counts


def sample_rows(spn, n, seed):
    torch.manual_seed(seed)
    return spn.sample(torch.full((n, spn.num_vars), -1.0)).long()


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("discriminative", [False, True])
def test_counts_match_brute_force(seed, discriminative):
    graph = random_spn(CATS, seed, depth=2)
    comp = compile_graph(graph, torch.float64)
    x = sample_rows(comp.spn, 12, seed)
    got = hard_counts(comp.spn, x, 0, 3, discriminative)
    want = brute_counts(graph, comp, x)
    if discriminative:
        hidden = x.clone()
        hidden[:, 0] = -1
        want = [a - b for a, b in zip(want, brute_counts(graph, comp, hidden))]
    assert len(got) == len(want)
    for g, w in zip(got, want):
        torch.testing.assert_close(g.double(), w)


def test_counts_on_shared_node_dag():
    """A leaf shared by two products (a DAG) is counted once per tree that uses it."""
    shared = Categorical(1, [0.3, 0.7])
    mix = Sum([Categorical(2, [0.9, 0.1]), Categorical(2, [0.2, 0.8])], [0.4, 0.6])
    a = Product([Indicator(0, 0, 2), shared, mix])
    b = Product([Indicator(0, 1, 2), shared, Sum([Categorical(2, [0.5, 0.5]), Categorical(2, [0.1, 0.9])], [0.7, 0.3])])
    from spn_torch import Graph

    graph = Graph(Sum([a, b], [0.45, 0.55]))
    comp = compile_graph(graph, torch.float64)
    x = torch.tensor([[0, 1, 0], [1, 0, 1], [0, 0, 1], [1, 1, 0]])
    for disc in (False, True):
        got = hard_counts(comp.spn, x, 0, 2, disc)
        want = brute_counts(graph, comp, x)
        if disc:
            h = x.clone()
            h[:, 0] = -1
            want = [p - q for p, q in zip(want, brute_counts(graph, comp, h))]
        for g, w in zip(got, want):
            torch.testing.assert_close(g.double(), w)


def test_counts_per_node_total_batch_size_at_root():
    graph = random_spn(CATS, 5, depth=2)
    spn = compile_graph(graph, torch.float64).spn
    x = sample_rows(spn, 20, 5)
    root_layer = hard_counts(spn, x, 0, 3, False)[-1]
    assert float(root_layer[-1].sum()) == 20.0
