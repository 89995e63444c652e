"""Training-frame augmentation, the validation split and the calibration temperature."""

import numpy as np
import pytest

from spn_torch.lane.augment import AugmentConfig, augment_config, augment_frames, mirror_frames, shift_frames
from spn_torch.lane.splits import stratified_indices
from spn_torch.lane.temperature import calibration_metrics, fit_temperature, tempered_nll


def _frames(n: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, 45, 80, 3)).astype(np.uint8), rng.integers(0, 3, n)


def test_mirror_swaps_left_and_right() -> None:
    x, _ = _frames(3)
    flipped, y = mirror_frames(x, np.array([0, 1, 2]))
    assert y.tolist() == [0, 2, 1]
    assert np.array_equal(flipped[:, :, 0], x[:, :, -1]) and np.array_equal(mirror_frames(flipped, y)[0], x)


def test_shift_moves_content_and_replicates_the_border() -> None:
    x, _ = _frames(2)
    out = shift_frames(x, np.array([2, -3]), np.array([1, 0]))
    assert np.array_equal(out[0, 1:, 2:], x[0, :-1, :-2])  # right by 2, down by 1
    assert np.array_equal(out[0, 0, 2:], x[0, 0, :-2]) and np.array_equal(out[0, 1:, 0], x[0, :-1, 0])
    assert np.array_equal(out[1, :, :-3], x[1, :, 3:]) and np.array_equal(out[1, :, -1], x[1, :, -1])


def test_augment_frames_keeps_originals_and_is_deterministic() -> None:
    x, y = _frames()
    cfg = AugmentConfig(copies=3, shift=2, brightness=0.2, contrast=0.2)
    a, ya = augment_frames(x, y, cfg, seed=4)
    b, yb = augment_frames(x, y, cfg, seed=4)
    assert a.shape == (48, 45, 80, 3) and a.dtype == np.uint8 and np.array_equal(a, b) and np.array_equal(ya, yb)
    assert np.array_equal(a[:12], x) and np.array_equal(ya[:12], y)
    ups = np.flatnonzero(np.tile(y, 4) == 0)
    assert (ya[ups] == 0).all()  # UP stays UP under mirroring
    same, ys = augment_frames(x, y, AugmentConfig(copies=0), seed=4)
    assert same is x and ys is y


def test_bad_augment_fields_are_named() -> None:
    with pytest.raises(ValueError, match="'shift'"):
        AugmentConfig(shift=-1)
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['flip'\]"):
        augment_config({"name": "x", "flip": True})


def test_stratified_validation_split() -> None:
    labels = np.array([0] * 50 + [1] * 30 + [2] * 20)
    mask = stratified_indices(labels, 0.2, seed=3)
    assert np.bincount(labels[mask]).tolist() == [10, 6, 4]
    assert np.array_equal(mask, stratified_indices(labels, 0.2, seed=3))
    assert not stratified_indices(labels, 0.0, 0).any()


def test_temperature_undoes_a_known_overconfidence() -> None:
    rng = np.random.default_rng(0)
    n = 4000
    true_logits = rng.normal(0, 1.5, (n, 3))
    p = np.exp(true_logits) / np.exp(true_logits).sum(1, keepdims=True)
    labels = (rng.random(n)[:, None] > np.cumsum(p, 1)).sum(1)
    t = fit_temperature(3.0 * true_logits, labels)  # scores three times too sharp
    assert t == pytest.approx(3.0, rel=0.1)
    assert tempered_nll(3.0 * true_logits, labels, t) < tempered_nll(3.0 * true_logits, labels, 1.0)
    m = calibration_metrics(3.0 * true_logits, labels, t)
    assert m["ece"] < m["ece_raw"] and m["temperature"] == t
    with pytest.raises(ValueError, match="finite"):
        fit_temperature(np.array([[np.inf, 0.0, 0.0]]), np.array([0]))
