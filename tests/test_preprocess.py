"""Preprocessing vs OpenCV, TorchScript equivalence, input validation."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from spn_torch.lane.preprocess import (
    VALID_METHODS,
    Preprocess,
    equalize_hist,
    gaussian_blur5,
    otsu_threshold,
    parse_method,
    resize_frame,
    to_gray,
)
from spn_torch.lane.render import Renderer, random_track, sample_poses

SHARED = Path(__file__).resolve().parents[2] / "shared"
ROBOT_FRAMES = SHARED / "data" / "robot_frames"
RECORDING = SHARED / "data" / "pi_car_recording" / "toy_data"


def _real_frames() -> list[np.ndarray]:
    if not ROBOT_FRAMES.is_dir():
        pytest.skip(f"shared data not found at {ROBOT_FRAMES}")
    frames = [cv2.imread(str(p)) for p in sorted(ROBOT_FRAMES.glob("*.png"))]
    frames += [resize_frame(cv2.imread(str(p))) for p in sorted(RECORDING.glob("*.png"))]
    return frames


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    """Real frames + synthetic frames + random noise + a constant image, (n, 45, 80, 3)."""
    real = _real_frames()
    tr = random_track(3)
    synth = Renderer(tr).render_batch(sample_poses(tr, 16, np.random.default_rng(0)), seed=1)
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (4, 45, 80, 3), dtype=np.uint8)
    const = np.full((1, 45, 80, 3), 77, np.uint8)
    return np.concatenate([np.stack(real), synth, noise, const])


def _gray_cv(frames):
    return np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames])


def test_gray_bit_exact(frames):
    ours = to_gray(torch.from_numpy(frames)).numpy()
    assert np.array_equal(ours, _gray_cv(frames))


def test_legacy_gray_within_one_level(frames):
    legacy = to_gray(torch.from_numpy(frames), legacy_gray=True).numpy().astype(int)
    assert np.abs(legacy - _gray_cv(frames)).max() <= 1


def test_blur_bit_exact(frames):
    gray = _gray_cv(frames)
    ours = gaussian_blur5(torch.from_numpy(gray.astype(np.int64))).numpy()
    assert np.array_equal(ours, np.stack([cv2.GaussianBlur(g, (5, 5), 0) for g in gray]))


def test_otsu_matches_opencv(frames):
    blurred = np.stack([cv2.GaussianBlur(g, (5, 5), 0) for g in _gray_cv(frames)])
    thr = otsu_threshold(torch.from_numpy(blurred.astype(np.int64))).numpy()
    for img, t in zip(blurred, thr):
        t_cv, bin_cv = cv2.threshold(img, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        assert np.array_equal((img > t).astype(np.uint8), bin_cv)
        # equal, or an equivalent threshold inside a gap of the histogram
        lo, hi = sorted((int(t), int(t_cv)))
        assert t == t_cv or not np.any((img > lo) & (img <= hi))


def test_binarize_module_matches_opencv(frames):
    out = Preprocess("binarize")(torch.from_numpy(frames)).numpy()
    ref = [
        cv2.threshold(cv2.GaussianBlur(g, (5, 5), 0), 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)[1]
        for g in _gray_cv(frames)
    ]
    assert np.array_equal(out, np.stack(ref).reshape(len(frames), -1))


def test_equalize_bit_exact(frames):
    gray = _gray_cv(frames)
    ours = equalize_hist(torch.from_numpy(gray.astype(np.int64))).numpy()
    assert np.array_equal(ours, np.stack([cv2.equalizeHist(g) for g in gray]))


@pytest.mark.parametrize("method", VALID_METHODS)
def test_levels_and_script(frames, method):
    module = Preprocess(method)
    x = torch.from_numpy(frames)
    out = module(x)
    assert out.dtype == torch.int64 and out.shape == (len(frames), 3600)
    assert int(out.min()) >= 0 and int(out.max()) < module.num_levels
    scripted = torch.jit.script(module)
    assert torch.equal(scripted(x), out)
    assert scripted.num_levels == module.num_levels and scripted.method == method


def test_quantize_values(frames):
    gray = torch.from_numpy(_gray_cv(frames).astype(np.int64)).reshape(len(frames), -1)
    for n in range(2, 8):
        out = Preprocess(f"q{n}")(torch.from_numpy(frames))
        assert torch.equal(out, gray >> (8 - n))
        assert Preprocess(f"q{n}").num_levels == 2**n == Preprocess(f"q{n}_eq").num_levels
    eq = torch.from_numpy(np.stack([cv2.equalizeHist(g) for g in _gray_cv(frames)]).astype(np.int64))
    assert torch.equal(Preprocess("q3_eq")(torch.from_numpy(frames)), eq.reshape(len(frames), -1) >> 5)


def test_parse_method_errors():
    assert parse_method("q4_eq") == ("quantize", 4, True)
    with pytest.raises(ValueError, match="valid names are: none, binarize, q2"):
        parse_method("q8")
    with pytest.raises(ValueError, match="unknown preprocessing method"):
        Preprocess("otsu")


@pytest.mark.parametrize("scripted", [False, True])
def test_bad_input_raises(scripted):
    module = Preprocess("q4")
    if scripted:
        module = torch.jit.script(module)
    with pytest.raises((ValueError, RuntimeError, torch.jit.Error), match="uint8"):
        module(torch.zeros(1, 45, 80, 3, dtype=torch.float32))
    with pytest.raises((ValueError, RuntimeError, torch.jit.Error), match=r"\(batch, 45, 80, 3\)"):
        module(torch.zeros(1, 80, 45, 3, dtype=torch.uint8))
    with pytest.raises((ValueError, RuntimeError, torch.jit.Error), match=r"\(batch, 45, 80, 3\)"):
        module(torch.zeros(45, 80, 3, dtype=torch.uint8))


def test_export():
    ep = torch.export.export(Preprocess("binarize"), (torch.zeros(2, 45, 80, 3, dtype=torch.uint8),))
    x = torch.randint(0, 256, (2, 45, 80, 3), dtype=torch.uint8)
    assert torch.equal(ep.module()(x), Preprocess("binarize")(x))


def test_resize_frame():
    img = np.random.default_rng(0).integers(0, 256, (90, 160, 3), dtype=np.uint8)
    out = resize_frame(img)
    assert out.shape == (45, 80, 3) and np.array_equal(out, cv2.resize(img, (80, 45)))
    with pytest.raises(ValueError, match="BGR image"):
        resize_frame(img[..., 0])


@pytest.mark.parametrize("legacy", [False, True])
def test_binarize_module_equals_the_reference_chain(legacy: bool) -> None:
    """Preprocess('binarize') runs a matmul formulation; it must equal to_gray -> blur -> Otsu bit for bit."""
    rng = np.random.default_rng(11)
    frames = np.concatenate([rng.integers(0, 256, (40, 45, 80, 3)), np.zeros((2, 45, 80, 3)),
                             np.full((2, 45, 80, 3), 255), rng.integers(100, 103, (4, 45, 80, 3))]).astype(np.uint8)
    odd = np.zeros((3, 45, 80, 3), np.uint8)  # one bright pixel, one bright column, half bright: Otsu's class edges
    odd[0, 20, 40] = 255
    odd[1, :, 7] = 200
    odd[2, :, 40:] = 90
    frames = np.concatenate([frames, odd])
    x = torch.from_numpy(frames)
    blurred = gaussian_blur5(to_gray(x, legacy))
    expected = (blurred > otsu_threshold(blurred).view(-1, 1, 1)).to(torch.int64).reshape(len(frames), -1)
    pre = Preprocess("binarize", legacy_gray=legacy)
    assert torch.equal(pre(x), expected)
    scripted = torch.jit.script(pre)
    assert torch.equal(scripted(x), expected)
    for i in (0, 40, 42, 44, len(frames) - 3, len(frames) - 1):  # one frame runs its own matmul branch
        assert torch.equal(scripted(x[i : i + 1]), expected[i : i + 1])
