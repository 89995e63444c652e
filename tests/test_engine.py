"""The compiled engine against brute-force enumeration on small random SPNs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from spn_factory import all_assignments, random_spn, reference_log_value, reference_mpe_edge_counts
from spn_torch import Categorical, Gaussian, Graph, Indicator, Product, Sum, compile_graph, compile_spn

SEEDS = st.integers(0, 10_000)


def make(seed: int, num_vars: int = 4, share: bool = True, indicator_var: int | None = None):
    rng = np.random.default_rng(seed)
    cats = [int(k) for k in rng.integers(2, 4, size=num_vars)]
    graph = random_spn(cats, rng, depth=3, sum_children=(2, 3), share=share, indicator_var=indicator_var, leaf_mixtures=False)
    return graph, cats, compile_spn(graph, torch.float64)


@settings(max_examples=25, deadline=None)
@given(SEEDS)
def test_joint_matches_enumeration_and_sums_to_one(seed: int) -> None:
    graph, cats, spn = make(seed)
    xs = all_assignments(cats)
    got = spn(torch.from_numpy(xs)).detach().numpy()
    np.testing.assert_allclose(got, reference_log_value(graph, xs), rtol=1e-10, atol=1e-10)
    assert np.exp(got).sum() == pytest.approx(1.0, abs=1e-10)


@settings(max_examples=25, deadline=None)
@given(SEEDS, st.data())
def test_marginal_equals_sum_over_completions(seed: int, data) -> None:
    graph, cats, spn = make(seed)
    xs = all_assignments(cats)
    hidden = data.draw(st.lists(st.booleans(), min_size=len(cats), max_size=len(cats)))
    row = xs[int(data.draw(st.integers(0, len(xs) - 1)))].copy()
    row[np.array(hidden)] = -1
    match = np.all((xs == row) | (row < 0), axis=1)
    expected = np.log(np.exp(reference_log_value(graph, xs[match])).sum())
    got = float(spn(torch.from_numpy(row[None]))[0].detach())
    assert got == pytest.approx(expected, abs=1e-10)
    # the explicit mask gives the same answer as the reserved value -1
    mask = torch.from_numpy(np.array(hidden))[None]
    filled = torch.from_numpy(np.where(row < 0, 0, row)[None])
    assert float(spn(filled, mask)[0].detach()) == pytest.approx(expected, abs=1e-10)


@settings(max_examples=20, deadline=None)
@given(SEEDS)
def test_conditional_and_class_posterior(seed: int) -> None:
    graph, cats, spn = make(seed, indicator_var=3)
    xs = all_assignments(cats)
    probs = np.exp(reference_log_value(graph, xs))
    # class posterior P(x3 | x0, x1, x2) for every completion of the evidence
    post = spn.class_log_posterior(torch.from_numpy(xs), 3, cats[3]).exp().detach().numpy()
    for r, x in enumerate(xs[:12]):
        same = np.all(xs[:, :3] == x[:3], axis=1)
        expected = probs[same] / probs[same].sum()
        np.testing.assert_allclose(post[r], expected, atol=1e-10)
    # conditional log P(x0 | x1) in two passes
    q = torch.tensor([[1, 0, -1, -1]])
    e = torch.tensor([[-1, 0, -1, -1]])
    cond = float((spn(q)[0] - spn(e)[0]).detach())
    num = probs[(xs[:, 0] == 1) & (xs[:, 1] == 0)].sum()
    den = probs[xs[:, 1] == 0].sum()
    assert cond == pytest.approx(np.log(num / den), abs=1e-10)


@settings(max_examples=25, deadline=None)
@given(SEEDS, st.data())
def test_mpe_value_and_assignment(seed: int, data) -> None:
    graph, cats, spn = make(seed)
    xs = all_assignments(cats)
    hidden = np.array(data.draw(st.lists(st.booleans(), min_size=len(cats), max_size=len(cats))))
    row = xs[int(data.draw(st.integers(0, len(xs) - 1)))].copy()
    row[hidden] = -1
    completed, log_value = spn.mpe(torch.from_numpy(row[None]))
    ref_max = reference_log_value(graph, row[None], use_max=True)[0]
    assert float(log_value[0].detach()) == pytest.approx(ref_max, abs=1e-10)
    done = completed[0].numpy().astype(np.int64)
    np.testing.assert_array_equal(done[~hidden], row[~hidden])
    # the completion is consistent with the evidence and its induced tree has the max value
    assert reference_log_value(graph, done[None])[0] >= ref_max - 1e-9


@pytest.mark.parametrize("seed", [3, 8, 21])
def test_mpe_counts_equal_brute_force(seed: int) -> None:
    graph, cats, _ = make(seed)
    comp = compile_graph(graph, torch.float64)
    rng = np.random.default_rng(seed)
    x = all_assignments(cats)[rng.choice(int(np.prod(cats)), 6)]
    x[rng.random(x.shape) < 0.3] = -1
    counts = comp.spn.mpe_counts(torch.from_numpy(x))
    expected = reference_mpe_edge_counts(graph, x)
    got: dict[tuple[int, int], int] = {}
    for layer_counts, (ids, _) in zip(counts, comp.sum_slots):
        for row, slot in zip(*np.nonzero(layer_counts.numpy())):
            got[(int(ids[row]), int(slot))] = int(layer_counts[row, slot])
    assert got == expected
    root_counts = counts[-1]
    assert float(root_counts.sum()) == len(x)


def test_sampling_matches_distribution() -> None:
    graph, cats, spn = make(11)
    xs = all_assignments(cats)
    probs = np.exp(reference_log_value(graph, xs))
    torch.manual_seed(0)
    draws = spn.sample(torch.full((40_000, len(cats)), -1, dtype=torch.long)).long().numpy()
    codes = np.ravel_multi_index(draws.T, cats)
    freq = np.bincount(codes, minlength=len(xs)) / len(draws)
    assert np.abs(freq - probs).max() < 0.012


def test_conditional_sampling_keeps_evidence() -> None:
    graph, cats, spn = make(5)
    x = torch.tensor([[1, -1, 0, -1]] * 2000)
    torch.manual_seed(1)
    draws = spn.sample(x).long()
    assert bool((draws[:, 0] == 1).all()) and bool((draws[:, 2] == 0).all())
    xs = all_assignments(cats)
    probs = np.exp(reference_log_value(graph, xs))
    sel = (xs[:, 0] == 1) & (xs[:, 2] == 0)
    expected = np.array([probs[sel & (xs[:, 1] == v)].sum() for v in range(cats[1])]) / probs[sel].sum()
    freq = np.bincount(draws[:, 1].numpy(), minlength=cats[1]) / len(draws)
    assert np.abs(freq - expected).max() < 0.04


def test_dag_with_shared_children() -> None:
    shared = Product([Categorical(1, [0.2, 0.8]), Categorical(2, [0.5, 0.5])])
    root = Sum(
        [Product([Categorical(0, [0.9, 0.1]), shared]), Product([Categorical(0, [0.3, 0.7]), shared])],
        [0.4, 0.6],
    )
    graph = Graph(root)
    assert sum(1 for n in graph.nodes if n is shared) == 1
    spn = compile_spn(graph, torch.float64)
    xs = all_assignments([2, 2, 2])
    np.testing.assert_allclose(spn(torch.from_numpy(xs)).detach().numpy(), reference_log_value(graph, xs))


def test_deep_chain() -> None:
    node = Categorical(0, [0.25, 0.75])
    for v in range(1, 200):
        node = Product([node, Sum([Categorical(v, [0.5, 0.5]), Categorical(v, [0.1, 0.9])], [0.5, 0.5])])
    spn = compile_spn(Graph(node), torch.float64)
    x = torch.ones(1, 200, dtype=torch.long)
    assert float(spn(x)[0]) == pytest.approx(np.log(0.75) + 199 * np.log(0.7), rel=1e-12)
    assert len(spn.layers) >= 199


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_product_of_3600_leaves_stays_finite(dtype) -> None:
    leaves = [Categorical(v, [0.001, 0.999]) for v in range(3600)]
    spn = compile_spn(Graph(Product(leaves)), dtype)
    x = torch.zeros(2, 3600, dtype=torch.long)
    value = spn(x)
    assert bool(torch.isfinite(value).all())
    assert float(value[0]) == pytest.approx(3600 * np.log(0.001), rel=1e-6)


def test_zero_probability_is_finite_with_finite_gradients() -> None:
    root = Sum([Product([Categorical(0, [1.0, 0.0]), Categorical(1, [0.5, 0.5])])] * 1
               + [Product([Categorical(0, [1.0, 0.0]), Categorical(1, [0.0, 1.0])])], [0.5, 0.5])
    spn = compile_spn(Graph(root))
    lp = spn(torch.tensor([[1, 0]]))
    assert bool(torch.isfinite(lp).all()) and float(lp.detach()) < -1000
    lp.sum().backward()
    assert all(bool(torch.isfinite(p.grad).all()) for p in spn.parameters() if p.grad is not None)


def test_gaussian_leaves_and_mixed_evidence() -> None:
    root = Sum(
        [
            Product([Gaussian(0, 0.0, 1.0), Indicator(1, 0, 2)]),
            Product([Gaussian(0, 3.0, 0.5), Indicator(1, 1, 2)]),
        ],
        [0.3, 0.7],
    )
    spn = compile_spn(Graph(root), torch.float64)
    x = torch.tensor([[0.5, 0.0], [0.5, 1.0], [0.5, -1.0]], dtype=torch.float64)
    got = spn(x).detach().exp().numpy()

    def pdf(v, m, s):
        return np.exp(-0.5 * ((v - m) / s) ** 2) / (s * np.sqrt(2 * np.pi))

    np.testing.assert_allclose(got, [0.3 * pdf(0.5, 0, 1), 0.7 * pdf(0.5, 3, 0.5),
                                     0.3 * pdf(0.5, 0, 1) + 0.7 * pdf(0.5, 3, 0.5)], rtol=1e-12)
    completed, _ = spn.mpe(torch.tensor([[-1.0, 1.0]], dtype=torch.float64))
    assert float(completed[0, 0]) == pytest.approx(3.0)


def test_module_parameters_receive_gradients() -> None:
    graph, cats, spn = make(7)
    loss = -spn(torch.from_numpy(all_assignments(cats))).mean()
    loss.backward()
    grads = [layer.log_weights.grad for layer in spn.sum_layers()]
    assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads)
    assert any(float(g.abs().sum()) > 0 for g in grads)


def test_normalize_weights_makes_rows_sum_to_one() -> None:
    graph, cats, spn = make(9)
    with torch.no_grad():
        for layer in spn.sum_layers():
            layer.log_weights.add_(torch.randn_like(layer.log_weights))
    spn.normalize_weights()
    total = np.exp(spn(torch.from_numpy(all_assignments(cats))).detach().numpy()).sum()
    assert total == pytest.approx(1.0, abs=1e-10)
