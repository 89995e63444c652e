"""The clustering architecture of Dennis & Ventura (2012), and its one-SPN-per-class classifier.

A region graph is grown top-down: (optionally) k-means splits the instances into clusters;
for each cluster, every region is split in two by 2-means over its *variables* (each variable
described by its values on the cluster's instances). A proposed child whose scope is similar
enough (Jaccard >= ``similarity``) to an existing region inside the parent is replaced by that
region (and its sibling by the rest of the parent), so regions are shared across clusters.
Each region holds ``sums_per_region`` sum nodes (the root region one), each partition
``(R1, R2)`` one product per pair of their nodes, and every sum of a region connects to all
products of all of its partitions. A one-pixel region holds ``gaussians_per_pixel`` Gaussians
fitted to equal-count quantile bins of that pixel's values. Sum weights start random
(Dennis & Ventura's "s" variant) and normalized.

With labels, one such SPN is learned per class on that class's instances and they are joined
into one graph: ``Sum_y P(y) * Product(Indicator(class_var = y), SPN_y)``, class last, so
``CompiledSPN.class_log_posterior`` gives argmax_y P(x|y) P(y) normalized across classes.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from sklearn.cluster import KMeans

from spn_torch.graph import Gaussian, Graph, Indicator, Node, Product, Sum
from spn_torch.structure.learnspn import LearnResult, limited_threads
from spn_torch.structure.validation import (
    StructureInputError, check_enough_instances, check_labels, check_matrix,
)


@dataclass(frozen=True)
class ClusterArchConfig:
    """Options of :func:`learn_cluster_architecture` (see docs/structure.md).

    Attributes:
        instance_clusters: k-means clusters of the instances before the region splits (1: none).
        sums_per_region: sum nodes of every non-root, multi-variable region.
        gaussians_per_pixel: Gaussian leaves of every one-variable region.
        similarity: Jaccard similarity at which an existing region is reused.
        weight_init: "random" (uniform(0,1) then normalized) or "uniform".
        min_std: floor of a Gaussian's std, as a fraction of the data's value range.
        kmeans_n_init: restarts of the instance k-means.
        split_iters: Lloyd iterations of the variable 2-means.
        threads: torch / BLAS / OpenMP threads while learning (see ``LearnSPNConfig.threads``).
    """

    instance_clusters: int = 1
    sums_per_region: int = 4
    gaussians_per_pixel: int = 4
    similarity: float = 0.975
    weight_init: str = "random"
    min_std: float = 0.1
    kmeans_n_init: int = 3
    split_iters: int = 10
    threads: int = 1

    def __post_init__(self) -> None:
        for name in ("instance_clusters", "sums_per_region", "gaussians_per_pixel", "kmeans_n_init", "split_iters",
                     "threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ClusterArchConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.similarity <= 1.0:
            raise ValueError(f"ClusterArchConfig.similarity must lie in (0, 1], got {self.similarity}")
        if self.weight_init not in ("random", "uniform"):
            raise ValueError(f"ClusterArchConfig.weight_init must be 'random' or 'uniform', got {self.weight_init!r}")
        if not self.min_std > 0.0:
            raise ValueError(f"ClusterArchConfig.min_std must be > 0, got {self.min_std}")


def _two_means(vectors: np.ndarray, rng: np.random.Generator, iters: int) -> np.ndarray:
    """Bool ``(m,)`` side of each row of ``vectors (m, d)`` after 2-means (k-means++ start).

    A tiny dedicated Lloyd loop: one region split is a few small matrix products, far cheaper
    than a scikit-learn ``KMeans`` call, and the architecture makes thousands of them. Both sides
    are non-empty: a degenerate split (identical vectors) cuts the rows in half.
    """
    m = vectors.shape[0]
    sq = np.einsum("ij,ij->i", vectors, vectors)
    first = int(rng.integers(m))
    d0 = sq + sq[first] - 2 * vectors @ vectors[first]
    if d0.max() <= 1e-12:
        side = np.zeros(m, dtype=bool)
        side[m // 2:] = True
        return side
    second = int(rng.choice(m, p=np.maximum(d0, 0) / np.maximum(d0, 0).sum()))
    centers = vectors[[first, second]]
    side = np.zeros(m, dtype=bool)
    for _ in range(iters):
        dist = sq[:, None] + np.einsum("ij,ij->i", centers, centers)[None, :] - 2 * vectors @ centers.T
        new = dist[:, 1] < dist[:, 0]
        if new.all() or not new.any():
            order = np.argsort(dist[:, 1] - dist[:, 0])
            new = np.zeros(m, dtype=bool)
            new[order[: m // 2]] = True
        if np.array_equal(new, side):
            break
        side = new
        centers = np.stack([vectors[~side].mean(0), vectors[side].mean(0)])
    return side


class RegionGraph:
    """Regions (variable sets) and their partitions, grown by :meth:`grow`."""

    def __init__(self, num_vars: int, similarity: float) -> None:
        self.scopes: list[np.ndarray] = []  # sorted variable ids
        self.index: dict[bytes, int] = {}
        self.partitions: list[list[tuple[int, int]]] = []
        self.similarity = similarity
        self.num_vars = num_vars
        # regions large enough that a Jaccard >= similarity match need not be exact
        self.fuzzy_min = int(np.ceil(1.0 / max(1e-9, 1.0 - similarity))) if similarity < 1 else 1 << 62
        self.fuzzy: list[int] = []

    def region(self, scope: np.ndarray) -> tuple[int, bool]:
        """Id of the region with exactly this scope (created if new) and whether it is new."""
        key = scope.astype(np.int64).tobytes()
        rid = self.index.get(key)
        if rid is not None:
            return rid, False
        rid = len(self.scopes)
        self.scopes.append(scope)
        self.index[key] = rid
        self.partitions.append([])
        if scope.size >= self.fuzzy_min:
            self.fuzzy.append(rid)
        return rid, True

    def similar(self, proposal: np.ndarray, parent: np.ndarray) -> int | None:
        """An existing region inside ``parent`` (proper subset) most similar to ``proposal``, if similar enough."""
        if proposal.size < self.fuzzy_min:
            return None
        best, best_sim = None, self.similarity
        for rid in self.fuzzy:
            s = self.scopes[rid]
            if s.size >= parent.size or not (self.similarity * proposal.size <= s.size <= proposal.size / self.similarity):
                continue
            inter = np.intersect1d(s, proposal, assume_unique=True).size
            sim = inter / (s.size + proposal.size - inter)
            if sim >= best_sim and np.isin(s, parent, assume_unique=True).all():
                best, best_sim = rid, sim
        return best

    def grow(self, data: np.ndarray, root: int, rng: np.random.Generator, iters: int, bar=None) -> None:
        """Split regions top-down on the instances ``data (n, num_vars)`` (explicit stack);
        ``bar`` (tqdm) ticks once per region split."""
        stack = [root]
        while stack:
            rid = stack.pop()
            scope = self.scopes[rid]
            if scope.size < 2:
                continue
            if bar is not None:
                bar.update(1)
            if scope.size == 2:
                a, b = scope[:1], scope[1:]
            else:
                side = _two_means(data[:, scope].T, rng, iters)
                a, b = scope[~side], scope[side]
                match = self.similar(a, scope)
                if match is None:
                    match = self.similar(b, scope)
                if match is not None:
                    a = self.scopes[match]
                    b = np.setdiff1d(scope, a, assume_unique=True)
            ra, new_a = self.region(a)
            rb, new_b = self.region(b)
            pair = (min(ra, rb), max(ra, rb))
            if pair not in self.partitions[rid]:
                self.partitions[rid].append(pair)
            stack.extend(r for r, new in ((rb, new_b), (ra, new_a)) if new)


def _gaussian_params(data: np.ndarray, g: int, min_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Means and stds ``(num_vars, g)`` of equal-count quantile bins of each column of ``data (n, v)``."""
    n = data.shape[0]
    srt = np.sort(data, axis=0)
    edges = np.linspace(0, n, g + 1).round().astype(np.int64)
    mean = np.empty((data.shape[1], g))
    std = np.empty((data.shape[1], g))
    for i in range(g):  # over the few bins, not pixels
        chunk = srt[edges[i]: max(edges[i + 1], edges[i] + 1)]
        mean[:, i] = chunk.mean(0)
        std[:, i] = chunk.std(0)
    return mean, np.maximum(std, min_std)


def _weights(k: int, cfg: ClusterArchConfig, rng: np.random.Generator) -> np.ndarray:
    w = rng.uniform(0.05, 1.0, k) if cfg.weight_init == "random" else np.ones(k)
    return w / w.sum()


def _build(regions: RegionGraph, root: int, data: np.ndarray, cfg: ClusterArchConfig,
           rng: np.random.Generator, std_floor: float, bar=None) -> Node:
    """Node graph of a region graph; regions are visited by increasing size (children first);
    ``bar`` (tqdm) ticks once per region."""
    mean, std = _gaussian_params(data, cfg.gaussians_per_pixel, std_floor)
    nodes: dict[int, list[Node]] = {}
    order = sorted(range(len(regions.scopes)), key=lambda r: regions.scopes[r].size)
    for rid in order:
        scope = regions.scopes[rid]
        if bar is not None:
            bar.update(1)
        if scope.size == 1:
            v = int(scope[0])
            nodes[rid] = [Gaussian(v, float(m), float(s)) for m, s in zip(mean[v], std[v])]
            if rid == root:
                return Sum(list(nodes[rid]), _weights(len(nodes[rid]), cfg, rng))
            continue
        if not regions.partitions[rid]:
            continue  # unreachable region (never split because it was reused elsewhere)
        prods: list[Node] = [Product([x, y]) for ra, rb in regions.partitions[rid]
                             for x in nodes[ra] for y in nodes[rb]]
        count = 1 if rid == root else cfg.sums_per_region
        nodes[rid] = [Sum(list(prods), _weights(len(prods), cfg, rng)) for _ in range(count)]
    return nodes[root][0]


def _learn_one(data: np.ndarray, cfg: ClusterArchConfig, rng: np.random.Generator, std_floor: float,
               what: str, bar=None) -> tuple[Node, int, int]:
    """Root node of one SPN over all columns of ``data (n, v)``, with region and partition counts."""
    n, v = data.shape
    check_enough_instances(n, cfg.instance_clusters, what)
    check_enough_instances(n, cfg.gaussians_per_pixel, f"{what} (gaussians_per_pixel)")
    regions = RegionGraph(v, cfg.similarity)
    root, _ = regions.region(np.arange(v))
    if cfg.instance_clusters > 1:
        labels = KMeans(cfg.instance_clusters, n_init=cfg.kmeans_n_init,
                        random_state=int(rng.integers(2**31 - 1))).fit_predict(data)
    else:
        labels = np.zeros(n, dtype=np.int64)
    for c in range(cfg.instance_clusters):
        rows = labels == c
        if rows.sum() == 0:
            continue
        if bar is not None:
            bar.set_description_str(f"clusterarch {what}: splitting regions (cluster {c + 1}/{cfg.instance_clusters})")
        regions.grow(data[rows], root, rng, cfg.split_iters, bar)  # each cluster re-splits the root
    if bar is not None:
        bar.set_description_str(f"clusterarch {what}: building nodes")
    node = _build(regions, root, data, cfg, rng, std_floor, bar)
    return node, len(regions.scopes), sum(map(len, regions.partitions))


def _progress_bar(enabled: bool, spns: int, clusters: int, num_vars: int):
    """A tqdm bar over region splits and builds: at most ``clusters * (v - 1)`` splits and
    ``2 v - 1`` regions per SPN; None when not ``enabled``."""
    if not enabled:
        return None
    from tqdm.auto import tqdm

    per_spn = clusters * max(num_vars - 1, 0) + max(2 * num_vars - 1, 1)
    return tqdm(total=spns * per_spn, desc="clusterarch", unit=" regions", file=sys.stderr)


def learn_cluster_architecture(data: np.ndarray, labels: np.ndarray | None = None, num_classes: int | None = None,
                               config: ClusterArchConfig | None = None, seed: int = 0,
                               progress: bool = False) -> LearnResult:
    """Learn a Dennis & Ventura clustering architecture.

    Args:
        data: ``(n, num_vars)`` numeric values (pixels).
        labels: ``(n,)`` class ids in ``0..num_classes-1``, or None for a plain density model.
        num_classes: number of classes (needed with labels).
        config: options; defaults to ``ClusterArchConfig()``.
        seed: seeds the clusterings and the random weights.
        progress: a tqdm bar (stderr) over the regions split and built, per class.
    Returns:
        a :class:`LearnResult`; with labels its graph has ``num_vars + 1`` variables, the class
        being the last one (an indicator leaf per class), otherwise ``num_vars``.
    """
    cfg = config or ClusterArchConfig()
    with limited_threads(cfg.threads):
        return _learn(data, labels, num_classes, cfg, seed, progress)


def _learn(data: np.ndarray, labels: np.ndarray | None, num_classes: int | None, cfg: ClusterArchConfig,
           seed: int, progress: bool) -> LearnResult:
    start = time.perf_counter()
    x = check_matrix(data).astype(np.float64)
    n, v = x.shape
    value_range = float(x.max() - x.min())
    std_floor = cfg.min_std * (value_range if value_range > 0 else 1.0)
    rng = np.random.default_rng(seed)
    regions = partitions = 0
    bar = _progress_bar(progress, (1 if labels is None else num_classes or 1), cfg.instance_clusters, v)
    if labels is None:
        root, regions, partitions = _learn_one(x, cfg, rng, std_floor, "data", bar)
        if not isinstance(root, (Sum, Product)):
            root = Product([root])
        num_vars = v
    else:
        if num_classes is None:
            raise StructureInputError("num_classes is required when labels are given")
        y = check_labels(labels, n, num_classes)
        children: list[Node] = []
        for c in range(num_classes):
            node, r, p = _learn_one(x[y == c], cfg, rng, std_floor, f"class {c + 1}/{num_classes}", bar)
            regions, partitions = regions + r, partitions + p
            children.append(Product([Indicator(v, c, num_classes, name=f"class={c}"), node]))
        prior = np.bincount(y, minlength=num_classes) / n
        root = Sum(children, prior, name="class prior")
        num_vars = v + 1
    if bar is not None:
        bar.set_description_str("clusterarch: validating the graph")
    graph = Graph(root, num_vars=num_vars)
    graph.validate()
    if bar is not None:
        bar.total = bar.n  # the split count was an upper bound (regions reused across clusters)
        bar.set_description_str("clusterarch")
        bar.close()
    seconds = time.perf_counter() - start
    stats = graph.stats().as_dict()
    stats.update(learn_seconds=seconds, regions=regions, partitions=partitions)
    return LearnResult(graph, seconds, stats)
