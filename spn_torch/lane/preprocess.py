"""Frame preprocessing as torch ops, shared by training and the exported policy.

The paper (section 4) compares several ways of turning a camera frame into the discrete
variables of the SPN:

=========  ======  ==========  ==================================================
name       symbol  levels      meaning
=========  ======  ==========  ==================================================
none       ∅       256         grayscale value
binarize   B       2           5x5 Gaussian blur, then per-image Otsu threshold
qN         Qn      2**N        N-bit quantization of gray (N = 2..7)
eq         E       256         per-image histogram equalization
qN_eq      En      2**N        equalization, then N-bit quantization
=========  ======  ==========  ==================================================

Every step is written with batched tensor ops (no ``.item()``, no data-dependent Python
control flow) so :class:`Preprocess` works eagerly, under :func:`torch.jit.script` and
under ``torch.export``. The integer paths reproduce OpenCV bit-exactly (see
``tests/test_preprocess.py`` and ``docs/data.md``).
"""

import cv2
import numpy as np
import torch
from torch import nn

# The method names are a contract with the robot's numpy runtime and are defined once there
# (spn_torch.lane may import deploy, never the other way round); re-exported here.
from deploy.numpy_preprocess import VALID_METHODS, num_levels, parse_method
from deploy.spec import FRAME_HEIGHT, FRAME_WIDTH, NUM_PIXELS  # noqa: F401 - NUM_PIXELS re-exported
from deploy.spec import INPUT_SHAPE as FRAME_SHAPE  # noqa: F401 - re-exported for callers


def to_gray(frames: torch.Tensor, legacy_gray: bool = False) -> torch.Tensor:
    """BGR uint8 ``(batch, H, W, 3)`` -> gray int64 ``(batch, H, W)`` in 0..255.

    Fixed-point formula of ``cv2.cvtColor(..., COLOR_BGR2GRAY)`` in OpenCV 4.x/5.x (bit-exact):
    ``Y = (R*9798 + G*19235 + B*3735 + 16384) >> 15``. With ``legacy_gray=True`` the
    14-bit formula of OpenCV 2.x/3.x, ``(R*4899 + G*9617 + B*1868 + 8192) >> 14``, which
    differs by at most one level on a few pixels.
    """
    x = frames.to(torch.int64)
    if legacy_gray:
        return (x[..., 2] * 4899 + x[..., 1] * 9617 + x[..., 0] * 1868 + 8192) >> 14
    return (x[..., 2] * 9798 + x[..., 1] * 19235 + x[..., 0] * 3735 + 16384) >> 15


def gaussian_blur5(gray: torch.Tensor) -> torch.Tensor:
    """``cv2.GaussianBlur(gray, (5, 5), 0)`` on int64 ``(batch, H, W)`` images.

    OpenCV's kernel for ksize 5 and sigma 0 is ``[1, 4, 6, 4, 1] / 16``; its bit-exact 8-bit
    path sums exactly and rounds half up, i.e. ``(sum k_i k_j x + 128) >> 8``. The border
    is ``BORDER_REFLECT_101`` (torch's ``"reflect"`` padding).
    """
    x = gray.to(torch.float32).unsqueeze(1)
    x = torch.nn.functional.pad(x, (2, 2, 2, 2), mode="reflect").squeeze(1).to(torch.int64)
    h = x.shape[1] - 4
    w = x.shape[2] - 4
    rows = (
        x[:, :, 0:w] + 4 * x[:, :, 1 : w + 1] + 6 * x[:, :, 2 : w + 2]
        + 4 * x[:, :, 3 : w + 3] + x[:, :, 4 : w + 4]
    )
    out = (
        rows[:, 0:h] + 4 * rows[:, 1 : h + 1] + 6 * rows[:, 2 : h + 2]
        + 4 * rows[:, 3 : h + 3] + rows[:, 4 : h + 4]
    )
    return (out + 128) >> 8


def histogram256(gray: torch.Tensor) -> torch.Tensor:
    """Per-image 256-bin histogram: int64 ``(batch, ...)`` -> int64 ``(batch, 256)`` (empty batch: ``(0, 256)``)."""
    flat = torch.flatten(gray, 1)
    hist = torch.zeros(flat.shape[0], 256, dtype=torch.int64, device=gray.device)
    return hist.scatter_add_(1, flat, torch.ones_like(flat))


def otsu_threshold(gray: torch.Tensor) -> torch.Tensor:
    """Per-image Otsu threshold like ``cv2.threshold(..., THRESH_OTSU)``.

    ``gray``: int64 ``(batch, H, W)`` -> int64 ``(batch,)``. Pixels ``> threshold`` are
    foreground. The between-class variance ``q1 q2 (mu1 - mu2)^2`` is evaluated for every
    candidate in float64 from cumulative sums; the first maximum wins, thresholds where one
    class is (numerically) empty are skipped, and a constant image gives 0, as in OpenCV.
    """
    hist = histogram256(gray).to(torch.float64)
    p = hist / hist.sum(dim=1, keepdim=True)
    levels = torch.arange(256, dtype=torch.float64, device=gray.device)
    q1 = torch.cumsum(p, dim=1)
    m1 = torch.cumsum(p * levels, dim=1)
    mu = m1[:, -1:]
    q2 = 1.0 - q1
    eps = 1.1920928955078125e-07  # FLT_EPSILON, as OpenCV
    valid = (torch.minimum(q1, q2) >= eps) & (torch.maximum(q1, q2) <= 1.0 - eps)
    safe_q1 = torch.where(valid, q1, torch.ones_like(q1))
    safe_q2 = torch.where(valid, q2, torch.ones_like(q2))
    mu1 = m1 / safe_q1
    mu2 = (mu - m1) / safe_q2
    sigma = q1 * q2 * (mu1 - mu2) ** 2
    sigma = torch.where(valid, sigma, torch.zeros_like(sigma))
    return torch.argmax(sigma, dim=1)


def equalize_hist(gray: torch.Tensor) -> torch.Tensor:
    """Per-image histogram equalization like ``cv2.equalizeHist``.

    ``gray``: int64 ``(batch, H, W)`` -> int64 ``(batch, H, W)``. OpenCV's LUT is
    ``round_half_even(float32(cdf - cdf_min) * float32(255 / (total - cdf_min)))`` where
    ``cdf_min`` is the count of the darkest occurring level; a constant image stays unchanged.
    """
    hist = histogram256(gray)
    total = hist.sum(dim=1, keepdim=True)
    cdf = torch.cumsum(hist, dim=1)
    first = torch.argmax((hist > 0).to(torch.int64), dim=1, keepdim=True)
    h_min = torch.gather(hist, 1, first)
    denom = (total - h_min).to(torch.float32)
    constant = denom == 0
    scale = torch.full_like(denom, 255.0) / torch.where(constant, torch.ones_like(denom), denom)
    lut = torch.round((cdf - h_min).to(torch.float32) * scale).clamp(0, 255).to(torch.int64)
    flat = torch.flatten(gray, 1)
    mapped = torch.gather(lut, 1, flat)
    mapped = torch.where(constant, flat, mapped)
    return mapped.reshape(gray.shape)


def reflect101_blur_matrix(n: int) -> torch.Tensor:
    """``(n, n)`` float32 matrix ``A`` with ``A @ v`` = the 1-D ``[1, 4, 6, 4, 1]`` filter of ``v``
    (unnormalized) under ``BORDER_REFLECT_101``; ``A_h @ gray @ A_w^T`` is the 5x5 blur times 256."""
    taps = (1.0, 4.0, 6.0, 4.0, 1.0)
    a = torch.zeros(n, n, dtype=torch.float32)
    for i in range(n):  # built once per module; n <= 80
        for off, w in zip(range(-2, 3), taps):
            j = abs(i + off)
            if j >= n:
                j = 2 * (n - 1) - j
            a[i, j] += w
    return a


class Preprocess(nn.Module):
    """Frames -> discrete levels.

    ``forward(frames)``: uint8 ``(batch, 45, 80, 3)`` BGR -> int64 ``(batch, 3600)`` with
    values in ``0 .. num_levels - 1`` (row-major flattening of the 45x80 image).

    Attributes: ``method`` (the name, see :data:`VALID_METHODS`) and ``num_levels``.
    ``legacy_gray`` selects the 14-bit grayscale of OpenCV 2.x/3.x (see :func:`to_gray`).
    """

    method: str
    num_levels: int
    kind: str
    bits: int
    equalize: bool
    legacy_gray: bool

    def __init__(self, method: str = "none", legacy_gray: bool = False) -> None:
        super().__init__()
        kind, bits, equalize = parse_method(method)
        self.method = method
        self.kind = kind
        self.bits = bits
        self.equalize = equalize
        self.num_levels = num_levels(method)
        self.legacy_gray = legacy_gray
        # the binarize path in few tensor ops (float32 is exact: every product and sum is an integer
        # times a power of two below 2**24, so the rounding shifts are folded into the matrices)
        weights = (1868.0, 9617.0, 4899.0, 2.0 ** -14) if legacy_gray else (3735.0, 19235.0, 9798.0, 2.0 ** -15)
        gray_weights = torch.tensor(weights[:3], dtype=torch.float32) * weights[3]
        # grayscale as one matrix-vector product over the pixels, (B * 3600, 3) BGR @ (3,) weights: on this
        # CPU (MKL) a quarter cheaper than the block GEMM (B * 225, 48) @ (48, 16) it replaced (docs/benchmarks.md
        # "Latency with the temperature map, 2026-12-22"), for one frame and for batches
        self.register_buffer("gray_weights", gray_weights, persistent=False)
        self.register_buffer("round_half", torch.full((1,), 0.5), persistent=False)
        # addmm(round_quarter, a, b, beta=2.0) adds the 0.5 (exactly 2 * 0.25) inside the GEMM: TorchScript's
        # graph executor splits an addmm with beta = alpha = 1 into mm + add (two kernels and a pass)
        self.register_buffer("round_quarter", torch.full((1,), 0.25), persistent=False)
        self.register_buffer("blur_rows", reflect101_blur_matrix(FRAME_SHAPE[0]) * (1.0 / 256.0), persistent=False)
        self.register_buffer("blur_cols_t", reflect101_blur_matrix(FRAME_SHAPE[1]).t().contiguous(), persistent=False)
        levels = torch.arange(256, dtype=torch.float64)
        self.register_buffer("otsu_moments", torch.stack([torch.ones_like(levels), levels]).view(2, 1, 256), persistent=False)
        self.register_buffer("pixel_count", torch.full((1,), float(NUM_PIXELS), dtype=torch.float64), persistent=False)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        if frames.dtype != torch.uint8:
            raise ValueError("Preprocess expects a uint8 tensor of frames (batch, 45, 80, 3)")
        if frames.dim() != 4 or frames.shape[1] != 45 or frames.shape[2] != 80 or frames.shape[3] != 3:
            raise ValueError("Preprocess expects frames of shape (batch, 45, 80, 3) in BGR order")
        return self.discretize(frames)

    def discretize(self, frames: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` without its input checks, for a caller that has made them (the policies do,
        on every call: a second check costs a few microseconds of a 0.2 ms frame)."""
        if self.kind == "binarize":
            return self._binarize(frames)
        gray = to_gray(frames, self.legacy_gray)
        if self.equalize:
            gray = equalize_hist(gray)
        return (gray >> (8 - self.bits)).reshape(frames.shape[0], 3600)  # explicit size: also for an empty batch (TorchScript needs the literal)

    def _binarize(self, frames: torch.Tensor) -> torch.Tensor:
        """:func:`to_gray` -> :func:`gaussian_blur5` -> :func:`otsu_threshold` -> ``>``, bit-exact with
        them (tests/test_preprocess.py) in a fraction of their tensor operations: grayscale (one
        matrix-vector product over the pixels' BGR triples) and blur as float32 matmuls of integers (exact)
        with the scale of the rounding shift folded in and the ``+ 0.5`` of ``floor(v + 0.5)`` (the
        rounding) added by ``addmv`` / ``addmm`` / ``baddbmm``, the last floor as the int32 cast (the values
        are positive), the histogram by one unweighted ``bincount`` (int64 counts, divided by the
        float64 pixel count into float64 frequencies in the same op), both cumulative sums
        of Otsu in one ``cumsum`` over ``(2, batch, 256)`` and the between-class variance in float64
        with the operations of :func:`otsu_threshold` at every valid threshold. Two shortcuts that
        change no result: ``min(q1, q2) >= eps`` is the whole validity test (with ``q2 = 1 - q1``
        it implies ``max(q1, q2) <= 1 - eps``: ``1 - q1`` is exact for ``q1 >= 0.5`` and rounding is
        monotone), and the divisions run unguarded because ``where`` discards the invalid bins; the
        second division and the difference are one ``addcdiv`` (``a + (-1) * b / c``: the same two
        roundings as ``a - b / c``). On 3600 pixels ``q1 * q2 >= eps`` is the same validity test
        (q1 and q2 lie within rounding, ~1e-13, of multiples of 1 / 3600: both at least that gives
        a product above 2.7e-4, either one near 0 a product below 1e-12), so the variance's own
        product ``q1 * q2`` serves it."""
        batch = frames.shape[0]
        if batch == 0:  # addmv broadcasts its (1,) bias to one element, not to zero rows
            return torch.zeros((0, 3600), dtype=torch.int64, device=frames.device)
        x = frames.to(torch.float32).view(batch * 3600, 3)
        gray = torch.addmv(self.round_quarter, x, self.gray_weights, beta=2.0).floor_().view(batch * 45, 80)
        cols = torch.mm(gray, self.blur_cols_t)  # (B * 45, 80)
        # the casts floor: the values are >= 0.5, truncation rounds down; explicit sizes: also for an empty batch
        if batch == 1:  # int32 levels (a cheaper cast than int64), counted without weights
            flat = torch.addmm(self.round_quarter, self.blur_rows, cols, beta=2.0).to(torch.int32).view(3600)  # (3600,): `> threshold (1, 1)` gives (1, 3600)
            hist = torch.bincount(flat, None, 256)  # (256,) int64 counts
        else:  # baddbmm (a broadcast matmul + 0.5 is several times slower), int32 halves the passes' bytes
            rows = torch.baddbmm(self.round_half.view(1, 1, 1), self.blur_rows.expand(batch, 45, 45), cols.view(batch, 45, 80))
            flat32 = rows.to(torch.int32).view(batch, 3600)
            bins = flat32 + torch.arange(batch, dtype=torch.int32, device=frames.device).view(batch, 1) * 256
            hist = torch.bincount(bins.view(-1), None, batch * 256).view(batch, 256)  # one bincount over frame-offset bins
            flat = flat32
        # (2, B, 256): p and p * level, summed (hist (256,) broadcasts as B = 1); int64 counts / a float64
        # (1,) tensor is float64 (as hist.double() / 3600.0, the conversion of the counts is exact) in one op
        moments = torch.cumsum((hist / self.pixel_count) * self.otsu_moments, dim=2)
        q1 = moments[0]  # two selects: cheaper than unbind's list
        m1 = moments[1]
        q2 = torch.rsub(q1, 1.0)
        d = torch.addcdiv(m1 / q1, m1.narrow(1, 255, 1) - m1, q2, value=-1.0)  # m1 / q1 - (mT - m1) / q2, the same rounding
        qq = q1 * q2
        # FLT_EPSILON, as OpenCV (see the docstring); masked in place (``where`` with a scalar builds a tensor per call)
        sigma = d.mul_(d).mul_(qq).masked_fill_(qq < 1.1920928955078125e-07, 0.0)  # d * d * qq (products commute exactly), in place
        threshold = torch.argmax(sigma, dim=1, keepdim=True)  # int64, compared with the int32 levels as they are (no cast)
        return (flat > threshold).to(torch.int64)

    def extra_repr(self) -> str:
        return f"method={self.method!r}, num_levels={self.num_levels}"


def resize_frame(img: np.ndarray) -> np.ndarray:
    """Resize a BGR image ``(H, W, 3)`` of any size to ``(45, 80, 3)``.

    Same call as the original robot project: ``cv2.resize(img, (80, 45))`` with the default
    ``INTER_LINEAR`` interpolation. A 2-D (gray) image is rejected.
    """
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"resize_frame expects a BGR image (H, W, 3), got shape {img.shape}")
    if img.dtype != np.uint8:
        raise ValueError(f"resize_frame expects uint8, got {img.dtype}")
    if img.shape[:2] == (FRAME_HEIGHT, FRAME_WIDTH):
        return np.ascontiguousarray(img)
    return cv2.resize(img, (FRAME_WIDTH, FRAME_HEIGHT))
