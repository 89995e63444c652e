"""Missing pixels: marginalize what the camera cannot see instead of guessing it.

An SPN sums unknown pixels out exactly (``P(y | observed pixels)``) in the same single pass as
a full evaluation. This module makes occlusion masks (random pixels, one block, saturated
glare), the three ways of classifying an occluded frame the benchmark compares:

* SPN marginalization (:func:`spn_marginal_posterior`),
* SPN with naive imputation: occluded levels replaced by the training per-pixel mean level
  (:func:`spn_imputed_posterior`),
* a network with zero-filling: occluded inputs set to 0 (:func:`net_zero_fill_posterior`),

and the accuracy-vs-occlusion curve (:func:`occlusion_curve`). Occlusion acts on the
preprocessed levels: the mask says which of the 3,600 level variables are unknown; the
frame's preprocessing itself (e.g. the per-image Otsu threshold) sees the whole frame.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from deploy.spec import FRAME_HEIGHT as H
from deploy.spec import FRAME_WIDTH as W
from deploy.spec import NUM_PIXELS  # noqa: F401 - kept as this module's name for the pixel count


# ------------------------------------------------------------------ masks
def random_pixel_mask(n: int, fraction: float, rng: np.random.Generator, shape: tuple[int, int] = (H, W)) -> np.ndarray:
    """bool ``(n, h, w)``: exactly ``round(fraction * h * w)`` random pixels missing per frame."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"occlusion fraction must be in [0, 1], got {fraction}")
    p = shape[0] * shape[1]
    k = int(round(fraction * p))
    ranks = np.argsort(rng.random((n, p)), axis=1).argsort(axis=1)
    return (ranks < k).reshape(n, *shape)


def block_mask(n: int, fraction: float, rng: np.random.Generator, shape: tuple[int, int] = (H, W)) -> np.ndarray:
    """bool ``(n, h, w)``: one axis-aligned block of about ``fraction`` of the image per frame,
    with the image's aspect ratio, at a uniformly random position."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"occlusion fraction must be in [0, 1], got {fraction}")
    h, w = shape
    bh = int(round(h * np.sqrt(fraction)))
    bw = int(round(w * np.sqrt(fraction)))
    top = rng.integers(0, h - bh + 1, n)
    left = rng.integers(0, w - bw + 1, n)
    rows = np.arange(h)[None, :, None]
    cols = np.arange(w)[None, None, :]
    return ((rows >= top[:, None, None]) & (rows < (top + bh)[:, None, None])
            & (cols >= left[:, None, None]) & (cols < (left + bw)[:, None, None]))


def saturated_pixel_mask(frames: np.ndarray, level: int = 250) -> np.ndarray:
    """bool ``(n, 45, 80)``: pixels whose every BGR channel is ``>= level`` (glare, blown-out
    highlights) in uint8 frames ``(n, 45, 80, 3)``; for the driver's ``forward_masked`` call."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"saturated_pixel_mask expects frames (n, H, W, 3), got shape {frames.shape}")
    return frames.min(axis=-1) >= level


MASKS: Dict[str, Callable[[int, float, np.random.Generator], np.ndarray]] = {
    "random": random_pixel_mask,
    "block": block_mask,
}


# ------------------------------------------------------------------ posteriors on levels
def _rows_with_class(levels: Tensor) -> Tensor:
    """``(n, 3600)`` levels -> ``(n, 3601)`` rows with a zero class column (ignored)."""
    return torch.cat([levels, torch.zeros(levels.shape[0], 1, dtype=levels.dtype)], 1)


def spn_marginal_posterior(spn: Any, levels: Tensor, missing: Tensor, class_var: int, num_classes: int) -> Tensor:
    """log P(y | observed pixels) ``(n, num_classes)``: the ``missing`` ``(n, p)`` pixels summed out.

    ``levels``: int ``(n, p)`` pixel values, the class being variable ``class_var == p``.
    """
    rows = _rows_with_class(levels)
    miss = torch.cat([missing.to(torch.bool), torch.zeros(len(levels), 1, dtype=torch.bool)], 1)
    return spn.class_log_posterior(rows, class_var, num_classes, miss)


def spn_imputed_posterior(spn: Any, levels: Tensor, missing: Tensor, fill: Tensor, class_var: int, num_classes: int) -> Tensor:
    """log P(y | imputed frame) ``(n, num_classes)``: missing pixels replaced by ``fill`` ``(p,)``."""
    filled = torch.where(missing.to(torch.bool), fill.to(levels.dtype).unsqueeze(0), levels)
    rows = _rows_with_class(filled)
    return spn.class_log_posterior(rows, class_var, num_classes, torch.zeros_like(rows, dtype=torch.bool))


def net_zero_fill_posterior(net: Any, levels: Tensor, missing: Tensor, scale: float) -> Tensor:
    """log-softmax ``(n, 3)`` of a network on ``levels * scale`` with missing inputs set to 0."""
    x = torch.where(missing.to(torch.bool), torch.zeros((), dtype=torch.float32), levels.to(torch.float32) * scale)
    return torch.log_softmax(net(x.view(len(levels), 1, H, W)), dim=1)


def mean_level_fill(train_levels: Tensor) -> Tensor:
    """Naive imputation values ``(p,)``: each pixel's training mean level, rounded."""
    return train_levels.to(torch.float64).mean(0).round().to(torch.long)


# ------------------------------------------------------------------ curves
def _accuracy(fn: Callable[[Tensor, Tensor], Tensor], levels: Tensor, masks: Tensor, labels: np.ndarray, batch: int) -> float:
    preds = []
    with torch.inference_mode():
        for i in range(0, len(levels), batch):
            preds.append(fn(levels[i : i + batch], masks[i : i + batch]).argmax(1).numpy())
    return float((np.concatenate(preds) == labels).mean())


def occlusion_curve(
    methods: Mapping[str, Callable[[Tensor, Tensor], Tensor]],
    levels: Tensor,
    labels: np.ndarray,
    fractions: Sequence[float] = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9),
    kind: str = "random",
    seed: int = 0,
    batch: int = 128,
    progress: bool = False,
) -> Dict[str, Dict[float, float]]:
    """Accuracy per method per occlusion fraction: ``{method: {fraction: accuracy}}``.

    ``methods`` map ``(levels (b, p), missing (b, p) bool) -> (b, 3)`` scores; every method sees
    the same masks (``kind``: ``random`` or ``block``, drawn from ``seed``). ``progress``: a
    bar over the (fraction, method) cells on stderr.
    """
    from spn_torch.lane.progress import bar

    if kind not in MASKS:
        raise ValueError(f"unknown occlusion kind {kind!r}; known: {', '.join(MASKS)}")
    out: Dict[str, Dict[float, float]] = {name: {} for name in methods}
    cells = bar(None, f"{kind} occlusion", "cell", progress, total=len(fractions) * len(methods))
    for frac in fractions:
        mask = MASKS[kind](len(levels), float(frac), np.random.default_rng(seed))
        masks = torch.from_numpy(mask.reshape(len(levels), -1))
        for name, fn in methods.items():
            cells.set_postfix_str(f"{name} at {frac:g}")
            out[name][float(frac)] = _accuracy(fn, levels, masks, np.asarray(labels), batch)
            cells.update(1)
    cells.close()
    return out


def policy_methods(spn_policy: Any, net_policy: Any | None, train_levels: Tensor) -> Dict[str, Callable[[Tensor, Tensor], Tensor]]:
    """The three benchmark methods for an SPN policy and (optionally) a network policy
    (eager or TorchScript ``policy.pt`` modules)."""
    spn, cv, nc = spn_policy.spn, int(spn_policy.class_var), int(spn_policy.num_classes)
    fill = mean_level_fill(train_levels)
    methods: Dict[str, Callable[[Tensor, Tensor], Tensor]] = {
        "spn_marginalize": lambda lv, m: spn_marginal_posterior(spn, lv, m, cv, nc),
        "spn_impute_mean": lambda lv, m: spn_imputed_posterior(spn, lv, m, fill, cv, nc),
    }
    if net_policy is not None:
        net, scale = net_policy.net, float(net_policy.scale)
        methods[f"{_model_name(net_policy)}_zero_fill"] = lambda lv, m: net_zero_fill_posterior(net, lv, m, scale)
    return methods


def _model_name(policy: Any) -> str:
    import json

    try:
        return str(json.loads(policy.metadata).get("model", "net"))
    except (AttributeError, ValueError, TypeError):
        return "net"
