"""LearnSPN: planted structure, density estimation, determinism, bad input, digits classification."""

import dataclasses

import numpy as np
import pytest
import torch

from spn_torch import Categorical, Graph, Product, Sum, compile_spn
from spn_torch.structure import (
    LEARNERS, LearnSPNConfig, StructureInputError, learn_spn, learn_structure, register_learner,
)
from spn_torch.structure.learnspn import factorized_leaves


pytestmark = pytest.mark.usefixtures("one_thread")


def _loglik(graph: Graph, x: np.ndarray) -> float:
    spn = compile_spn(graph, torch.float64)
    with torch.no_grad():
        return float(spn(torch.from_numpy(x)).mean())


def _factorized_graph(x: np.ndarray, k: np.ndarray) -> Graph:
    return Graph(Product(list(factorized_leaves(x, np.arange(x.shape[1]), k, 1.0))), num_vars=x.shape[1])


def _planted(rng: np.random.Generator, n: int, blocks: list[int], k: int = 3) -> np.ndarray:
    cols = []
    for size in blocks:
        z = rng.integers(0, k, n)
        cols += [np.where(rng.random(n) < 0.15, rng.integers(0, k, n), z) for _ in range(size)]
    return np.stack(cols, 1)


def test_recovers_planted_independence() -> None:
    rng = np.random.default_rng(0)
    x = _planted(rng, 1000, [3, 4, 2, 1])
    res = learn_spn(x, [3] * 10, LearnSPNConfig(min_instances=100))
    root = res.graph.root
    assert isinstance(root, Product)
    scopes = sorted(sorted(s) for s in (res.graph.scopes()[res.graph.node_id(c)] for c in root.children))
    assert scopes == [[0, 1, 2], [3, 4, 5, 6], [7, 8], [9]]
    res.graph.validate(require_normalized=True)
    st = res.stats
    for key in ("nodes", "edges", "sums", "products", "leaves", "depth", "learn_seconds", "gtests_run"):
        assert key in st
    assert st["nodes"] == len(res.graph.nodes) and res.seconds > 0


def _true_spn(rng: np.random.Generator) -> Graph:
    def block(vars_: list[int]) -> Sum:
        kids = [Product([Categorical(v, rng.dirichlet(np.full(3, 0.5))) for v in vars_]) for _ in range(3)]
        return Sum(kids, rng.dirichlet(np.ones(3)))

    halves = [Product([block([0, 1, 2]), block([3, 4]), block([5, 6, 7])]),
              Product([block([0, 1]), block([2, 3, 4]), block([5, 6, 7])])]
    return Graph(Sum(halves, [0.4, 0.6]), num_vars=8)


def test_density_beats_factorized_and_nears_truth() -> None:
    rng = np.random.default_rng(1)
    true = _true_spn(rng)
    torch.manual_seed(0)
    x = compile_spn(true, torch.float64).sample(torch.full((4000, 8), -1.0)).long().numpy()
    train, test = x[:3000], x[3000:]
    k = np.full(8, 3)
    res = learn_spn(train, k, LearnSPNConfig(min_instances=100))
    learned, fact, ref = _loglik(res.graph, test), _loglik(_factorized_graph(train, k), test), _loglik(true, test)
    assert learned > fact + 0.1 * (ref - fact) and learned > fact + 0.05
    assert learned > ref - 0.5 * (ref - fact)


def test_deterministic_given_seed() -> None:
    rng = np.random.default_rng(2)
    x = _planted(rng, 400, [5, 5])
    a = learn_spn(x, [3] * 10, LearnSPNConfig(min_instances=20), seed=7)
    b = learn_spn(x, [3] * 10, LearnSPNConfig(min_instances=20), seed=7)
    assert a.graph.to_dict() == b.graph.to_dict()


def test_stop_rules_and_options() -> None:
    rng = np.random.default_rng(3)
    x = _planted(rng, 300, [6])
    flat = learn_spn(x, [3] * 6, LearnSPNConfig(min_instances=1000))
    assert flat.stats["sums"] == 0 and flat.stats["depth"] == 1
    shallow = learn_spn(x, [3] * 6, LearnSPNConfig(min_instances=5, max_depth=1))
    assert shallow.stats["depth"] <= 2
    db = learn_spn(x, [3] * 6, LearnSPNConfig(clustering="dbscan", min_instances=10, dbscan_eps=0.3))
    db.graph.validate(require_normalized=True)
    zero = learn_spn(x, [3] * 6, LearnSPNConfig(smoothing=0.0, min_instances=1000))
    zero.graph.validate()


def test_laplace_smoothing() -> None:
    x = np.array([[0], [0], [1]])
    leaf = factorized_leaves(x, np.array([0]), np.array([3]), 1.0)[0]
    assert np.allclose(leaf.probs, [3 / 6, 2 / 6, 1 / 6])


def test_constant_columns_and_duplicate_rows_are_fine() -> None:
    x = np.tile(np.array([[0, 1, 2, 1]]), (60, 1))
    x[::2, 1] = 0
    res = learn_spn(x, [3, 2, 3, 2], LearnSPNConfig(min_instances=5))
    res.graph.validate(require_normalized=True)
    same = learn_spn(np.ones((30, 3), dtype=int), [2, 2, 2], LearnSPNConfig(min_instances=2))
    assert np.isfinite(_loglik(same.graph, np.ones((2, 3), dtype=np.int64))).all()


@pytest.mark.parametrize("data, k, msg", [
    (np.array([[0.5, 1.0]]), [2, 2], "not an integer"),
    (np.array([[0, -1], [1, 0]]), [2, 2], "negative"),
    (np.array([[0, 2], [1, 0]]), [2, 2], "above the declared category count of variable 1"),
    (np.array([[0.0, np.nan]]), [2, 2], "NaN"),
    (np.zeros((0, 3), dtype=int), [2, 2, 2], "empty"),
    (np.zeros((4, 3), dtype=int), [2, 2], "num_categories has shape"),
])
def test_bad_input(data: np.ndarray, k: list[int], msg: str) -> None:
    with pytest.raises(StructureInputError, match=msg):
        learn_spn(data, k, LearnSPNConfig(min_instances=1))


def test_bad_config() -> None:
    with pytest.raises(ValueError, match="clustering"):
        LearnSPNConfig(clustering="spectral")
    with pytest.raises(ValueError, match="pvalue"):
        LearnSPNConfig(pvalue=1.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        LearnSPNConfig().pvalue = 0.1  # type: ignore[misc]


def test_registry_and_class_column() -> None:
    rng = np.random.default_rng(5)
    x = _planted(rng, 300, [3, 3])
    y = x[:, 0] % 2
    res = learn_structure("learnspn", x, num_categories=[3] * 6, labels=y, num_classes=2,
                          config=LearnSPNConfig(min_instances=50))
    assert res.graph.num_vars == 7
    post = compile_spn(res.graph).class_log_posterior(torch.from_numpy(np.c_[x, y]).float(), 6, 2)
    assert torch.allclose(post.exp().sum(1), torch.ones(len(x)), atol=1e-5)
    with pytest.raises(KeyError, match="unknown structure learner"):
        learn_structure("nope", x)
    register_learner("always_flat", lambda data, **kw: learn_spn(data, kw.get("num_categories"),
                                                                LearnSPNConfig(min_instances=10**9)))
    assert learn_structure("always_flat", x, num_categories=[3] * 6).stats["sums"] == 0
    del LEARNERS["always_flat"]


def _digits():
    from sklearn.datasets import load_digits

    x, y = load_digits(return_X_y=True)
    xq = np.minimum(x.astype(np.int64) * 4 // 17, 3)
    perm = np.random.default_rng(0).permutation(len(y))
    return xq[perm[:1300]], y[perm[:1300]], xq[perm[1300:]], y[perm[1300:]]


def naive_bayes_accuracy(xtr, ytr, xte, yte, k: int = 4, classes: int = 10) -> float:
    """Categorical naive Bayes with Laplace smoothing (the fully factorized baseline)."""
    onehot = np.eye(k)[xtr]  # (n, v, k)
    counts = np.stack([onehot[ytr == c].sum(0) for c in range(classes)]) + 1.0  # (classes, v, k)
    logp = np.log(counts / counts.sum(2, keepdims=True))
    prior = np.log(np.bincount(ytr, minlength=classes) / len(ytr))
    scores = prior[None, :] + np.take_along_axis(logp[None], xte[:, None, :, None], 3)[..., 0].sum(2)
    return float((scores.argmax(1) == yte).mean())


def test_digits_beats_naive_bayes() -> None:
    xtr, ytr, xte, yte = _digits()
    nb = naive_bayes_accuracy(xtr, ytr, xte, yte)
    res = learn_structure("learnspn", xtr, num_categories=[4] * 64, labels=ytr, num_classes=10,
                          config=LearnSPNConfig(min_instances=30))
    spn = compile_spn(res.graph, torch.float64)
    post = spn.class_log_posterior(torch.from_numpy(np.c_[xte, np.zeros(len(xte), int)]).double(), 64, 10)
    acc = float((post.argmax(1).numpy() == yte).mean())
    print(f"digits: learnspn {acc:.3f} naive bayes {nb:.3f}")
    assert acc > nb


def test_class_split_is_class_conditional() -> None:
    xtr, ytr, xte, yte = _digits()
    res = learn_structure("learnspn", xtr, num_categories=[4] * 64, labels=ytr, num_classes=10,
                          config=LearnSPNConfig(min_instances=30, class_split=True))
    root = res.graph.root
    assert isinstance(root, Sum) and len(root.children) == 10
    np.testing.assert_allclose(root.weights, np.bincount(ytr, minlength=10) / len(ytr))
    for y, prod in enumerate(root.children):
        assert prod.children[0].var == 64 and prod.children[0].value == y
    spn = compile_spn(res.graph, torch.float64)
    rows = torch.from_numpy(np.c_[xte, np.zeros(len(xte), int)]).double()
    post = spn.class_log_posterior(rows, 64, 10).exp()
    torch.testing.assert_close(post.sum(1), torch.ones(len(xte), dtype=torch.float64))
    acc = float((post.argmax(1).numpy() == yte).mean())
    assert acc > naive_bayes_accuracy(xtr, ytr, xte, yte)


def test_class_split_needs_the_class_column() -> None:
    x = np.random.default_rng(0).integers(0, 2, (40, 3))
    with pytest.raises(StructureInputError, match="class_split needs class_var"):
        learn_spn(x, [2, 2, 2], LearnSPNConfig(class_split=True))
    with pytest.raises(StructureInputError, match="single class"):
        learn_spn(np.c_[x[:, :2], np.zeros(40, int)], [2, 2, 2], LearnSPNConfig(class_split=True), class_var=2)


def test_dbscan_radius_from_the_data_splits_clustered_instances() -> None:
    from spn_torch.structure.learnspn import _cluster, _dbscan, k_distances

    rng = np.random.default_rng(4)
    z = np.concatenate([rng.normal(0.0, 0.05, (60, 8)), rng.normal(1.0, 0.05, (40, 8))])
    kd = k_distances(z, 5)
    assert kd.shape == (100,) and float(kd.max()) < 0.5  # neighbours lie within a cluster
    cfg = LearnSPNConfig(clustering="dbscan", dbscan_eps=None)
    core = _dbscan(z, cfg)
    assert len(set(core[core >= 0].tolist())) == 2  # the first quantile radius already splits
    labels = _cluster(z, np.ones(8), cfg, 0)  # noise points join their nearest cluster
    assert sorted(np.bincount(labels).tolist()) == [40, 60]
    assert len(set(labels[:60].tolist())) == 1 and len(set(labels[60:].tolist())) == 1
    # one blob: no radius splits it -> a single cluster
    blob = rng.normal(0.0, 0.05, (80, 8))
    assert (_dbscan(blob, LearnSPNConfig(clustering="dbscan", dbscan_eps=None)) == 0).all()
    with pytest.raises(ValueError, match="dbscan_quantiles"):
        LearnSPNConfig(dbscan_eps=None, dbscan_quantiles=[0.0])
