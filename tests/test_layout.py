"""The node-major layout: batched == one row at a time, both semirings, spine and fused blocks, numpy parity."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deploy.numpy_runtime import NumpySPN
from spn_factory import all_assignments, lane_like_graph, random_spn, reference_log_value
from spn_torch import Categorical, Graph, Product, Sum, compile_graph, compile_spn
from spn_torch.export import spn_arrays
from spn_torch.semiring import MAX_PRODUCT, SUM_PRODUCT, Semiring, as_semiring


def make(seed: int, class_var: int = 4, dtype=torch.float64):
    rng = np.random.default_rng(seed)
    cats = [int(k) for k in rng.integers(2, 4, size=5)]
    graph = random_spn(cats, rng, depth=3, sum_children=(2, 3), share=True, indicator_var=4, leaf_mixtures=False)
    return graph, cats, compile_spn(graph, dtype, class_var=class_var)


def rows_with_missing(cats: list[int], seed: int) -> torch.Tensor:
    xs = all_assignments(cats)
    rng = np.random.default_rng(seed)
    xs[rng.random(xs.shape) < 0.25] = -1
    return torch.from_numpy(xs)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("class_var", [-1, 4])
def test_batched_equals_one_row_at_a_time(seed: int, class_var: int) -> None:
    graph, cats, spn = make(seed, class_var)
    x = rows_with_missing(cats, seed)
    with torch.no_grad():
        batched = [spn(x), spn.log_max(x), spn.class_log_joint(x, 4, cats[4]), spn.mpe(x)[0]]
        single = [torch.cat(t) for t in zip(*[(spn(r), spn.log_max(r), spn.class_log_joint(r, 4, cats[4]), spn.mpe(r)[0])
                                              for r in x.split(1)])]
        for a, b in zip(batched, single):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
        counts = [sum(c) for c in zip(*[spn.mpe_counts(r) for r in x.split(1)])]
        for a, b in zip(spn.mpe_counts(x), counts):
            torch.testing.assert_close(a, b)


@pytest.mark.parametrize("seed", range(4))
def test_both_semirings_match_the_reference(seed: int) -> None:
    graph, cats, spn = make(seed)
    x = rows_with_missing(cats, seed + 10)
    xn = x.numpy()
    with torch.no_grad():
        np.testing.assert_allclose(spn.values(x, None, SUM_PRODUCT)[:, -1].numpy(), reference_log_value(graph, xn), atol=1e-10)
        np.testing.assert_allclose(spn.values(x, None, MAX_PRODUCT)[:, -1].numpy(),
                                   reference_log_value(graph, xn, use_max=True), atol=1e-10)
        np.testing.assert_allclose(spn.log_max(x).numpy(), reference_log_value(graph, xn, use_max=True), atol=1e-10)
        scripted = torch.jit.script(spn)
        for semiring in (Semiring.SUM_PRODUCT, Semiring.MAX_PRODUCT):
            torch.testing.assert_close(scripted.values(x, None, semiring), spn.values(x, None, semiring), rtol=0, atol=1e-12)


def test_class_posterior_spine_equals_the_expanded_rows() -> None:
    graph, cats, with_spine = make(3, class_var=4)
    plain = compile_spn(graph, torch.float64)  # no class variable: every class copy runs the whole network
    assert with_spine.has_spine and not plain.has_spine
    x = rows_with_missing(cats, 3)
    with torch.no_grad():
        torch.testing.assert_close(with_spine.class_log_joint(x, 4, cats[4]), plain.class_log_joint(x, 4, cats[4]),
                                   rtol=0, atol=1e-12)
        hidden = x.clone()
        hidden[:, 4] = -1
        joint = with_spine.class_log_joint(x, 4, cats[4])
        torch.testing.assert_close(torch.logsumexp(joint, 1), with_spine(hidden), rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_numpy_runtime_matches_torch_float64(seed: int) -> None:
    graph, cats, spn = make(seed)
    x = rows_with_missing(cats, seed + 20)
    runtime = NumpySPN(spn_arrays(spn))
    with torch.no_grad():
        np.testing.assert_allclose(runtime.log_value(x.numpy()), spn(x).numpy(), rtol=0, atol=1e-9)
        full = x.clone()
        full[full < 0] = 0
        np.testing.assert_allclose(runtime.class_log_joint(full.numpy(), 4, cats[4]),
                                   spn.class_log_joint(full, 4, cats[4]).numpy(), rtol=0, atol=1e-9)


def test_fused_blocks_equal_the_product_layer() -> None:
    graph = lane_like_graph(num_pixels=60, levels=4, target_edges=2_000, seed=1)
    spn = compile_spn(graph, torch.float64, class_var=60)
    assert spn.fused and spn.categorical.num_blocks == spn.free_layers[0].num_nodes
    x = torch.from_numpy(np.random.default_rng(0).integers(0, 4, (7, 61)))
    x[:, 60] %= 3  # the class has 3 values
    x[2, :30] = -1
    with torch.no_grad():
        fast = spn(x)  # blocks read from the codes
        full = spn.values(x)[:, -1]  # every leaf written, products from the leaf rows
        torch.testing.assert_close(fast, full, rtol=0, atol=1e-10)
        np.testing.assert_allclose(reference_log_value(graph, x.numpy()), fast.numpy(), atol=1e-9)
        np.testing.assert_allclose(NumpySPN(spn_arrays(spn)).log_value(x.numpy()), fast.numpy(), atol=1e-9)
        # one frame at a time: the single-frame block paths (one scatter-add in torch, one row gather in numpy)
        numpy_spn = NumpySPN(spn_arrays(spn))
        one = torch.cat([spn(r) for r in x.split(1)])
        torch.testing.assert_close(one, full, rtol=0, atol=1e-10)
        np.testing.assert_allclose(np.concatenate([numpy_spn.log_value(r) for r in x.numpy()[:, None]]), fast.numpy(), atol=1e-9)
        assert any(type(b).__name__ == "RowBlocks" for b in spn.categorical.blocks)
        assert len(numpy_spn.plan(-1).narrow_starts) > 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_long_products_keep_precision(dtype) -> None:
    # two scopes of very different sizes (per-variable rows, bucketed sums)
    rng = np.random.default_rng(0)
    leaves = [Categorical(v, rng.dirichlet([1.0] * 4)) for v in range(3600)]
    small = [Categorical(v, rng.dirichlet([1.0] * 4)) for v in range(3600, 3603)]
    root = Product([Product(leaves), Product(small)])
    spn = compile_spn(Graph(root), dtype)
    assert spn.fused
    x = torch.from_numpy(rng.integers(0, 4, (3, 3603)))
    expected = reference_log_value(Graph(root), x.numpy())
    np.testing.assert_allclose(spn(x).detach().numpy(), expected, rtol=2e-7 if dtype == torch.float32 else 1e-12)
    # one scope shared by four blocks (group tables, chunked bags)
    wide = Sum([Product([Categorical(v, rng.dirichlet([1.0] * 4)) for v in range(3600)]) for _ in range(4)], [0.25] * 4)
    spn = compile_spn(Graph(wide), dtype)
    assert type(spn.categorical.blocks[0]).__name__ == "LeafBlocks"
    expected = reference_log_value(Graph(wide), x[:, :3600].numpy())
    np.testing.assert_allclose(spn(x[:, :3600]).detach().numpy(), expected, rtol=2e-7 if dtype == torch.float32 else 1e-12)


@pytest.mark.parametrize("batch", [0, 1])
def test_batches_of_zero_and_one(batch: int) -> None:
    graph, cats, spn = make(1)
    x = rows_with_missing(cats, 1)[:batch]
    with torch.no_grad():
        assert spn(x).shape == (batch,)
        assert spn.class_log_posterior(x, 4, cats[4]).shape == (batch, cats[4])
        assert spn.mpe(x)[0].shape == (batch, 5)
        assert all(c.sum() == batch for c in spn.mpe_counts(x)[-1:])
        assert spn.sample(x).shape == (batch, 5)
    assert NumpySPN(spn_arrays(spn)).log_value(x.numpy()).shape == (batch,)


def test_gradients_fast_path_equal_leaf_gradient_path() -> None:
    graph, cats, spn = make(2)
    x = rows_with_missing(cats, 2)
    loss = spn.class_log_posterior(x, 4, cats[4]).sum() + spn(x).sum()
    fast = torch.autograd.grad(loss, [m.log_weights for m in spn.sum_layers()])
    spn.categorical.log_probs.requires_grad_(True)  # the layers now read log_probs itself
    loss = spn.class_log_posterior(x, 4, cats[4]).sum() + spn(x).sum()
    grads = torch.autograd.grad(loss, [m.log_weights for m in spn.sum_layers()] + [spn.categorical.log_probs])
    for a, b in zip(fast, grads):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)
    assert float(grads[-1].abs().sum()) > 0
    spn.categorical.log_probs.requires_grad_(False)


def test_sum_weight_gradients_pass_gradcheck() -> None:
    graph, cats, spn = make(0)
    x = rows_with_missing(cats, 0)[:6]
    layer = spn.sum_layers()[0]
    base = layer.log_weights.detach().clone()

    def objective(lw):
        with torch.no_grad():
            layer.log_weights.copy_(base)
        layer.log_weights.data = lw
        return spn.class_log_posterior(x, 4, cats[4])

    assert torch.autograd.gradcheck(objective, (base.clone().requires_grad_(True),))


def test_leaf_tables_follow_in_place_edits() -> None:
    graph, cats, spn = make(4)
    x = rows_with_missing(cats, 4)
    before = spn(x).detach()
    with torch.no_grad():
        spn.categorical.log_probs.mul_(1.5)
    after = spn(x).detach()
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, spn.values(x)[:, -1].detach(), rtol=0, atol=1e-12)
    scripted = torch.jit.script(spn)
    with torch.no_grad():
        scripted.categorical.log_probs.copy_(scripted.categorical.log_probs / 1.5)
        scripted.categorical.refresh()
        torch.testing.assert_close(scripted(x), before, rtol=0, atol=1e-12)


def test_discriminative_counts_share_the_free_pass() -> None:
    graph, cats, spn = make(5)
    x = torch.from_numpy(all_assignments(cats))
    hidden = x.clone()
    hidden[:, 4] = -1
    expected = [a - b for a, b in zip(spn.mpe_counts(x), spn.mpe_counts(hidden))]
    for a, b in zip(spn.discriminative_mpe_counts(x, 4), expected):
        torch.testing.assert_close(a, b)


def test_layers_merge_across_heights_and_name_their_kind() -> None:
    # products at heights 1 and 3 and sums at heights 2 and 4 fit in alternating slots
    a = Sum([Product([Categorical(0, [0.5, 0.5]), Categorical(1, [0.2, 0.8])]),
             Product([Categorical(0, [0.9, 0.1]), Categorical(1, [0.4, 0.6])])], [0.3, 0.7])
    deep = Sum([Product([a, Categorical(2, [0.5, 0.5])]), Product([Categorical(0, [0.1, 0.9]), Categorical(1, [0.5, 0.5]),
                                                                    Categorical(2, [0.3, 0.7])])], [0.5, 0.5])
    root = Product([deep, Sum([Categorical(3, [0.6, 0.4]), Categorical(3, [0.2, 0.8])], [0.5, 0.5])])
    comp = compile_graph(Graph(root), torch.float64)
    kinds = [m.kind for m in comp.spn.layers]
    assert kinds == ["product", "sum", "product", "sum", "product"]
    assert comp.spn.categorical.kind == "categorical" and comp.spn.gaussian.kind == "gaussian"
    x = torch.from_numpy(all_assignments([2, 2, 2, 2]))
    np.testing.assert_allclose(comp.spn(x).detach().numpy(), reference_log_value(Graph(root), x.numpy()), atol=1e-12)


def test_semiring_values_are_checked() -> None:
    assert as_semiring(0) is Semiring.SUM_PRODUCT and as_semiring(MAX_PRODUCT) is Semiring.MAX_PRODUCT
    for bad in (True, 2, "max"):
        with pytest.raises(ValueError, match="semiring must be"):
            as_semiring(bad)


def test_out_of_range_codes_are_refused() -> None:
    graph, cats, spn = make(0)
    x = torch.zeros(2, 5, dtype=torch.long)
    x[1, 0] = 7
    with pytest.raises(RuntimeError, match="categorical value outside the leaf tables"):
        spn(x)
    with pytest.raises(ValueError, match="categorical value is"):
        NumpySPN(spn_arrays(spn)).log_value(x.numpy())
    ok = x.clone()
    ok[1, 0] = 0
    missing = torch.zeros_like(x, dtype=torch.bool)
    missing[1, 0] = True  # a masked entry may hold anything
    torch.testing.assert_close(spn(x, missing), spn(ok, missing))
