"""Missing pixels: masks, exact marginal posteriors (enumeration / closed form), curves."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from spn_factory import all_assignments, random_spn, reference_log_value
from test_ood import nb_joint, naive_bayes_policy, random_frames

from spn_torch.compile import compile_spn
from spn_torch.lane import occlusion


@pytest.fixture(scope="module")
def nb():
    return naive_bayes_policy(3)


def test_random_mask_exact_count():
    m = occlusion.random_pixel_mask(5, 0.25, np.random.default_rng(0))
    assert m.shape == (5, 45, 80) and m.dtype == bool
    assert np.all(m.reshape(5, -1).sum(1) == 900)
    assert not occlusion.random_pixel_mask(2, 0.0, np.random.default_rng(0)).any()
    with pytest.raises(ValueError, match="fraction"):
        occlusion.random_pixel_mask(1, 1.5, np.random.default_rng(0))


def test_block_mask_is_one_rectangle():
    m = occlusion.block_mask(20, 0.25, np.random.default_rng(1))
    for frame in m:
        rows, cols = np.flatnonzero(frame.any(1)), np.flatnonzero(frame.any(0))
        assert frame[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1].all()  # contiguous box
        assert frame.sum() == (rows[-1] - rows[0] + 1) * (cols[-1] - cols[0] + 1)
        assert abs(frame.mean() - 0.25) < 0.03
    assert occlusion.block_mask(3, 1.0, np.random.default_rng(0)).all()


def test_saturated_mask():
    f = np.zeros((1, 45, 80, 3), np.uint8)
    f[0, 3, 4] = 255
    f[0, 5, 6] = (255, 255, 100)  # one channel not saturated: a bright colour, not glare
    m = occlusion.saturated_pixel_mask(f)
    assert m.sum() == 1 and m[0, 3, 4]
    with pytest.raises(ValueError, match="saturated_pixel_mask"):
        occlusion.saturated_pixel_mask(np.zeros((45, 80, 3)))


def test_marginal_posterior_equals_enumeration():
    cats = [2, 3, 2, 3]  # pixels 0..2, class 3
    g = random_spn(cats, 4, sum_children=(2, 3), share=True, indicator_var=3, leaf_mixtures=False)
    spn = compile_spn(g, torch.float64, class_var=3)
    full = all_assignments(cats)
    logp = reference_log_value(g, full)
    x = torch.tensor([[1, 2, 0], [0, 1, 1], [1, 0, 1]])
    missing = torch.tensor([[True, False, False], [False, True, True], [False, False, False]])
    got = occlusion.spn_marginal_posterior(spn, x, missing, 3, 3).detach().numpy()
    for i in range(len(x)):
        obs = ~missing[i].numpy()
        match = np.all(full[:, :3][:, obs] == x[i].numpy()[obs], 1)
        joint = np.array([np.logaddexp.reduce(logp[match & (full[:, 3] == y)]) for y in range(3)])
        np.testing.assert_allclose(got[i], joint - np.logaddexp.reduce(joint), atol=1e-9)


def test_policy_methods_closed_form(nb):
    policy, w, probs = nb
    levels = policy.preprocess(torch.from_numpy(random_frames(4, 3)))
    missing = torch.from_numpy(occlusion.random_pixel_mask(4, 0.6, np.random.default_rng(2)).reshape(4, -1))
    methods = occlusion.policy_methods(policy, None, levels)
    joint = nb_joint(levels.numpy(), w, probs, missing.numpy())
    want = joint - np.logaddexp.reduce(joint, 1, keepdims=True)
    np.testing.assert_allclose(methods["spn_marginalize"](levels, missing).detach().numpy(), want, atol=1e-8)
    fill = occlusion.mean_level_fill(levels)
    imputed = torch.where(missing, fill.unsqueeze(0), levels)
    joint_i = nb_joint(imputed.numpy(), w, probs)
    np.testing.assert_allclose(methods["spn_impute_mean"](levels, missing).detach().numpy(),
                               joint_i - np.logaddexp.reduce(joint_i, 1, keepdims=True), atol=1e-8)


def test_net_zero_fill_and_curve(nb):
    policy = nb[0]
    seen = []

    def net(x):
        seen.append(x.clone())
        return torch.stack([x.sum((1, 2, 3)), -x.sum((1, 2, 3)), torch.zeros(len(x))], 1)

    levels = torch.ones(2, 45 * 80, dtype=torch.long)
    missing = torch.zeros(2, 45 * 80, dtype=torch.bool)
    missing[0, :100] = True
    out = occlusion.net_zero_fill_posterior(net, levels, missing, 0.5)
    assert torch.allclose(out.exp().sum(1), torch.ones(2))
    assert seen[0][0].flatten()[:100].eq(0).all() and seen[0][0].flatten()[100:].eq(0.5).all()
    lv = policy.preprocess(torch.from_numpy(random_frames(6, 4)))
    labels = np.array([0, 1, 2, 0, 1, 2])
    methods = {**occlusion.policy_methods(policy, None, lv), "net_zero_fill": lambda l, m: occlusion.net_zero_fill_posterior(net, l, m, 1.0)}
    curve = occlusion.occlusion_curve(methods, lv, labels, fractions=(0.0, 0.5), kind="block", batch=4)
    assert set(curve) == set(methods) and all(set(c) == {0.0, 0.5} for c in curve.values())
    assert curve["spn_marginalize"][0.0] == curve["spn_impute_mean"][0.0]  # nothing occluded
    with pytest.raises(ValueError, match="occlusion kind"):
        occlusion.occlusion_curve(methods, lv, labels, kind="stripes")
