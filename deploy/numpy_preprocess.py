"""Frame preprocessing in numpy, bit-exact with the policy's torch version.

Mirrors ``spn_torch.lane.preprocess`` (which lives in the training package and must not be
imported here). ``preprocess(frames, method)``: uint8 ``(batch, 45, 80, 3)`` BGR -> int64
``(batch, 3600)`` levels, row-major over the 45x80 image. Methods: ``none``, ``binarize``,
``qN`` (N = 2..7), ``eq``, ``qN_eq``. The arithmetic follows OpenCV's fixed-point paths:
grayscale ``(R*9798 + G*19235 + B*3735 + 16384) >> 15`` (or the 14-bit OpenCV 2/3 formula
with ``legacy_gray``), 5x5 Gaussian blur ``[1 4 6 4 1]/16`` with reflect-101 borders,
Otsu threshold, ``equalizeHist`` LUT in float32.
"""

from __future__ import annotations

import numpy as np

from deploy.spec import INPUT_SHAPE, NUM_PIXELS

VALID_METHODS = (
    ["none", "binarize"] + [f"q{n}" for n in range(2, 8)] + ["eq"] + [f"q{n}_eq" for n in range(2, 8)]
)


def parse_method(name: str) -> tuple[str, int, bool]:
    """``(kind, bits, equalize)`` of a method name; ``ValueError`` listing valid names otherwise."""
    if name not in VALID_METHODS:
        raise ValueError(f"unknown preprocessing method {name!r}; valid names are: {', '.join(VALID_METHODS)}")
    if name == "none":
        return "none", 8, False
    if name == "binarize":
        return "binarize", 1, False
    if name == "eq":
        return "none", 8, True
    return "quantize", int(name[1]), name.endswith("_eq")


def num_levels(name: str) -> int:
    """Discrete levels produced by ``name`` (2 for binarize, ``2**N`` for qN, 256 otherwise)."""
    kind, bits, _ = parse_method(name)
    return 2 if kind == "binarize" else 2**bits


def to_gray(frames: np.ndarray, legacy_gray: bool = False) -> np.ndarray:
    """uint8 BGR ``(batch, H, W, 3)`` -> int64 gray ``(batch, H, W)``."""
    x = frames.astype(np.int64)
    b, g, r = x[..., 0], x[..., 1], x[..., 2]
    if legacy_gray:
        return (r * 4899 + g * 9617 + b * 1868 + 8192) >> 14
    return (r * 9798 + g * 19235 + b * 3735 + 16384) >> 15


def gaussian_blur5(gray: np.ndarray) -> np.ndarray:
    """``cv2.GaussianBlur(gray, (5, 5), 0)`` on int64 ``(batch, H, W)``, exact integer rounding."""
    x = np.pad(gray, ((0, 0), (2, 2), (2, 2)), mode="reflect")
    h, w = gray.shape[1], gray.shape[2]
    rows = x[:, :, 0:w] + 4 * x[:, :, 1 : w + 1] + 6 * x[:, :, 2 : w + 2] + 4 * x[:, :, 3 : w + 3] + x[:, :, 4 : w + 4]
    out = rows[:, 0:h] + 4 * rows[:, 1 : h + 1] + 6 * rows[:, 2 : h + 2] + 4 * rows[:, 3 : h + 3] + rows[:, 4 : h + 4]
    return (out + 128) >> 8


def _flat(gray: np.ndarray) -> np.ndarray:
    """``(batch, ...)`` -> ``(batch, pixels)``; an empty batch stays ``(0, pixels)``."""
    return gray.reshape(gray.shape[0], int(np.prod(gray.shape[1:], dtype=np.int64)))


def histogram256(gray: np.ndarray) -> np.ndarray:
    """Per-image 256-bin histogram: int64 ``(batch, ...)`` -> ``(batch, 256)``."""
    flat = _flat(gray)
    offsets = (np.arange(flat.shape[0], dtype=np.int64) * 256)[:, None]
    counts = np.bincount((flat + offsets).ravel(), minlength=256 * flat.shape[0])
    return counts.reshape(flat.shape[0], 256).astype(np.int64)


def otsu_threshold(gray: np.ndarray) -> np.ndarray:
    """Per-image Otsu threshold ``(batch,)`` (first maximum of the between-class variance)."""
    hist = histogram256(gray).astype(np.float64)
    p = hist / hist.sum(axis=1, keepdims=True)
    levels = np.arange(256, dtype=np.float64)
    q1 = np.cumsum(p, axis=1)
    m1 = np.cumsum(p * levels, axis=1)
    mu = m1[:, -1:]
    q2 = 1.0 - q1
    eps = 1.1920928955078125e-07
    valid = (np.minimum(q1, q2) >= eps) & (np.maximum(q1, q2) <= 1.0 - eps)
    mu1 = m1 / np.where(valid, q1, 1.0)
    mu2 = (mu - m1) / np.where(valid, q2, 1.0)
    diff = mu1 - mu2
    sigma = np.where(valid, q1 * q2 * (diff * diff), 0.0)
    return np.argmax(sigma, axis=1)


def equalize_hist(gray: np.ndarray) -> np.ndarray:
    """Per-image ``cv2.equalizeHist`` on int64 ``(batch, H, W)`` (float32 LUT, round half even)."""
    hist = histogram256(gray)
    total = hist.sum(axis=1, keepdims=True)
    cdf = np.cumsum(hist, axis=1)
    first = np.argmax(hist > 0, axis=1)[:, None]
    h_min = np.take_along_axis(hist, first, axis=1)
    denom = (total - h_min).astype(np.float32)
    constant = denom == 0
    scale = np.float32(255.0) / np.where(constant, np.float32(1.0), denom)
    lut = np.clip(np.round((cdf - h_min).astype(np.float32) * scale), 0, 255).astype(np.int64)
    flat = _flat(gray)
    mapped = np.where(constant, flat, np.take_along_axis(lut, flat, axis=1))
    return mapped.reshape(gray.shape)


def _reflect101_blur(n: int) -> np.ndarray:
    """``(n, n)`` float32 ``A`` with ``A @ v`` the unnormalized ``[1, 4, 6, 4, 1]`` filter of ``v`` (reflect-101)."""
    a = np.zeros((n, n), np.float32)
    j = np.arange(n)[:, None] + np.arange(-2, 3)[None, :]  # (n, 5) source index of each tap
    j = np.abs(j)
    j = np.where(j >= n, 2 * (n - 1) - j, j)
    np.add.at(a, (np.repeat(np.arange(n), 5), j.ravel()), np.tile(np.float32([1, 4, 6, 4, 1]), n))
    return a


_MATRICES: dict = {}


def _binarize_matrices(legacy_gray: bool) -> tuple:
    """``(gray (3,) BGR weights, blur rows (45, 45) / 256, blur columns transposed (80, 80))`` float32, cached."""
    if legacy_gray not in _MATRICES:
        weights = (1868.0, 9617.0, 4899.0, 2.0 ** -14) if legacy_gray else (3735.0, 19235.0, 9798.0, 2.0 ** -15)
        gray = np.float32(weights[:3]) * np.float32(weights[3])
        rows = _reflect101_blur(INPUT_SHAPE[0]) * np.float32(1.0 / 256.0)
        _MATRICES[legacy_gray] = (gray, rows,
                                  np.ascontiguousarray(_reflect101_blur(INPUT_SHAPE[1]).T))
    return _MATRICES[legacy_gray]


def _blurred_gray(frames: np.ndarray, legacy_gray: bool) -> np.ndarray:
    """``gaussian_blur5(to_gray(frames))`` int64 ``(batch, 45, 80)`` as three float32 matmuls of
    integers: exact, because every product and partial sum is an integer times a power of two
    below 2**24 (the rounding shifts are folded into the matrices, ``floor(v + 0.5)`` rounds)."""
    gray_w, blur_rows, blur_cols_t = _binarize_matrices(legacy_gray)
    b = frames.shape[0]
    # one matrix-vector product over the pixels' BGR triples (faster than a block matmul (b * 225, 48) @ (48, 16))
    gray = np.floor(frames.reshape(b * 3600, 3).astype(np.float32) @ gray_w + np.float32(0.5))
    cols = gray.reshape(b, 45, 80) @ blur_cols_t
    return (np.matmul(blur_rows, cols) + np.float32(0.5)).astype(np.int64)  # values >= 0.5: the cast floors


_OTSU_MOMENTS = np.stack([np.ones(256), np.arange(256, dtype=np.float64)])[:, None, :]  # (2, 1, 256): 1, level


def _binarize_levels(blurred: np.ndarray) -> np.ndarray:
    """``blurred > otsu_threshold(blurred)`` as int64 ``(batch, pixels)`` from int64 ``(batch, ...)``
    in few numpy calls: an unweighted ``bincount`` per frame (one with frame offsets for a batch),
    both cumulative sums in one ``cumsum`` over ``(2, batch, 256)``, and the between-class
    variance with the operations of :func:`otsu_threshold` at every valid threshold, so the
    thresholds are the same (as in ``spn_torch.lane.preprocess``: ``min(q1, q2) >= eps`` is the
    whole validity test, the divisions run unguarded and ``where`` discards the invalid bins)."""
    flat = _flat(blurred)
    b, n = flat.shape
    if b == 1:
        hist = np.bincount(flat[0], minlength=256)[None, :]
    else:
        offsets = (np.arange(b, dtype=np.int64) * 256)[:, None]
        hist = np.bincount((flat + offsets).ravel(), minlength=256 * b).reshape(b, 256)
    q1, m1 = np.cumsum((hist / float(n)) * _OTSU_MOMENTS, axis=2)  # (b, 256) each
    q2 = 1.0 - q1
    with np.errstate(divide="ignore", invalid="ignore"):  # empty classes: discarded below
        d = m1 / q1 - (m1[:, 255:] - m1) / q2
        sigma = np.where(np.minimum(q1, q2) >= 1.1920928955078125e-07, q1 * q2 * (d * d), 0.0)
    return (flat > np.argmax(sigma, axis=1)[:, None]).astype(np.int64)


def preprocess(frames: np.ndarray, method: str, legacy_gray: bool = False) -> np.ndarray:
    """uint8 ``(batch, 45, 80, 3)`` BGR frames -> int64 ``(batch, 3600)`` levels of ``method``."""
    kind, bits, equalize = parse_method(method)
    frames = np.asarray(frames)
    if frames.dtype != np.uint8:
        raise ValueError(f"preprocess expects uint8 frames (batch, 45, 80, 3), got dtype {frames.dtype}")
    if frames.ndim != 4 or frames.shape[1:] != INPUT_SHAPE:
        raise ValueError(f"preprocess expects frames of shape (batch, 45, 80, 3) BGR, got {frames.shape}")
    if kind == "binarize":
        out = _binarize_levels(_blurred_gray(frames, legacy_gray))  # _blurred_gray = gaussian_blur5(to_gray(frames))
    else:
        gray = to_gray(frames, legacy_gray)
        if equalize:
            gray = equalize_hist(gray)
        out = gray >> (8 - bits)
    return out.reshape(frames.shape[0], NUM_PIXELS)
