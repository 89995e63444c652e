"""Each method improves its own objective; discriminative methods beat proportional weights; weights stay valid."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from spn_torch import Sum, compile_spn
from spn_torch.learning import WeightLearningConfig, evaluate, hard_objective, train_weights, weights_valid
from spn_factory import correlated_problem, random_spn, reference_sample
from spn_torch.learning.weights import all_weights

CATS = [3, 2, 3, 2, 2, 3]


def problem(seed=1, n=300):
    """Rows sampled from a random SPN, and the same structure with other (random) weights.

    The rows come from the numpy reference sampler and the other weights are drawn per graph
    node (softmax of normal log-weights), so neither depends on how the engine under test lays
    out its layers or spends its random numbers.
    """
    x = torch.from_numpy(reference_sample(random_spn(CATS, seed, depth=3, concentration=0.5), n, seed))
    graph = random_spn(CATS, seed, depth=3, concentration=0.5)
    rng = np.random.default_rng(100 + seed)
    for node in graph.nodes:
        if isinstance(node, Sum):
            lw = rng.standard_normal(len(node.weights))
            node.weights = np.exp(lw - lw.max()) / np.exp(lw - lw.max()).sum()
    return compile_spn(graph, torch.float64), x


def own_objective(spn, x, method):
    if method == "g":
        return evaluate(spn, x, 0, 3)["ll"]
    if method == "d":
        return evaluate(spn, x, 0, 3)["cll"]
    return float(hard_objective(spn, x, 0, method == "hd").mean())


@pytest.mark.parametrize("method,lr", [("g", 3e-3), ("d", 3e-3), ("hg", 3e-3), ("hd", 1e-3), ("em", 1e-2)])
def test_method_improves_its_objective(method, lr):
    spn, x = problem()
    before = own_objective(spn, x, method)
    cfg = WeightLearningConfig(method=method, lr=lr, epochs=4, batch_size=50)
    spn, hist = train_weights(spn, x, 0, 3, cfg)
    assert own_objective(spn, x, method) > before + 0.05
    assert weights_valid(spn, normalized=True)
    assert len(hist) == 5 and hist.epoch == [0, 1, 2, 3, 4]


def test_adam_improves_generative_ll():
    spn, x = problem(2)
    before = evaluate(spn, x, 0, 3)["ll"]
    spn, _ = train_weights(spn, x, 0, 3, WeightLearningConfig(method="g", optimizer="adam", lr=0.05, epochs=3))
    assert evaluate(spn, x, 0, 3)["ll"] > before + 0.1
    assert weights_valid(spn, normalized=True)


@pytest.mark.parametrize("method,lr", [("d", 3e-3), ("hd", 3e-4)])
def test_discriminative_beats_proportional_weights(method, lr):
    graph, x = correlated_problem(600, seed=0)
    spn = compile_spn(graph, torch.float64)
    base = evaluate(spn, x, 0, 2)["acc"]
    assert base < 0.72  # proportional weights follow the triplicated feature
    spn, hist = train_weights(spn, x, 0, 2, WeightLearningConfig(method=method, lr=lr, epochs=5, batch_size=50))
    assert hist.train_acc[-1] > base + 0.05
    assert hist.train_cll[-1] > hist.train_cll[0]


@pytest.mark.parametrize("method", ["g", "d", "hg", "hd", "em"])
@pytest.mark.parametrize("renormalize", [True, False])
def test_weights_stay_valid_with_a_huge_learning_rate(method, renormalize):
    spn, x = problem(3, 120)
    cfg = WeightLearningConfig(method=method, lr=10.0, epochs=2, batch_size=30, renormalize=renormalize, l2=0.01)
    spn, hist = train_weights(spn, x, 0, 3, cfg)
    assert weights_valid(spn, normalized=renormalize or method == "em")
    assert all(math.isfinite(v) for v in hist.train_ll + hist.train_cll)
    for w, m in zip(all_weights(spn), spn.sum_layers()):
        assert float(w[m.mask].min()) > 0


def test_no_optimization_keeps_weights():
    spn, x = problem(4, 60)
    before = [w.clone() for w in all_weights(spn)]
    for name in ("s", "none", "proportional", "random"):
        spn, hist = train_weights(spn, x, 0, 3, WeightLearningConfig(method=name, epochs=5))
        assert hist.stopped == "no_optimization" and len(hist) == 1
    for a, b in zip(before, all_weights(spn)):
        torch.testing.assert_close(a, b)


def test_early_stopping_restores_best_weights():
    spn, x = problem(5, 300)
    cfg = WeightLearningConfig(method="hd", lr=0.5, epochs=12, batch_size=20, patience=2, validation_fraction=0.3)
    spn, hist = train_weights(spn, x, 0, 3, cfg)
    best = max(range(len(hist)), key=lambda i: hist.val_cll[i])
    assert hist.best_epoch == hist.epoch[best]
    assert not math.isnan(hist.val_acc[0])
    # the network now holds the best epoch's weights: same validation CLL
    x_train, x_val = __import__("spn_torch.learning.data", fromlist=["split_validation"]).split_validation(x, 0.3, 0)
    assert evaluate(spn, x_val, 0, 3)["cll"] == pytest.approx(hist.val_cll[best], abs=1e-9)
    if hist.stopped == "early_stopping":
        assert len(hist) < 13


def test_tolerance_stops_on_convergence():
    spn, x = problem(6, 100)
    spn, hist = train_weights(spn, x, 0, 3, WeightLearningConfig(method="em", epochs=50, tol=1e-3, smoothing=0.1))
    assert hist.stopped == "converged" and len(hist) < 51


def test_dataloader_input_and_x_val():
    spn, x = problem(7, 120)
    loader = DataLoader(x, batch_size=40, shuffle=True)
    spn, hist = train_weights(spn, loader, 0, 3, WeightLearningConfig(method="g", lr=3e-3, epochs=2), x_val=x[:30])
    assert len(hist) == 3 and hist.train_ll[-1] > hist.train_ll[0]
    with pytest.raises(ValueError, match="validation_fraction"):
        train_weights(spn, loader, 0, 3, WeightLearningConfig(method="g", validation_fraction=0.2))


def flat_leaves(spn):
    """Set every categorical leaf table to uniform over its categories."""
    with torch.no_grad():
        t = spn.categorical.log_probs
        live = t > -1e3
        t.copy_(torch.where(live, -torch.log(live.sum(1, keepdim=True).double()), t))


def test_learn_leaves_learns_tables_and_keeps_indicators():
    graph, x = correlated_problem(300, seed=1)
    spn = compile_spn(graph, torch.float64)
    table0 = spn.categorical.log_probs.detach().clone()
    spn, hist = train_weights(spn, x, 0, 2, WeightLearningConfig(method="g", lr=1e-3, epochs=2, learn_leaves=True))
    table = spn.categorical.log_probs.detach()
    indicator = (table0 > -1e3).sum(1) == 1
    torch.testing.assert_close(table[indicator], table0[indicator])
    assert not torch.allclose(table[~indicator], table0[~indicator])
    torch.testing.assert_close(torch.logsumexp(table[~indicator], 1), torch.zeros(int((~indicator).sum()), dtype=table.dtype))
    assert not spn.categorical.log_probs.requires_grad


@pytest.mark.parametrize("optimizer,lr", [("sgd", 1e-2), ("adam", 0.05)])
def test_learn_leaves_raises_ll_beyond_weights_alone(optimizer, lr):
    results = []
    for leaves in (False, True):
        spn, x = problem(9, 200)
        flat_leaves(spn)
        cfg = WeightLearningConfig(method="g", lr=lr, epochs=3, learn_leaves=leaves, optimizer=optimizer)
        spn, hist = train_weights(spn, x, 0, 3, cfg)
        results.append(hist.train_ll[-1] - hist.train_ll[0])
    assert results[1] > max(results[0], 0.0) + 0.1  # flat leaves: weights alone cannot help much


def test_bad_inputs_name_the_field():
    spn, x = problem(8, 20)
    with pytest.raises(ValueError, match="x must be"):
        train_weights(spn, x[:, :3], 0, 3, WeightLearningConfig())
    bad = x.clone()
    bad[4, 0] = 7
    with pytest.raises(ValueError, match="class_var=0 holds label 7 in row 4"):
        train_weights(spn, bad, 0, 3, WeightLearningConfig())


def test_huge_steps_keep_every_weight_at_the_floor() -> None:
    from spn_torch.learning.weights import gradient_step

    torch.manual_seed(0)
    graph = random_spn([2, 3, 2, 2], 0, depth=3, sum_children=(2, 3), share=True, leaf_mixtures=False)
    spn = compile_spn(graph, torch.float32)
    for _ in range(20):
        grads = [torch.randn_like(layer.log_weights) * 1e6 for layer in spn.sum_layers()]
        gradient_step(spn, grads, 1.0, 0.0, 1e-6, True)
    assert weights_valid(spn, normalized=True)
    for layer in spn.sum_layers():
        w = torch.exp(layer.masked_log_weights())[layer.mask]
        assert float(w.min()) >= 0.99e-6 and bool(torch.isfinite(w).all())
