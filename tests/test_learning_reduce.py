"""The reduced network over sum-free blocks gives the full network's values, counts and training."""

from __future__ import annotations

import pytest
import torch

from spn_torch import compile_spn
from spn_torch.learning import WeightLearningConfig, evaluate, hard_counts, soft_objective, train_weights
from spn_torch.learning.model import FullModel, ReducedModel
from spn_torch.graph import Categorical, Graph, Indicator, Product, Sum
from spn_torch.learning import train as train_module
from spn_torch.learning.reduce import reduce_network, reduced_edges
from spn_torch.learning.train import make_model
from spn_factory import correlated_problem, random_spn
from spn_torch.learning.weights import all_weights

CATS = [3, 2, 3, 2, 2, 3]


def setup(seed):
    spn = compile_spn(random_spn(CATS, seed, depth=3), torch.float64)
    torch.manual_seed(seed)
    x = spn.sample(torch.full((40, spn.num_vars), -1.0)).long()
    red = reduce_network(spn, 0)
    return spn, x, ReducedModel(spn, red, 0, 3)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("disc", [False, True])
def test_reduced_objectives_and_counts_match_full(seed, disc):
    spn, x, model = setup(seed)
    data = model.prepare(x)
    assert model.net.num_edges() < spn.num_edges()
    torch.testing.assert_close(model.objective(data, disc), soft_objective(spn, x, 0, 3, disc))
    want = torch.cat([c.reshape(-1) for c in hard_counts(spn, x, 0, 3, disc)])
    got = torch.zeros_like(want)
    for c, idx in zip(model.counts(data, disc), model.red.weight_map):
        got[idx[idx >= 0]] = c[idx >= 0]
    torch.testing.assert_close(got, want)
    full = FullModel(spn, 0, 3).evaluate(x)
    for k, v in model.evaluate(data).items():
        assert v == pytest.approx(full[k], abs=1e-9)


def test_weight_round_trip():
    spn, x, model = setup(3)
    with torch.no_grad():
        for m in model.net.sum_layers():
            m.log_weights.add_(torch.rand_like(m.log_weights))
    model.finish()
    model.red.pull_weights(spn)
    data = model.prepare(x)
    torch.testing.assert_close(model.objective(data, True), soft_objective(spn, x, 0, 3, True))


@pytest.mark.parametrize("method", ["g", "d", "hg", "hd", "em"])
def test_training_with_and_without_reduction_agrees(method, monkeypatch):
    graph, x = correlated_problem(200, seed=3)
    # sums right above the leaves: the reduction would not pay, so make_model is told it does
    monkeypatch.setattr(train_module, "reduction_pays", lambda spn, num_classes: True)
    results = []
    for reduce in (True, False):
        spn = compile_spn(graph, torch.float64)
        cfg = WeightLearningConfig(method=method, lr=3e-3, epochs=2, batch_size=40, reduce=reduce)
        assert isinstance(make_model(spn, 0, 2, cfg), ReducedModel if reduce else FullModel)
        spn, hist = train_weights(spn, x, 0, 2, cfg)
        results.append((all_weights(spn), hist))
    (wa, ha), (wb, hb) = results
    for a, b in zip(wa, wb):
        torch.testing.assert_close(a, b)
    assert ha.train_cll == pytest.approx(hb.train_cll, abs=1e-9)
    assert ha.train_acc == hb.train_acc
    assert evaluate(spn, x, 0, 2)["cll"] == pytest.approx(hb.train_cll[-1], abs=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reduced_edges_counts_the_reduced_network(seed):
    spn = compile_spn(random_spn(CATS, seed, depth=3), torch.float64)
    assert reduced_edges(spn) == reduce_network(spn, 0).net.num_edges()
    graph, _ = correlated_problem(50, seed=seed)
    spn = compile_spn(graph, torch.float64)
    assert reduced_edges(spn) == reduce_network(spn, 0).net.num_edges()


def _class_split_graph(num_pixels: int) -> Graph:
    """A root sum over one big sum-free product per class (LearnSPN's shape)."""
    kids = [Product([Indicator(0, c, 2)] + [Categorical(v, [0.3 + 0.4 * c, 0.7 - 0.4 * c]) for v in range(1, num_pixels + 1)])
            for c in range(2)]
    return Graph(Sum(kids, [0.5, 0.5]), num_vars=num_pixels + 1)


def test_make_model_reduces_only_when_it_pays():
    cfg = WeightLearningConfig(method="hd")
    big_products = compile_spn(_class_split_graph(12), torch.float64)
    assert reduced_edges(big_products) == 2 and big_products.num_edges() == 28
    assert isinstance(make_model(big_products, 0, 2, cfg), ReducedModel)
    graph, _ = correlated_problem(50, seed=0)  # a sum above every leaf: reducing keeps every edge
    sums_on_leaves = compile_spn(graph, torch.float64)
    assert reduced_edges(sums_on_leaves) == sums_on_leaves.num_edges()
    assert isinstance(make_model(sums_on_leaves, 0, 2, cfg), FullModel)
    assert isinstance(make_model(big_products, 0, 2, cfg.with_(reduce=False)), FullModel)
