"""Random valid SPNs, toy problems and brute-force references for the tests and benchmarks.

One generator, :func:`random_spn`, builds every random network the tests and benchmarks use:
small DAGs for brute-force checks (``share``), LearnSPN-shaped trees for the learning tests, and
lane-sized trees of a chosen edge count for the speed benchmarks (:func:`lane_like_graph`).
The references (enumeration, node-by-node evaluation, ancestral sampling, MPE edge counts) are
slow, exact numpy and independent of the compiled engine. Benchmarks import this module with
``sys.path.insert(0, "tests")``.
"""

from __future__ import annotations

import itertools
from typing import Sequence, Tuple

import numpy as np
import torch
from torch import Tensor

from spn_torch.graph import Categorical, Graph, Indicator, Leaf, Node, Product, Sum


def _count(rng: np.random.Generator, spec: int | Tuple[int, int]) -> int:
    return int(spec) if isinstance(spec, (int, np.integer)) else int(rng.integers(spec[0], spec[1] + 1))


def random_spn(
    categories: Sequence[int],
    seed: int | np.random.Generator = 0,
    depth: int = 3,
    sum_children: int | Tuple[int, int] = 2,
    parts: int | Tuple[int, int] = 2,
    concentration: float = 1.0,
    leaf_concentration: float | None = None,
    share: bool = False,
    indicator_var: int | None = None,
    min_scope: int = 2,
    leaf_mixtures: bool = True,
) -> Graph:
    """A random complete and decomposable SPN over categorical variables.

    A scope of at least ``min_scope`` variables above ``depth`` sum levels is a sum of
    ``sum_children`` products, each splitting the scope into ``parts`` random non-empty parts;
    deeper (or smaller) scopes end in a product of leaves, a one-variable scope in a leaf (with
    ``leaf_mixtures``, a sum of ``sum_children`` leaves while sum levels remain). Counts given as
    ``(lo, hi)`` are drawn per node. Sum weights are Dirichlet(``concentration``) draws, leaf
    tables Dirichlet(``leaf_concentration``, default ``concentration``). With ``share``, a scope
    met again reuses an earlier sub-network half of the time (a DAG); ``indicator_var`` gets
    indicator leaves under a sum instead of a categorical leaf.

    Args:
        categories: ``(num_vars,)`` number of values of each variable.
        seed: an int or a ``numpy.random.Generator``.
    """
    rng = np.random.default_rng(seed)
    leaf_c = concentration if leaf_concentration is None else leaf_concentration
    cache: dict[tuple[int, ...], list[Node]] = {}

    def weights(k: int) -> np.ndarray:
        return rng.dirichlet(np.full(k, concentration))

    def leaf(v: int) -> Node:
        k = categories[v]
        if v == indicator_var:
            return Sum([Indicator(v, j, k) for j in range(k)], weights(k))
        return Categorical(v, rng.dirichlet(np.full(k, leaf_c)))

    def node(scope: tuple[int, ...], level: int) -> Node:
        if len(scope) == 1:
            if level >= depth or not leaf_mixtures or scope[0] == indicator_var:
                return leaf(scope[0])
            k = _count(rng, sum_children)
            return Sum([leaf(scope[0]) for _ in range(k)], weights(k))
        if share and scope in cache and rng.random() < 0.5:
            return cache[scope][int(rng.integers(len(cache[scope])))]
        if level >= depth or len(scope) < min_scope:
            out: Node = Product([leaf(v) for v in scope])
        else:
            kids = []
            for _ in range(_count(rng, sum_children)):
                perm = rng.permutation(scope)
                k = min(_count(rng, parts), len(scope))
                cuts = np.sort(rng.choice(np.arange(1, len(scope)), size=k - 1, replace=False))
                kids.append(Product([node(tuple(sorted(int(v) for v in p)), level + 1) for p in np.split(perm, cuts)]))
            out = Sum(kids, weights(len(kids)))
        cache.setdefault(scope, []).append(out)
        return out

    return Graph(node(tuple(range(len(categories))), 0), num_vars=len(categories))


def lane_like_graph(num_pixels: int = 3600, levels: int = 16, target_edges: int = 50_000, seed: int = 0) -> Graph:
    """A LearnSPN-shaped network over ``num_pixels`` pixels plus a 3-valued class (last) of about ``target_edges`` edges.

    Products split scopes into 2-4 parts, sums mix 2 children, scopes under 4 variables and the
    last sum level end in factorized products; each sum level roughly doubles the leaves, so the
    depth follows from the budget.
    """
    num_vars = num_pixels + 1
    depth = 1 + max(0, int(round(np.log2(max(target_edges / (2.0 * num_vars), 1.0)))))
    return random_spn([levels] * num_pixels + [3], seed, depth=depth, sum_children=2, parts=(2, 4),
                      leaf_concentration=0.5, min_scope=4, leaf_mixtures=False)


# ----------------------------------------------------------------------------- toy problems
LOW, HIGH = 0.1, 0.9


def correlated_data(n: int, copies: int = 3, p_a: float = 0.7, p_b: float = 0.8, seed: int = 0) -> Tensor:
    """``(n, 2 + copies)`` int64 rows: column 0 = Y, columns 1..copies = feature A, last = feature B.

    A agrees with Y 70 % of the time, B 80 %: proportional (generative) weights count A
    ``copies`` times and follow it; weights that trust B, which only discriminative training
    finds, are about 10 points more accurate.
    """
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, n)
    a = np.where(rng.random(n) < p_a, y, 1 - y)
    b = np.where(rng.random(n) < p_b, y, 1 - y)
    return torch.from_numpy(np.column_stack([y] + [a] * copies + [b]).astype(np.int64))


def naive_bayes_graph(x: Tensor) -> Graph:
    """sum_c w_c [Y = c] prod_i (a_ci Cat(x_i; .9/.1) + (1 - a_ci) Cat(x_i; .1/.9)) with proportional weights from ``x``."""
    xs = x.numpy()
    num_vars = xs.shape[1]
    branches, prior = [], []
    for c in range(2):
        rows = xs[xs[:, 0] == c]
        prior.append(max(len(rows), 1))
        feats = []
        for i in range(1, num_vars):
            f = float(np.clip(rows[:, i].mean() if len(rows) else 0.5, LOW, HIGH))
            b = (f - LOW) / (HIGH - LOW)
            leaves = [Categorical(i, [HIGH, LOW]), Categorical(i, [LOW, HIGH])]
            feats.append(Sum(leaves, np.clip([1.0 - b, b], 1e-3, None)))
        branches.append(Product([Indicator(0, c, 2)] + feats))
    root = Sum(branches, np.asarray(prior, dtype=float) / sum(prior))
    return Graph(root, num_vars=num_vars).normalize()


def correlated_problem(n: int = 600, copies: int = 3, seed: int = 0) -> Tuple[Graph, Tensor]:
    """``(graph with proportional weights, rows)``: class variable 0, two classes."""
    x = correlated_data(n, copies, seed=seed)
    return naive_bayes_graph(x), x


# ----------------------------------------------------------------------------- references
def all_assignments(num_categories: list[int]) -> np.ndarray:
    """Every joint configuration, ``(prod(k), num_vars)``."""
    return np.array(list(itertools.product(*[range(k) for k in num_categories])), dtype=np.int64)


def reference_sample(graph: Graph, n: int, seed: int) -> np.ndarray:
    """``(n, num_vars)`` int64 rows drawn from ``graph`` by node-by-node ancestral sampling (numpy)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((n, graph.num_vars), dtype=np.int64)
    for r in range(n):
        stack = [graph.root]
        while stack:
            node = stack.pop()
            if isinstance(node, Leaf):
                out[r, node.var] = int(rng.choice(len(node.probs), p=np.asarray(node.probs) / np.sum(node.probs)))
            elif isinstance(node, Sum):
                w = np.asarray(node.weights, dtype=np.float64)
                stack.append(node.children[int(rng.choice(len(w), p=w / w.sum()))])
            else:
                stack.extend(node.children)
    return out


def reference_log_value(graph: Graph, x: np.ndarray, missing: np.ndarray | None = None, use_max: bool = False) -> np.ndarray:
    """Node-by-node evaluation of log S for each row of ``x`` ``(batch, num_vars)``: ``(batch,)``."""
    if missing is None:
        missing = x < 0
    vals: dict[int, np.ndarray] = {}
    with np.errstate(divide="ignore"):
        for i, node in enumerate(graph.nodes):
            if isinstance(node, Leaf):
                p = np.asarray(node.probs)
                lp = np.log(p)
                obs = lp[np.clip(x[:, node.var], 0, len(p) - 1)]
                fill = lp.max() if use_max else 0.0
                vals[i] = np.where(missing[:, node.var], fill, obs)
            elif isinstance(node, Product):
                vals[i] = sum(vals[graph.node_id(c)] for c in node.children)
            else:
                stack = np.stack([vals[graph.node_id(c)] for c in node.children], 1) + np.log(node.weights)
                if use_max:
                    vals[i] = stack.max(1)
                else:
                    m = stack.max(1, keepdims=True)
                    vals[i] = (m + np.log(np.exp(stack - m).sum(1, keepdims=True)))[:, 0]
    return vals[len(graph.nodes) - 1]


def reference_mpe_edge_counts(graph: Graph, x: np.ndarray) -> dict[tuple[int, int], int]:
    """Brute-force MPE edge counts: {(sum node id, child slot): times chosen over the rows of ``x``}.

    Each row's max-product tree is followed from the root node by node, picking at every sum the
    child slot with the largest log w + max-value (ties: the first, like ``argmax``).
    """
    counts: dict[tuple[int, int], int] = {}
    for row in x:
        best: dict[int, float] = {}
        sub = Graph(graph.root, num_vars=graph.num_vars)
        for i, node in enumerate(sub.nodes):
            one = Graph(node, num_vars=graph.num_vars) if not isinstance(node, Leaf) else None
            best[i] = float(reference_log_value(one, row[None], use_max=True)[0]) if one else float(
                reference_log_value(Graph(Product([node]), num_vars=graph.num_vars), row[None], use_max=True)[0]
            )
        stack = [len(sub.nodes) - 1]
        while stack:
            i = stack.pop()
            node = sub.nodes[i]
            if isinstance(node, Sum):
                with np.errstate(divide="ignore"):
                    scores = [np.log(w) + best[sub.node_id(c)] for w, c in zip(node.weights, node.children)]
                slot = int(np.argmax(scores))
                counts[(i, slot)] = counts.get((i, slot), 0) + 1
                stack.append(sub.node_id(node.children[slot]))
            elif isinstance(node, Product):
                stack.extend(sub.node_id(c) for c in node.children)
    return counts
