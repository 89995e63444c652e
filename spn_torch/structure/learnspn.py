"""LearnSPN (Gens & Domingos 2013) over categorical data: G-test products, clustering sums.

Recursion on ``(instances, scope)``, run with an explicit stack:

* one variable -> a categorical leaf with additive (Laplace) smoothing;
* too few instances, or the depth limit -> a fully factorized product of leaves;
* otherwise the scope is split into the connected components of the pairwise G-test
  dependency graph (:mod:`spn_torch.structure.independence`); several components -> a product;
* a single component -> the instances are clustered (k-means or DBSCAN, scikit-learn) into a sum
  whose weights are the cluster proportions; a clustering with one cluster -> factorized product.

Children of a product are not re-tested for independence: each is a connected component of the
same instances, so the same tests would give the same answer.
"""

from __future__ import annotations

import heapq
import math
import time
import warnings
from dataclasses import dataclass, field
from contextlib import contextmanager
from typing import Any, Iterator, Optional, Sequence

import numpy as np
import torch
from sklearn.cluster import DBSCAN, KMeans
from sklearn.exceptions import ConvergenceWarning
from threadpoolctl import threadpool_limits

from spn_torch.graph import Categorical, Graph, Indicator, Node, Product, Sum
from spn_torch.structure.independence import GTestCounter, chi2_critical, connected_components
from spn_torch.structure.validation import StructureInputError, check_categorical

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass
class LearnResult:
    """What every structure learner returns.

    Attributes:
        graph: the learned node graph (None for a tensorized structure).
        seconds: wall time of learning.
        stats: nodes, edges, sums, products, leaves, depth, num_vars, learn_seconds, plus
            learner-specific counts (e.g. gtests_run).
        network: a ready ``torch.nn.Module`` of dense layers (a tensorized structure such as
            ``convspn``, see :mod:`spn_torch.tensorized`) instead of a graph to compile.
    """

    graph: Optional[Graph]
    seconds: float
    stats: dict = field(default_factory=dict)
    network: Any = None

    def summary(self) -> str:
        """One line: the stats as ``key=value``."""
        return " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in self.stats.items())


@dataclass(frozen=True)
class LearnSPNConfig:
    """Options of :func:`learn_spn` (see docs/structure.md).

    Attributes:
        clustering: "kmeans" or "dbscan": how a sum node splits its instances.
        pvalue: G-test threshold; a pair is dependent when its p-value is below it.
        min_instances: fewer instances than this -> fully factorized product.
        max_depth: recursion depth at which every node is factorized (None: no limit).
        smoothing: additive (Laplace) pseudo-count of every category of a leaf.
        kmeans_clusters: k of k-means.
        kmeans_n_init: k-means restarts (best inertia kept).
        kmeans_max_iter: Lloyd iterations per restart.
        dbscan_eps: DBSCAN radius on the RMS distance per variable of values scaled to [0, 1]
            (Euclidean distance / sqrt(scope size)), so it means the same at every scope size.
            None: chosen from the data at every node, see ``dbscan_quantiles``.
        dbscan_min_samples: DBSCAN core-point neighbourhood size.
        dbscan_quantiles: with ``dbscan_eps`` None, the candidate radii are these quantiles of the
            node's k-distances (distance of each instance to its ``dbscan_min_samples``-th
            nearest neighbour), tried from the first; the first radius that gives two or more
            clusters of at least ``dbscan_min_samples`` instances splits the node (noise points
            join their nearest cluster), none: a factorized product.
        gtest_block: maximal contingency cells counted at once (memory bound of the G-tests).
        gtest_dtype: "float32" (fast, exact counts below 2**24) or "float64".
        class_split: split the root on the class variable (``class_var`` of :func:`learn_spn`):
            a sum over the classes, weighted by their frequencies, of ``Indicator(class) x
            LearnSPN(that class's instances, other variables)`` -- a class-conditional model
            P(x | y) P(y), as the original program's per-class SPNs, inside one joint graph.
        threads: torch / BLAS / OpenMP threads while learning (restored afterwards); the blocks
            are small, and on a shared 2-core machine one thread is several times faster than two.
        min_instances_fraction: size control that scales with the data: a node with fewer than
            ``max(min_instances, ceil(min_instances_fraction * n))`` instances is factorized,
            ``n`` the rows given to :func:`learn_spn` (0: off). The network then stops growing
            with ``n`` roughly like ``1 / fraction`` leaves of the recursion.
        max_edges: cap on the graph's edges (None: no cap). Pending nodes are expanded largest
            first (most instances); a split that could push the finished graph past the cap
            (its children counted as factorized products) is replaced by a factorized product,
            so the graph never has more than ``max_edges`` edges.
        max_sum_nodes: cap on the number of sum nodes (None: no cap); with it reached, nodes are
            factorized instead of clustered (also largest first).
    """

    clustering: str = "kmeans"
    pvalue: float = 0.01
    min_instances: int = 50
    max_depth: int | None = None
    smoothing: float = 1.0
    kmeans_clusters: int = 2
    kmeans_n_init: int = 2
    kmeans_max_iter: int = 100
    dbscan_eps: Optional[float] = 0.2
    dbscan_min_samples: int = 5
    dbscan_quantiles: Any = (0.5, 0.3, 0.15)
    gtest_block: int = 1 << 24
    gtest_dtype: str = "float32"
    class_split: bool = False
    threads: int = 1
    min_instances_fraction: float = 0.0
    max_edges: Optional[int] = None
    max_sum_nodes: Optional[int] = None

    def __post_init__(self) -> None:
        if self.clustering not in ("kmeans", "dbscan"):
            raise ValueError(f"LearnSPNConfig.clustering must be 'kmeans' or 'dbscan', got {self.clustering!r}")
        if not 0.0 < self.pvalue < 1.0:
            raise ValueError(f"LearnSPNConfig.pvalue must lie in (0, 1), got {self.pvalue}")
        if self.min_instances < 1:
            raise ValueError(f"LearnSPNConfig.min_instances must be >= 1, got {self.min_instances}")
        if self.max_depth is not None and self.max_depth < 0:
            raise ValueError(f"LearnSPNConfig.max_depth must be >= 0 or None, got {self.max_depth}")
        if not self.smoothing >= 0.0:
            raise ValueError(f"LearnSPNConfig.smoothing must be >= 0, got {self.smoothing}")
        if self.kmeans_clusters < 2:
            raise ValueError(f"LearnSPNConfig.kmeans_clusters must be >= 2, got {self.kmeans_clusters}")
        if self.kmeans_n_init < 1 or self.kmeans_max_iter < 1:
            raise ValueError("LearnSPNConfig.kmeans_n_init and kmeans_max_iter must be >= 1")
        if self.dbscan_eps is not None and not self.dbscan_eps > 0.0:
            raise ValueError(f"LearnSPNConfig.dbscan_eps must be > 0 or None (from the data), got {self.dbscan_eps}")
        q = self.dbscan_quantiles
        if not (isinstance(q, (list, tuple)) and len(q) >= 1 and all(isinstance(v, (int, float)) and 0 < v <= 1 for v in q)):
            raise ValueError(f"LearnSPNConfig.dbscan_quantiles must be a non-empty list of numbers in (0, 1], got {q!r}")
        object.__setattr__(self, "dbscan_quantiles", tuple(float(v) for v in q))
        if self.dbscan_min_samples < 1:
            raise ValueError(f"LearnSPNConfig.dbscan_min_samples must be >= 1, got {self.dbscan_min_samples}")
        if self.gtest_block < 1:
            raise ValueError(f"LearnSPNConfig.gtest_block must be >= 1, got {self.gtest_block}")
        if self.threads < 1:
            raise ValueError(f"LearnSPNConfig.threads must be >= 1, got {self.threads}")
        if isinstance(self.min_instances_fraction, bool) or not 0.0 <= self.min_instances_fraction < 1.0:
            raise ValueError(f"LearnSPNConfig.min_instances_fraction must lie in [0, 1), got {self.min_instances_fraction!r}")
        for name in ("max_edges", "max_sum_nodes"):
            cap = getattr(self, name)
            if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 1):
                raise ValueError(f"LearnSPNConfig.{name} must be an integer >= 1 or None (no cap), got {cap!r}")
        if self.gtest_dtype not in _DTYPES:
            raise ValueError(f"LearnSPNConfig.gtest_dtype must be 'float32' or 'float64', got {self.gtest_dtype!r}")


def factorized_leaves(x: np.ndarray, scope: np.ndarray, num_categories: np.ndarray,
                      smoothing: float) -> list[Categorical]:
    """Smoothed categorical leaves of the columns ``scope`` of ``x (n, v)``, one per variable."""
    k = num_categories[scope]
    kmax = int(k.max())
    xs = x[:, scope]
    codes = xs + (np.arange(scope.size) * kmax)[None, :]
    counts = np.bincount(codes.ravel(), minlength=scope.size * kmax).reshape(scope.size, kmax).astype(np.float64)
    valid = np.arange(kmax)[None, :] < k[:, None]
    probs = np.where(valid, counts + smoothing, 0.0)
    total = probs.sum(1, keepdims=True)
    probs = np.where(total > 0, probs / np.where(total > 0, total, 1.0), valid / k[:, None])
    return [Categorical(int(v), probs[j, : k[j]]) for j, v in enumerate(scope)]


def _factorized(x: np.ndarray, scope: np.ndarray, k: np.ndarray, smoothing: float) -> Node:
    leaves = factorized_leaves(x, scope, k, smoothing)
    return leaves[0] if len(leaves) == 1 else Product(list(leaves))


def _cluster(xs: np.ndarray, scale: np.ndarray, cfg: LearnSPNConfig, seed: int) -> np.ndarray:
    """Cluster labels ``(n,)`` in ``0..c-1`` of the rows of ``xs (n, s)``; one label means no split."""
    n = xs.shape[0]
    if n < 2 or not np.any(xs != xs[:1]):
        return np.zeros(n, dtype=np.int64)
    z = xs * scale[None, :]
    if cfg.clustering == "kmeans":
        if n < cfg.kmeans_clusters:
            return np.zeros(n, dtype=np.int64)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            km = KMeans(cfg.kmeans_clusters, n_init=cfg.kmeans_n_init, max_iter=cfg.kmeans_max_iter,
                        random_state=seed)
            labels = km.fit_predict(z)
    else:
        labels = _dbscan(z, cfg)
        core = labels >= 0
        if not core.any():
            return np.zeros(n, dtype=np.int64)
        noise = ~core
        if noise.any():  # a noise point joins the cluster of its nearest clustered point
            d = torch.cdist(torch.from_numpy(z[noise]), torch.from_numpy(z[core]))
            labels[noise] = labels[core][d.argmin(1).numpy()]
    _, labels = np.unique(labels, return_inverse=True)
    return labels.astype(np.int64)


def k_distances(z: np.ndarray, k: int) -> np.ndarray:
    """``(n,)`` Euclidean distance of every row of ``z (n, s)`` to its ``k``-th nearest other row."""
    d = torch.cdist(torch.from_numpy(z), torch.from_numpy(z))
    k = min(k, z.shape[0] - 1)
    return torch.kthvalue(d, k + 1, dim=1).values.numpy()  # the 1st smallest is the row itself (0)


def _dbscan(z: np.ndarray, cfg: LearnSPNConfig) -> np.ndarray:
    """DBSCAN labels (-1: noise) with the configured radius, or with the first data-driven radius
    (a quantile of the k-distances) that yields two or more clusters of ``min_samples`` rows."""
    if cfg.dbscan_eps is not None:
        return DBSCAN(eps=cfg.dbscan_eps * np.sqrt(z.shape[1]), min_samples=cfg.dbscan_min_samples).fit_predict(z)
    kd = k_distances(z, cfg.dbscan_min_samples)
    labels = np.full(z.shape[0], -1, dtype=np.int64)
    for q in cfg.dbscan_quantiles:
        eps = float(np.quantile(kd, q))
        if eps <= 0:
            continue
        labels = DBSCAN(eps=eps, min_samples=cfg.dbscan_min_samples).fit_predict(z)
        sizes = np.bincount(labels[labels >= 0]) if (labels >= 0).any() else np.zeros(0, dtype=np.int64)
        if int((sizes >= cfg.dbscan_min_samples).sum()) >= 2:
            return labels
    return np.zeros(z.shape[0], dtype=np.int64)  # no radius splits: one cluster


@contextmanager
def limited_threads(threads: int) -> Iterator[None]:
    """Run a block with ``threads`` torch and native (BLAS/OpenMP) threads."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with threadpool_limits(threads):
            yield
    finally:
        torch.set_num_threads(before)


def learn_spn(data: np.ndarray, num_categories: Sequence[int] | np.ndarray | None = None,
              config: LearnSPNConfig | None = None, seed: int = 0, progress: bool = False,
              class_var: int | None = None) -> LearnResult:
    """Learn an SPN over categorical ``data (n, num_vars)`` with LearnSPN.

    Args:
        data: integer codes, column ``j`` in ``0..num_categories[j]-1``.
        num_categories: ``(num_vars,)`` category counts (None: ``max + 1`` of each column).
        config: options; defaults to ``LearnSPNConfig()``.
        seed: seeds every clustering; equal seeds give equal graphs.
        progress: show a tqdm bar of nodes built and depth.
        class_var: the class column, needed by ``config.class_split``.
    Returns:
        a :class:`LearnResult` whose graph has ``num_vars`` variables.
    """
    cfg = config or LearnSPNConfig()
    with limited_threads(cfg.threads):
        return _learn_spn(data, num_categories, cfg, seed, progress, class_var)


def _factorized_edges(scope_size: int) -> int:
    """Edges of the factorized product over ``scope_size`` variables (a lone leaf has none)."""
    return scope_size if scope_size > 1 else 0


class _Frontier:
    """Pending tasks ``(rows, scope, ...)``: a stack (depth first, the learner's own order) or,
    under a size cap, a heap popping the task with the most instances first, so the budget goes
    to the nodes with the most data. ``reserved``: edges the pending tasks need at the least
    (each factorized)."""

    def __init__(self, largest_first: bool) -> None:
        self.largest_first = largest_first
        self.items: list = []
        self.pushed = 0
        self.reserved = 0

    def append(self, task: tuple) -> None:
        self.reserved += _factorized_edges(task[1].size)
        if self.largest_first:
            heapq.heappush(self.items, (-task[0].size, self.pushed, task))
        else:
            self.items.append(task)
        self.pushed += 1

    def pop(self) -> tuple:
        task = heapq.heappop(self.items)[2] if self.largest_first else self.items.pop()
        self.reserved -= _factorized_edges(task[1].size)
        return task

    def __len__(self) -> int:
        return len(self.items)


def _class_split(x: np.ndarray, k: np.ndarray, class_var: int, stack: _Frontier) -> Node:
    """Root sum over the classes present; pushes one LearnSPN task per class onto ``stack``."""
    labels = x[:, class_var]
    classes = [c for c in range(int(k[class_var])) if np.any(labels == c)]
    if len(classes) < 2:
        raise StructureInputError(f"class_split: column {class_var} holds a single class {classes}")
    others = np.delete(np.arange(x.shape[1]), class_var)
    products, sizes = [], []
    for c in classes:
        rows = np.flatnonzero(labels == c)
        prod = Product([Indicator(class_var, c, int(k[class_var])), None])  # type: ignore[list-item]
        stack.append((rows, others, 1, prod, 1, False))
        products.append(prod)
        sizes.append(rows.size)
    return Sum(products, np.asarray(sizes, dtype=np.float64) / labels.size)


def _learn_spn(data: np.ndarray, num_categories: Sequence[int] | np.ndarray | None, cfg: LearnSPNConfig,
               seed: int, progress: bool, class_var: int | None = None) -> LearnResult:
    start = time.perf_counter()
    x, k = check_categorical(data, num_categories)
    n, v = x.shape
    if cfg.clustering == "kmeans" and n < cfg.kmeans_clusters and n >= cfg.min_instances:
        raise StructureInputError(f"data has {n} instance(s), fewer than the {cfg.kmeans_clusters} k-means clusters")
    xt = torch.from_numpy(x)
    scale = np.where(k > 1, 1.0 / np.maximum(k - 1, 1), 0.0)
    critical = torch.from_numpy(chi2_critical(cfg.pvalue, int((k.max() - 1) ** 2)))
    dtype = _DTYPES[cfg.gtest_dtype]
    rng = np.random.default_rng(seed)
    counter = GTestCounter()
    counts = {"clusterings": 0, "single_cluster": 0, "factorized": 0, "product_splits": 0, "size_capped": 0}
    min_instances = max(cfg.min_instances, math.ceil(cfg.min_instances_fraction * n))
    cap = cfg.max_edges if cfg.max_edges is not None else math.inf
    sum_cap = cfg.max_sum_nodes if cfg.max_sum_nodes is not None else math.inf
    min_clusters = cfg.kmeans_clusters if cfg.clustering == "kmeans" else 2
    bar = _progress(progress)
    root: list[Node] = []
    # task: rows, scope (global var ids), depth, parent, child slot, skip the independence test
    stack = _Frontier(largest_first=cfg.max_edges is not None or cfg.max_sum_nodes is not None)
    if cfg.class_split:
        if class_var is None or not 0 <= class_var < v:
            raise StructureInputError(f"class_split needs class_var, a column index below {v}; got {class_var!r}")
        root.append(_class_split(x, k, class_var, stack))
        built = len(root[0].children) + sum(len(c.children) for c in root[0].children)  # edges of finished nodes
    else:
        stack.append((np.arange(n), np.arange(v), 0, None, 0, False))
        built = int(v == 1)  # a lone leaf gets a product above it
    if built + stack.reserved > cap:
        raise StructureInputError(f"max_edges={cfg.max_edges} is below the {built + stack.reserved} edges of the fully "
                                  f"factorized model of these {v} variables; raise structure.max_edges")
    num_sums = 0
    max_depth = 0
    while stack:
        rows, scope, depth, parent, slot, skip_test = stack.pop()
        max_depth = max(max_depth, depth)
        node: Node | None = None
        children: list[tuple[np.ndarray, np.ndarray]] = []
        child_skip = False
        spent = built + stack.reserved  # edges the graph will have at the least without this node
        if scope.size == 1 or rows.size < min_instances or (cfg.max_depth is not None and depth >= cfg.max_depth):
            node = _factorized(x[rows], scope, k, cfg.smoothing)
            counts["factorized"] += scope.size > 1
        else:
            comps = [torch.zeros(1)] if skip_test else connected_components(
                xt[torch.from_numpy(rows)][:, torch.from_numpy(scope)], int(k[scope].max()), critical,
                cfg.gtest_block, dtype, counter,
            )
            product_cost = len(comps) + sum(_factorized_edges(c.numel()) for c in comps)
            # a sum of at least min_clusters children, each at least a factorized product
            sum_fits = num_sums < sum_cap and spent + min_clusters * (1 + scope.size) <= cap
            if len(comps) > 1 and spent + product_cost <= cap:
                counts["product_splits"] += 1
                node = Product([None] * len(comps))  # type: ignore[list-item]
                children = [(rows, scope[c.numpy()]) for c in comps]
                child_skip = True
            elif len(comps) > 1 or not sum_fits:
                counts["size_capped"] += 1
                counts["factorized"] += 1
                node = _factorized(x[rows], scope, k, cfg.smoothing)
            else:
                counts["clusterings"] += 1
                labels = _cluster(x[np.ix_(rows, scope)].astype(np.float64), scale[scope], cfg,
                                  int(rng.integers(2**31 - 1)))
                sizes = np.bincount(labels)
                capped = sizes.size >= 2 and spent + sizes.size * (1 + scope.size) > cap
                counts["size_capped"] += capped
                if sizes.size < 2 or capped:
                    counts["single_cluster"] += not capped
                    counts["factorized"] += 1
                    node = _factorized(x[rows], scope, k, cfg.smoothing)
                else:
                    num_sums += 1
                    node = Sum([None] * sizes.size, sizes / rows.size)  # type: ignore[list-item]
                    children = [(rows[labels == c], scope) for c in range(sizes.size)]
        built += len(node.children) if isinstance(node, (Sum, Product)) else 0
        if parent is None:
            root.append(node)
        else:
            parent.children[slot] = node
        for i in range(len(children) - 1, -1, -1):
            stack.append((children[i][0], children[i][1], depth + 1, node, i, child_skip))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(depth=max_depth, refresh=False)
    if bar is not None:
        bar.close()
    graph = Graph(root[0] if not isinstance(root[0], Categorical) else Product([root[0]]), num_vars=v)
    graph.validate()
    seconds = time.perf_counter() - start
    stats = graph.stats().as_dict()
    stats.update(learn_seconds=seconds, min_instances_used=min_instances, gtests_run=counter.pairs_tested, gtests_pruned=counter.pairs_pruned,
                 gtest_blocks=counter.blocks, **counts)
    return LearnResult(graph, seconds, stats)


def _progress(enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(desc="LearnSPN", unit=" nodes")
