"""Insight pictures: MPE, samples, completion and sensitivity against enumeration."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from spn_factory import all_assignments, random_spn, reference_log_value
from test_ood import naive_bayes_policy, random_frames

from spn_torch.compile import compile_spn
from spn_torch.graph import Categorical, Graph, Indicator, Product, Sum
from spn_torch.lane import insight

CATS = [2, 3, 2, 3]  # pixels 0..2, class 3


@pytest.fixture(scope="module")
def tiny():
    g = random_spn(CATS, 7, sum_children=(2, 3), share=True, indicator_var=3, leaf_mixtures=False)
    return g, compile_spn(g, torch.float64, class_var=3)


def exact_joint(g) -> tuple[np.ndarray, np.ndarray]:
    full = all_assignments(CATS)
    return full, reference_log_value(g, full)


def test_class_mpe_equals_bruteforce_argmax():
    rng = np.random.default_rng(3)  # selective per-class products: max-product is the exact MPE
    probs = [[rng.dirichlet(np.ones(k)) for k in CATS[:3]] for _ in range(3)]
    kids = [Product([Indicator(3, c, 3)] + [Categorical(j, probs[c][j]) for j in range(3)]) for c in range(3)]
    g = Graph(Sum(kids, rng.dirichlet(np.ones(3))), num_vars=4)
    spn = compile_spn(g, torch.float64, class_var=3)
    full, logp = exact_joint(g)
    got = insight.class_mpe(spn, 3, 3).numpy()
    for y in range(3):
        rows = full[full[:, 3] == y]
        np.testing.assert_array_equal(got[y], rows[np.argmax(logp[full[:, 3] == y]), :3])


def test_class_mpe_attains_max_product(tiny):
    g, spn = tiny
    got = insight.class_mpe(spn, 3, 3).numpy().astype(np.int64)
    rows = np.c_[got, np.arange(3)]
    miss = np.ones((3, 4), bool)
    miss[:, 3] = False
    best = spn.log_max(torch.from_numpy(rows), torch.from_numpy(miss)).detach().numpy()
    np.testing.assert_allclose(reference_log_value(g, rows, use_max=True), best, atol=1e-9)


def test_class_samples_follow_conditional(tiny):
    g, spn = tiny
    full, logp = exact_joint(g)
    drawn = insight.class_samples(spn, 3, 3, per_class=6000, seed=1).numpy().astype(np.int64)
    assert drawn.shape == (3, 6000, 3)
    for y in range(3):
        sel = full[:, 3] == y
        p = np.exp(logp[sel] - np.logaddexp.reduce(logp[sel]))
        codes = full[sel, :3]
        freq = np.array([np.all(drawn[y] == c, 1).mean() for c in codes])
        assert np.abs(freq - p).max() < 0.03


def test_sensitivity_matches_enumeration(tiny):
    g, spn = tiny
    full, logp = exact_joint(g)
    x = torch.tensor([1, 2, 0])
    fast, y = insight.sensitivity(spn, x, 3, 3)
    slow, y2 = insight.sensitivity_bruteforce(spn, x, 3, 3, batch=2)
    assert y == y2
    want = []
    for i in range(3):
        obs = np.arange(3) != i
        match = np.all(full[:, :3][:, obs] == x.numpy()[obs], 1)
        joint = np.array([np.logaddexp.reduce(logp[match & (full[:, 3] == c)]) for c in range(3)])
        want.append(joint - np.logaddexp.reduce(joint))
    all_joint = np.array([logp[np.all(full == np.r_[x.numpy(), c], 1)][0] for c in range(3)])
    post = all_joint - np.logaddexp.reduce(all_joint)
    assert y == int(np.argmax(post))
    expect = post[y] - np.array(want)[:, y]
    np.testing.assert_allclose(slow.numpy(), expect, atol=1e-9)
    np.testing.assert_allclose(fast.numpy(), expect, atol=1e-6)
    odds_fast, _ = insight.sensitivity(spn, x, 3, 3, measure="log_odds")
    odds_slow, _ = insight.sensitivity_bruteforce(spn, x, 3, 3, measure="log_odds")
    np.testing.assert_allclose(odds_fast.numpy(), odds_slow.numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="measure"):
        insight.sensitivity_bruteforce(spn, x, 3, 3, measure="odds")
    fixed, _ = insight.sensitivity(spn, x, 3, 3, target=(y + 1) % 3)
    assert not np.allclose(fixed.numpy(), fast.numpy())


def test_sensitivity_falls_back_on_indicator_pixels():
    g = random_spn(CATS, 2, sum_children=(2, 3), share=True, indicator_var=0, leaf_mixtures=False)  # pixel 0 has indicator leaves
    spn = compile_spn(g, torch.float64, class_var=3)
    x = torch.tensor([1, 0, 1])
    fast, _ = insight.sensitivity(spn, x, 3, 3)
    slow, _ = insight.sensitivity_bruteforce(spn, x, 3, 3)
    np.testing.assert_allclose(fast.numpy(), slow.numpy(), atol=1e-9)


def test_images_and_half_mask():
    assert insight.half_mask((4, 6), "bottom").view(4, 6)[2:].all() and insight.half_mask((4, 6), "left").sum() == 12
    with pytest.raises(ValueError, match="half"):
        insight.half_mask((4, 6), "middle")
    img = insight.levels_image(np.array([0, 1, 1, 0]), 2, shape=(2, 2), scale=3)
    assert img.shape == (6, 6) and img.max() == 255 and img.min() == 0
    sm = insight.signed_map_image(np.array([1.0, -1.0, 0.0, 0.5]), shape=(2, 2), scale=1)
    assert tuple(sm[0, 0]) == (0, 0, 255) and tuple(sm[0, 1]) == (255, 0, 0) and tuple(sm[1, 0]) == (255, 255, 255)


def test_write_insight(tmp_path):
    policy = naive_bayes_policy(5)[0]
    calls = []

    class Writer:
        def add_image(self, tag, img, step, dataformats):
            calls.append((tag, img.shape, dataformats))

    res = insight.write_insight(policy, random_frames(3, 9), np.array([0, 1, 2]), tmp_path, Writer(), per_class=2)
    names = {p.split("/")[-1] for p in res["files"]}
    for a in ("UP", "LEFT", "RIGHT"):
        assert {f"mpe_{a}.png", f"samples_{a}.png", f"completion_{a}.png", f"sensitivity_{a}.png"} <= names
    assert len(calls) == 12 and all((tmp_path / n).stat().st_size > 0 for n in names)
    assert res["sensitivity"]["UP"]["log_odds_max_abs"] > 0
