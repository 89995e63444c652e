"""OOD detection: rank AUC, exact log-evidence (enumeration / closed form), threshold, gate."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.metrics import roc_auc_score
from spn_factory import all_assignments, random_spn, reference_log_value

from spn_torch.compile import compile_spn
from spn_torch.graph import Categorical, Graph, Indicator, Product, Sum
from spn_torch.lane import ood
from spn_torch.lane.policy import SPNPolicy, policy_metadata
from spn_torch.lane.preprocess import Preprocess

P = 45 * 80


def naive_bayes_policy(seed: int = 0) -> tuple[SPNPolicy, np.ndarray, np.ndarray]:
    """A binarize SPN policy P(y) prod_j P(x_j | y) with known parameters.

    Returns the policy, class weights ``(3,)`` and pixel probabilities ``(3, 3600, 2)``.
    """
    rng = np.random.default_rng(seed)
    w = rng.dirichlet(np.ones(3) * 5)
    probs = rng.dirichlet(np.ones(2), size=(3, P))
    kids = [Product([Indicator(P, c, 3)] + [Categorical(j, probs[c, j]) for j in range(P)]) for c in range(3)]
    spn = compile_spn(Graph(Sum(kids, w), num_vars=P + 1), torch.float64, class_var=P)
    pre = Preprocess("binarize")
    return SPNPolicy(pre, spn, policy_metadata(pre, "spn")), w, probs


def nb_joint(levels: np.ndarray, w: np.ndarray, probs: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
    """Closed-form log P(x_observed, y) ``(n, 3)`` of the naive Bayes policy."""
    lp = np.log(probs)  # (3, P, 2)
    per = np.stack([lp[c, np.arange(P), levels] for c in range(3)], 1)  # (n, 3, P)
    if missing is not None:
        per = np.where(missing[:, None, :], 0.0, per)
    return np.log(w)[None] + per.sum(2)


def random_frames(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 45, 80, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def nb():
    return naive_bayes_policy()


def test_roc_auc_extremes_and_sklearn():
    assert ood.roc_auc([5, 6, 7], [1, 2]) == 1.0
    assert ood.roc_auc([1, 2], [5, 6, 7]) == 0.0
    assert ood.roc_auc([3, 3], [3, 3, 3]) == 0.5
    rng = np.random.default_rng(0)
    a, b = rng.normal(1, 1, 300), np.round(rng.normal(0, 1, 200), 1)
    y = np.r_[np.ones(300), np.zeros(200)]
    assert ood.roc_auc(a, b) == pytest.approx(roc_auc_score(y, np.r_[a, b]))
    with pytest.raises(ValueError, match="both sides"):
        ood.roc_auc([], [1.0])


def test_log_evidence_is_enumerated_class_sum():
    cats = [2, 3, 2, 3]  # class = variable 3
    g = random_spn(cats, 1, sum_children=(2, 3), share=True, indicator_var=3, leaf_mixtures=False)
    spn = compile_spn(g, torch.float64, class_var=3)
    x = all_assignments(cats[:3])
    rows = np.c_[x, np.zeros(len(x), np.int64)]
    missing = np.zeros_like(rows, bool)
    missing[:, 3] = True
    got = spn(torch.from_numpy(rows), torch.from_numpy(missing)).detach().numpy()
    joint = np.stack([reference_log_value(g, np.c_[x, np.full(len(x), y)]) for y in range(3)], 1)
    np.testing.assert_allclose(got, np.logaddexp.reduce(joint, 1), atol=1e-9)
    np.testing.assert_allclose(np.logaddexp.reduce(got), 0.0, atol=1e-9)  # a distribution over x


def test_policy_log_evidence_closed_form(nb):
    policy, w, probs = nb
    frames = random_frames(4, 0)
    levels = policy.preprocess(torch.from_numpy(frames)).numpy()
    want = np.logaddexp.reduce(nb_joint(levels, w, probs), 1)
    np.testing.assert_allclose(ood.log_evidence_scores(policy, frames, batch=3), want, rtol=1e-9)
    assert np.allclose(ood.ood_scores(policy, frames), want)
    ms = ood.max_softmax_scores(policy, frames)
    assert ms.shape == (4,) and np.all((ms >= 1 / 3 - 1e-9) & (ms <= 1))


def test_calibrate_ood_metadata(nb):
    policy = nb[0]
    meta = ood.calibrate_ood(policy, random_frames(20, 1), quantile=0.1)
    assert meta["ood_score"] == "log_evidence" and meta["ood_calibration_frames"] == 20
    scores = ood.log_evidence_scores(policy, random_frames(20, 1))
    assert np.mean(scores < meta["ood_threshold"]) <= 0.1
    assert ood.calibrate_threshold(np.arange(101.0), 0.05) == pytest.approx(5.0)
    with pytest.raises(ValueError, match="quantile"):
        ood.calibrate_threshold([1.0], 1.5)


def test_shifted_frames_and_hand():
    for name in ("hand", "no_track"):
        f = ood.shifted_frames(name, 3, seed=5)
        assert f.shape == (3, 45, 80, 3) and f.dtype == np.uint8
    base = np.zeros((2, 45, 80, 3), np.uint8)
    covered = (ood.add_hand(base, np.random.default_rng(0)).max(-1) > 0).mean()
    assert 0.1 < covered < 0.9
    # with grain: the same blob (the noise drawn after it), noisy inside it, untouched outside
    grey = np.full((2, 45, 80, 3), 100, np.uint8)
    plain, grainy = ood.add_hand(grey, np.random.default_rng(1)), ood.add_hand(grey, np.random.default_rng(1), grain=True)
    inside = plain != 100
    assert np.abs(grainy.astype(int) - plain)[inside].mean() > 0.3 and (grainy[~inside] == 100).mean() > 0.95
    blob_core = np.abs(np.diff(plain[..., 1].astype(int), axis=2))[:, 20:40, 30:50]
    assert np.abs(np.diff(grainy[..., 1].astype(int), axis=2))[:, 20:40, 30:50].mean() > blob_core.mean()
    with pytest.raises(ValueError, match="unknown shift"):
        ood.shifted_frames("fog", 1)


def test_ood_table_and_real_frames(nb, shared_dir):
    real = ood.load_real_frames(shared_dir)
    assert real.ndim == 4 and real.shape[1:] == (45, 80, 3) and len(real) > 0
    policy = nb[0]
    table = ood.ood_table({"spn": lambda f: ood.log_evidence_scores(policy, f)}, random_frames(5, 2), {"real": real[:5]})
    assert 0.0 <= table["real"]["spn"] <= 1.0
