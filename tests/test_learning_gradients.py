"""Soft gradients (w-space) equal finite differences; one sgd / hard step is the paper's formula."""

from __future__ import annotations

import pytest
import torch

from spn_torch import compile_spn
from spn_torch.learning import WeightLearningConfig, hard_counts, soft_objective, sum_weight_gradients
from spn_torch.learning.hard import HardLearner
from spn_torch.learning.model import FullModel
from spn_torch.learning.soft import SoftLearner
from spn_torch.learning.weights import all_weights
from spn_factory import random_spn

CATS = [3, 2, 3, 2, 2]


def make(seed, normalized=True):
    spn = compile_spn(random_spn(CATS, seed, depth=2), torch.float64)
    if not normalized:  # scale every weight by a random factor: unnormalized network
        g = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            for m in spn.sum_layers():
                m.log_weights.add_(torch.rand(m.log_weights.shape, generator=g, dtype=torch.float64))
    torch.manual_seed(seed)
    x = spn.sample(torch.full((16, spn.num_vars), -1.0)).long()
    return spn, x


def objective_at(spn, layer, row, col, w_value, x, disc):
    with torch.no_grad():
        old = layer.log_weights[row, col].clone()
        layer.log_weights[row, col] = torch.log(torch.tensor(w_value, dtype=torch.float64))
        out = float(soft_objective(spn, x, 0, 3, disc).sum())
        layer.log_weights[row, col] = old
    return out


@pytest.mark.parametrize("disc", [False, True])
@pytest.mark.parametrize("normalized", [True, False])
def test_soft_gradient_equals_finite_difference(disc, normalized):
    spn, x = make(3, normalized)
    _, grads = sum_weight_gradients(spn, x, 0, 3, disc)
    h = 1e-6
    for layer, g in zip(spn.sum_layers(), grads):
        w = all_weights(spn)[spn.sum_layers().index(layer)]
        rows, cols = layer.mask.nonzero(as_tuple=True)
        for r, c in zip(rows.tolist(), cols.tolist()):
            wv = float(w[r, c])
            fd = (objective_at(spn, layer, r, c, wv + h, x, disc) - objective_at(spn, layer, r, c, wv - h, x, disc)) / (2 * h)
            assert abs(fd - float(g[r, c])) < 1e-5 * max(1.0, abs(fd)), (layer.offset, r, c, fd, float(g[r, c]))
        assert bool((g[~layer.mask] == 0).all())


def test_discriminative_objective_is_conditional_log_likelihood():
    spn, x = make(4)
    obj = soft_objective(spn, x, 0, 3, True)
    post = spn.class_log_posterior(x, 0, 3)
    torch.testing.assert_close(obj, post.gather(1, x[:, :1]).squeeze(1))


@pytest.mark.parametrize("disc", [False, True])
def test_sgd_step_is_w_plus_lr_grad(disc):
    spn, x = make(5)
    cfg = WeightLearningConfig(method="d" if disc else "g", lr=1e-3, l2=0.1, renormalize=False, min_weight=1e-9)
    before = all_weights(spn)
    _, grads = sum_weight_gradients(spn, x, 0, 3, disc)
    SoftLearner(FullModel(spn, 0, 3), cfg).step(x)
    for w0, g, w1, m in zip(before, grads, all_weights(spn), spn.sum_layers()):
        want = w0 + 1e-3 * g - 1e-3 * 2 * 0.1 * w0
        torch.testing.assert_close(w1[m.mask], want[m.mask].clamp(min=1e-9))


@pytest.mark.parametrize("disc", [False, True])
def test_hard_step_is_w_plus_lr_counts_over_w(disc):
    spn, x = make(6)
    cfg = WeightLearningConfig(method="hd" if disc else "hg", lr=1e-3, renormalize=False, min_weight=1e-9)
    before = all_weights(spn)
    counts = hard_counts(spn, x, 0, 3, disc)
    HardLearner(FullModel(spn, 0, 3), cfg).step(x)
    for w0, c, w1, m in zip(before, counts, all_weights(spn), spn.sum_layers()):
        want = (w0 + 1e-3 * c / w0).clamp(min=1e-9)
        torch.testing.assert_close(w1[m.mask], want[m.mask])
