"""The appearance factor of log P(frame): Gaussian layer, frame features (torch = numpy), policy wiring."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_ood import naive_bayes_policy

from deploy.numpy_frame_stats import NumpyAppearance
from deploy.numpy_frame_stats import frame_features as np_features
from deploy.numpy_runtime import load_npz
from deploy.spec import PolicyFormatError
from spn_torch.lane.frame_stats import (FrameAppearance, check_grid, fit_frame_appearance, frame_features,
                                        num_features)
from spn_torch.lane.policy import SPNPolicy, export_policy
from spn_torch.layers.gaussian import MultivariateGaussian, fit_low_rank_gaussian, fit_multivariate_gaussian


def lit_frames(n: int, seed: int, light: float = 1.0) -> np.ndarray:
    """Frames of a grey floor with a bright band, noise and a per-frame light factor around ``light``."""
    rng = np.random.default_rng(seed)
    base = np.full((n, 45, 80, 3), 110.0) + rng.normal(0, 8, (n, 1, 1, 3))
    cols = rng.integers(10, 60, n)
    xx = np.arange(80)[None, None, :]
    band = (np.abs(xx - cols[:, None, None]) < 6)[..., None]
    img = np.where(band, 230.0, base) + rng.normal(0, 6, (n, 45, 80, 3))
    img = img * (light * rng.uniform(0.85, 1.15, n))[:, None, None, None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------ the Gaussian layer
@pytest.mark.parametrize("diagonal", [False, True])
def test_gaussian_log_density_matches_torch_distributions(diagonal):
    rng = np.random.default_rng(0)
    a = torch.from_numpy(rng.normal(size=(5, 5)))
    cov = a @ a.t() + 0.5 * torch.eye(5, dtype=torch.float64)
    if diagonal:
        cov = torch.diag(torch.diagonal(cov))
    mean = torch.from_numpy(rng.normal(size=5))
    g = MultivariateGaussian(mean, torch.diagonal(cov) if diagonal else cov)
    assert g.diagonal == diagonal
    z = torch.from_numpy(rng.normal(size=(7, 5)))
    ref = torch.distributions.MultivariateNormal(mean, covariance_matrix=cov).log_prob(z)
    torch.testing.assert_close(g(z), ref, rtol=0, atol=1e-10)
    torch.testing.assert_close(torch.jit.script(g)(z), ref, rtol=0, atol=1e-10)


def test_gaussian_empty_and_bad_covariance():
    empty = MultivariateGaussian(torch.zeros(0), torch.zeros(0, 0))
    assert torch.equal(empty(torch.zeros(4, 0)), torch.zeros(4, dtype=torch.float64))
    with pytest.raises(ValueError, match="positive definite"):
        MultivariateGaussian(torch.zeros(2), torch.tensor([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(ValueError, match="positive"):
        MultivariateGaussian(torch.zeros(2), torch.tensor([1.0, 0.0]))


def test_fit_is_maximum_likelihood_and_regularized():
    rng = np.random.default_rng(1)
    z = torch.from_numpy(rng.normal(size=(400, 3)) @ np.array([[1.0, 0.5, 0], [0, 1.0, 0.3], [0, 0, 0.2]]))
    g = fit_multivariate_gaussian(z, shrinkage=0.0)
    ml_cov = torch.from_numpy(np.cov(z.numpy().T, bias=True))
    ref = torch.distributions.MultivariateNormal(z.mean(0), covariance_matrix=ml_cov).log_prob(z)
    torch.testing.assert_close(g(z), ref, rtol=0, atol=1e-9)
    # the ML Gaussian beats any perturbed one on its own rows
    other = MultivariateGaussian(z.mean(0) + 0.05, ml_cov * 1.1)
    assert float(g(z).sum()) > float(other(z).sum())
    diag = fit_multivariate_gaussian(z, shrinkage=1.0)
    assert diag.diagonal
    torch.testing.assert_close(diag.whiten, torch.diagonal(ml_cov).rsqrt())
    flat = fit_multivariate_gaussian(torch.cat([z, torch.ones(400, 1)], 1), shrinkage=0.3, min_var=1e-4)
    assert torch.isfinite(flat(torch.cat([z, torch.full((400, 1), 1.01)], 1))).all()
    with pytest.raises(ValueError, match="shrinkage"):
        fit_multivariate_gaussian(z, shrinkage=1.5)
    with pytest.raises(ValueError, match="finite"):
        fit_multivariate_gaussian(torch.full((3, 2), float("nan")))


def test_low_rank_gaussian_is_the_gaussian_of_its_covariance():
    rng = np.random.default_rng(2)
    mean, var = torch.from_numpy(rng.normal(size=6)), torch.from_numpy(rng.uniform(0.5, 2.0, 6))
    basis = torch.linalg.qr(torch.from_numpy(rng.normal(size=(6, 2))))[0].t()  # (2, 6) orthonormal rows
    gain = torch.tensor([4.0, 0.5], dtype=torch.float64)
    g = MultivariateGaussian(mean, var, basis, gain)
    assert g.rank == 2 and g.diagonal
    root = var.sqrt()
    cov = root[:, None] * (torch.eye(6, dtype=torch.float64) + basis.t() @ torch.diag(gain) @ basis) * root[None]
    z = torch.from_numpy(rng.normal(size=(9, 6)))
    ref = torch.distributions.MultivariateNormal(mean, covariance_matrix=cov).log_prob(z)
    torch.testing.assert_close(g(z), ref, rtol=0, atol=1e-10)
    torch.testing.assert_close(torch.jit.script(g)(z), ref, rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match="orthonormal"):
        MultivariateGaussian(mean, var, basis * 2.0, gain)
    with pytest.raises(ValueError, match="factor_gain"):
        MultivariateGaussian(mean, var, basis, -gain)


def test_low_rank_fit_is_ppca_capped_and_shrunk():
    """No cap and no shrinkage: the ML probabilistic PCA of the standardized rows (it beats the
    diagonal model on correlated rows); shrinkage 1 is the diagonal model; the cap bounds the
    variance along the strongest direction."""
    rng = np.random.default_rng(3)
    common = rng.normal(size=(500, 1))
    z = torch.from_numpy(common @ np.ones((1, 5)) + 0.3 * rng.normal(size=(500, 5)))
    diag = fit_multivariate_gaussian(z, shrinkage=1.0)
    ml = fit_low_rank_gaussian(z, 1, max_ratio=1e9, shrinkage=0.0)
    u = (z - z.mean(0)) / z.std(0, unbiased=False)
    evals, evecs = np.linalg.eigh(u.numpy().T @ u.numpy() / 500)
    s2 = evals[:4].mean()
    c = evecs[:, -1:] @ np.diag([evals[-1] - s2]) @ evecs[:, -1:].T + s2 * np.eye(5)
    sd = z.std(0, unbiased=False).numpy()
    ref = torch.distributions.MultivariateNormal(z.mean(0), covariance_matrix=torch.from_numpy(sd[:, None] * c * sd[None])).log_prob(z)
    torch.testing.assert_close(ml(z), ref, rtol=0, atol=1e-8)
    assert float(ml(z).mean()) > float(diag(z).mean()) + 1.0
    torch.testing.assert_close(fit_low_rank_gaussian(z, 1, shrinkage=1.0)(z), diag(z), rtol=0, atol=1e-9)
    capped = fit_low_rank_gaussian(z, 1, max_ratio=2.0, shrinkage=0.0)
    along = z.mean(0) + 3.0 * torch.from_numpy(sd)  # three standard deviations along the common direction
    assert float(capped(along[None])) < float(ml(along[None]))
    with pytest.raises(ValueError, match="rank"):
        fit_low_rank_gaussian(z, 5)


# ------------------------------------------------------------------ features
def test_features_torch_equal_numpy_and_known_values():
    frames = np.concatenate([lit_frames(6, 2), np.random.default_rng(3).integers(0, 256, (4, 45, 80, 3), dtype=np.uint8),
                             np.full((1, 45, 80, 3), 77, np.uint8)])
    two_tone = np.full((1, 45, 80, 3), 20, np.uint8)
    two_tone[:, 30:] = 200  # lower third bright
    frames = np.concatenate([frames, two_tone])
    t = frame_features(torch.from_numpy(frames), 15, 16).numpy()
    n = np_features(frames, 15, 16)
    assert t.shape == (len(frames), num_features((15, 16)))
    np.testing.assert_allclose(t, n, rtol=0, atol=1e-12)
    flat, tt = t[-2, -4:], t[-1, -4:]
    np.testing.assert_allclose(flat, [0.0, 0.0, 0.0, 0.0], atol=1e-12)  # a flat frame: no spread, no separation
    assert tt[1] == pytest.approx(60 / 765)  # Otsu: first threshold between the two tones (3 * 20)
    assert tt[2] == pytest.approx(1.0)  # two tones are perfectly separated
    assert tt[3] == pytest.approx((20 * 3 - (200 * 3 * 15 + 20 * 3 * 8) / 23) / 765)
    assert t[-1, 0] == pytest.approx(np.log(21 / 255))  # top-left cell, channel B
    step = 540 / 765  # grey step between the two tones, between pixel rows 29 (cell row 9) and 30 (cell row 10)
    texture = t[:, 15 * 16 * 3 : 15 * 16 * 4].reshape(-1, 15, 16)
    np.testing.assert_allclose(texture[-2], np.log(0.1 / 255), atol=1e-12)  # a flat frame: no texture anywhere
    # the Laplacian is +-step on the two pixel rows beside the step (one of the 3 rows of cell rows 9 and 10)
    np.testing.assert_allclose(texture[-1, 9:11], np.log(0.1 / 255 + step / 3), atol=1e-12)
    np.testing.assert_allclose(np.delete(texture[-1], [9, 10], 0), np.log(0.1 / 255), atol=1e-12)
    # version 2: the edge grid in place of the texture grid, everything else the same
    t2 = frame_features(torch.from_numpy(frames), 15, 16, 2).numpy()
    np.testing.assert_allclose(t2, np_features(frames, 15, 16, version=2), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.delete(t2, np.s_[720:960], 1), np.delete(t, np.s_[720:960], 1))
    edges = t2[:, 15 * 16 * 3 : 15 * 16 * 4].reshape(-1, 15, 16)
    np.testing.assert_allclose(edges[-2], np.log(1 / 255), atol=1e-12)  # a flat frame: no edge anywhere
    # crossed by dy in the last pixel row of cell row 9
    np.testing.assert_allclose(edges[-1, 9], np.log(1 / 255 + step * 5 / 15), atol=1e-12)
    np.testing.assert_allclose(np.delete(edges[-1], 9, 0), np.log(1 / 255), atol=1e-12)
    # version 1 (no cell grid beside the colours): the same numbers without that block
    np.testing.assert_allclose(np_features(frames, 15, 16, version=1), np.delete(n, np.s_[720:960], 1), rtol=0, atol=0)
    with pytest.raises(ValueError, match="version"):
        frame_features(torch.from_numpy(frames), 15, 16, 4)


def test_grid_must_divide_the_frame():
    check_grid((9, 10))
    with pytest.raises(ValueError, match="divide"):
        check_grid((7, 16))
    with pytest.raises(ValueError, match="uint8"):
        fit_frame_appearance(np.zeros((3, 45, 80, 3), np.float32))


@pytest.mark.parametrize("version", [2, 3])
def test_smooth_blob_is_unlikely_under_the_appearance_model(version):
    """A smooth patch (no grain, no sharp edge) over a third of the frame: the texture / edge grid flags it."""
    app = fit_frame_appearance(lit_frames(300, 12), grid=(9, 10), version=version)
    familiar = lit_frames(50, 13)
    blob = familiar.copy()
    blob[:, 15:45, 20:60] = 150
    same, smooth = app(torch.from_numpy(familiar)), app(torch.from_numpy(blob))
    assert float(smooth.max()) < float(same.min())


def test_dark_frames_are_unlikely_under_the_appearance_model():
    app = fit_frame_appearance(lit_frames(300, 4), grid=(9, 10))
    familiar, dark = app(torch.from_numpy(lit_frames(50, 5))), app(torch.from_numpy(lit_frames(50, 6, light=0.3)))
    assert float(dark.max()) < float(familiar.min())


# ------------------------------------------------------------------ policy wiring and the numpy runtime
@pytest.fixture(scope="module")
def policies():
    plain, _, _ = naive_bayes_policy(0)
    app = fit_frame_appearance(lit_frames(200, 7))
    with_app = SPNPolicy(plain.preprocess, plain.spn, {"schema": "x"}, appearance=app)
    with_app.metadata = plain.metadata
    return plain, with_app


def test_class_probabilities_unchanged_and_evidence_is_the_product(policies):
    plain, with_app = policies
    x = torch.from_numpy(np.concatenate([lit_frames(5, 8), lit_frames(3, 9, light=0.3)]))
    assert torch.equal(plain(x), with_app(x))
    assert torch.equal(plain.log_posterior(x), with_app.log_posterior(x))
    px, app = with_app.log_evidence_parts(x)
    torch.testing.assert_close(px, plain.log_evidence(x))
    assert torch.equal(plain.log_evidence_parts(x)[1], torch.zeros(8, dtype=torch.float64))
    torch.testing.assert_close(with_app.log_evidence(x), (px.double() + app).to(px.dtype))
    probs, ev = with_app.probs_and_evidence(x)
    assert torch.equal(probs, plain.probs_and_evidence(x)[0])
    torch.testing.assert_close(ev, with_app.log_evidence(x))
    assert float(app[5:].max()) < float(app[:5].min())  # dark frames: far less likely appearance


def test_exported_files_agree_and_old_files_load(policies, tmp_path):
    _, with_app = policies
    pt, npz = export_policy(with_app, tmp_path / "policy.pt")
    x = np.concatenate([lit_frames(4, 10), lit_frames(2, 11, light=0.4)])
    scripted = torch.jit.load(str(pt))
    ts_probs, ts_ev = scripted.probs_and_evidence(torch.from_numpy(x))
    runtime = load_npz(npz)
    np_probs, np_ev = runtime.predict_with_evidence(x)
    np.testing.assert_allclose(np_probs, ts_probs.numpy(), atol=1e-6)
    np.testing.assert_allclose(np_ev, ts_ev.double().numpy(), rtol=1e-6)
    np.testing.assert_allclose(runtime.appearance(x), scripted.log_evidence_parts(torch.from_numpy(x))[1].numpy(),
                               rtol=0, atol=1e-9)
    # a file written before the appearance model: log P(frame) is the pixel network's alone
    with np.load(npz) as data:
        arrays = {k: data[k] for k in data.files if not k.startswith("appearance_")}
    old = tmp_path / "old.npz"
    np.savez(old, **arrays)
    old_probs, old_ev = load_npz(old).predict_with_evidence(x)
    np.testing.assert_allclose(old_ev, np_ev - runtime.appearance(x), rtol=1e-9)
    assert np.array_equal(old_probs, np_probs)
    # a file of features version 1 (colour grid and global statistics, no edge grid) scores as written
    frames1 = lit_frames(100, 14)
    g1 = fit_multivariate_gaussian(torch.from_numpy(np_features(frames1, 15, 16, version=1)), 1.0)
    v1 = NumpyAppearance({"appearance_version": np.array("frame_features/1"), "appearance_grid": np.array([15, 16]),
                          "appearance_mean": g1.mean.numpy(), "appearance_whiten": g1.whiten.numpy(),
                          "appearance_log_norm": np.array(g1.log_norm)}, "v1.npz")
    np.testing.assert_allclose(v1(x), g1(torch.from_numpy(np_features(x, 15, 16, version=1))).numpy(), rtol=0, atol=1e-9)
    # a file of the diagonal model (version 2, no appearance_lowrank) scores as written
    diag = fit_frame_appearance(frames1, rank=0)
    assert diag.describe()["covariance"] == "diagonal" and "appearance_lowrank" not in diag.arrays()
    np.testing.assert_allclose(NumpyAppearance(diag.arrays(), "diag.npz")(x), diag(torch.from_numpy(x)).numpy(), rtol=0, atol=1e-9)
    # a file of version 2 (the edge grid, low rank 40 shrunk 0.4: the default before version 3) scores as written
    v2 = fit_frame_appearance(frames1, rank=40, low_rank_shrinkage=0.4, version=2)
    assert v2.describe()["features"] == "frame_features/2" and str(v2.arrays()["appearance_version"]) == "frame_features/2"
    v2_torch = v2(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(NumpyAppearance(v2.arrays(), "v2.npz")(x), v2_torch, rtol=0, atol=1e-9)
    np.testing.assert_allclose(torch.jit.script(v2)(torch.from_numpy(x)).numpy(), v2_torch, rtol=0, atol=1e-9)
    assert with_app.appearance.describe()["rank"] == 20
    assert with_app.appearance.describe()["features"] == "frame_features/3"
    with np.load(npz) as data:
        wrong = {k: data[k] for k in data.files if k.startswith("appearance_")}
    wrong["appearance_lowrank"] = wrong["appearance_lowrank"][:, :10]
    with pytest.raises(PolicyFormatError, match="appearance_lowrank"):
        NumpyAppearance(wrong, "wrong.npz")
    bad = dict(arrays, appearance_version=np.array("frame_features/2"), appearance_grid=np.array([7, 16]))
    with pytest.raises(PolicyFormatError, match="appearance"):
        NumpyAppearance(bad, "bad.npz")
