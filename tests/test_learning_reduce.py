"""The reduced network over sum-free blocks gives the full network's values, counts and training."""

from __future__ import annotations

import pytest
import torch

from spn_torch import compile_spn
from spn_torch.learning import WeightLearningConfig, evaluate, hard_counts, soft_objective, train_weights
from spn_torch.learning.model import FullModel, ReducedModel
from spn_torch.learning.reduce import reduce_network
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
def test_training_with_and_without_reduction_agrees(method):
    graph, x = correlated_problem(200, seed=3)
    results = []
    for reduce in (True, False):
        spn = compile_spn(graph, torch.float64)
        cfg = WeightLearningConfig(method=method, lr=3e-3, epochs=2, batch_size=40, reduce=reduce)
        spn, hist = train_weights(spn, x, 0, 2, cfg)
        results.append((all_weights(spn), hist))
    (wa, ha), (wb, hb) = results
    for a, b in zip(wa, wb):
        torch.testing.assert_close(a, b)
    assert ha.train_cll == pytest.approx(hb.train_cll, abs=1e-9)
    assert ha.train_acc == hb.train_acc
    assert evaluate(spn, x, 0, 2)["cll"] == pytest.approx(hb.train_cll[-1], abs=1e-9)
