"""Pictures of what an SPN policy learned: per class the MPE frame, samples from P(x | y), the
completion of a half-covered frame, and a per-pixel map of how much each pixel moves
log P(y | x).

The queries are exact and batched: MPE by max-product + backtracking, samples by ancestral
sampling, and the sensitivity map by one batch of ``p`` rows, row ``i`` with pixel ``i``
marginalized: ``delta_i = log P(y | x) - log P(y | x without pixel i)`` (positive: the pixel
supports ``y``). Functions take any compiled SPN with a class variable; :func:`write_insight`
runs them on a lane policy and writes PNGs (and TensorBoard images) into a run folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Tuple

import numpy as np
import torch
from torch import Tensor

from deploy.spec import ACTIONS


def _class_rows(num_vars: int, class_var: int, num_classes: int, repeat: int = 1) -> Tuple[Tensor, Tensor]:
    """Rows ``(num_classes * repeat, num_vars)``: every variable missing except the class (0, 0.., 1, ..)."""
    y = torch.arange(num_classes).repeat_interleave(repeat)
    rows = torch.zeros(len(y), num_vars, dtype=torch.long)
    rows[:, class_var] = y
    missing = torch.ones_like(rows, dtype=torch.bool)
    missing[:, class_var] = False
    return rows, missing


def _drop(rows: Tensor, class_var: int) -> Tensor:
    keep = torch.arange(rows.shape[1]) != class_var
    return rows[:, keep]


def class_mpe(spn: Any, class_var: int, num_classes: int) -> Tensor:
    """argmax_x P(x, y) for each class ``y``: ``(num_classes, num_vars - 1)`` float (class column dropped)."""
    rows, missing = _class_rows(int(spn.num_vars), class_var, num_classes)
    with torch.inference_mode():
        completed, _ = spn.mpe(rows, missing)
    return _drop(completed, class_var)


def class_samples(spn: Any, class_var: int, num_classes: int, per_class: int, seed: int = 0) -> Tensor:
    """Exact draws from P(x | y): ``(num_classes, per_class, num_vars - 1)`` float."""
    rows, missing = _class_rows(int(spn.num_vars), class_var, num_classes, per_class)
    torch.manual_seed(seed)
    with torch.inference_mode():
        drawn = spn.sample(rows, missing)
    return _drop(drawn, class_var).view(num_classes, per_class, -1)


def complete(spn: Any, rows: Tensor, missing: Tensor) -> Tensor:
    """MPE completion of the ``missing`` entries of ``rows`` ``(b, num_vars)``: ``(b, num_vars)`` float."""
    with torch.inference_mode():
        completed, _ = spn.mpe(rows, missing)
    return completed


def half_mask(shape: Tuple[int, int], half: str = "bottom") -> Tensor:
    """bool ``(h * w,)``: the ``top``/``bottom``/``left``/``right`` half of an ``(h, w)`` image."""
    h, w = shape
    m = torch.zeros(h, w, dtype=torch.bool)
    if half == "bottom":
        m[h // 2 :] = True
    elif half == "top":
        m[: h // 2] = True
    elif half == "left":
        m[:, : w // 2] = True
    elif half == "right":
        m[:, w // 2 :] = True
    else:
        raise ValueError(f"half must be top, bottom, left or right, got {half!r}")
    return m.flatten()


def _measure(log_post: Tensor, y: int, measure: str) -> Tensor:
    """``log P(y | .)`` or the log-odds ``log P(y | .) - log P(not y | .)`` from log posteriors ``(..., C)``."""
    if measure == "posterior":
        return log_post[..., y]
    if measure == "log_odds":
        others = torch.cat([log_post[..., :y], log_post[..., y + 1 :]], -1)
        return log_post[..., y] - torch.logsumexp(others, -1)
    raise ValueError(f"sensitivity measure must be 'posterior' or 'log_odds', got {measure!r}")


def sensitivity_bruteforce(spn: Any, pixels: Tensor, class_var: int, num_classes: int, target: int | None = None,
                           batch: int = 256, measure: str = "posterior") -> Tuple[Tensor, int]:
    """Per-pixel change of log P(target | x) when that pixel is marginalized, by ``p`` extra rows.

    ``pixels``: ``(p,)`` observed values of the non-class variables (class at ``class_var == p``).
    Returns ``(delta (p,), target)``; ``target`` defaults to the predicted class. ``measure``
    ``log_odds`` uses ``log P(y | x) - log P(not y | x)`` instead, which still moves when the
    posterior is saturated (P(y | x) ~ 1 makes every posterior delta ~ 0). The reference for
    :func:`sensitivity` (same numbers, ``p`` times the work).
    """
    p = pixels.numel()
    row = torch.cat([pixels.flatten().long(), torch.zeros(1, dtype=torch.long)]).unsqueeze(0)
    with torch.inference_mode():
        full = spn.class_log_posterior(row, class_var, num_classes, torch.zeros(1, p + 1, dtype=torch.bool))[0]
        y = int(full.argmax()) if target is None else int(target)
        out = []
        for i in range(0, p, batch):  # chunks of the identity mask: row j misses pixel i + j
            idx = torch.arange(i, min(p, i + batch))
            missing = torch.zeros(len(idx), p + 1, dtype=torch.bool)
            missing[torch.arange(len(idx)), idx] = True
            out.append(_measure(spn.class_log_posterior(row.expand(len(idx), -1), class_var, num_classes, missing), y, measure))
    return _measure(full, y, measure) - torch.cat(out), y


def sensitivity(spn: Any, pixels: Tensor, class_var: int, num_classes: int, target: int | None = None,
                min_leaf_log: float = -30.0, measure: str = "posterior") -> Tuple[Tensor, int]:
    """Same as :func:`sensitivity_bruteforce` with one forward and one backward pass.

    S(x, y) is linear in the leaf values of any one variable i (decomposability), so
    ``S(x without i, y) = S + sum_{leaves L of i} dS/dL (M_L - L)`` with ``M_L`` the leaf's
    marginalized value. With ``g_L = d log S / d log L`` (autograd in log space) the ratio is
    ``1 + sum_L g_L (exp(log M_L - log L) - 1)``, exact for every pixel at once. Leaves with
    ``log L < min_leaf_log`` (deterministic indicators) make this ill-conditioned: then it falls
    back to the brute-force batch.
    """
    p = pixels.numel()
    y_all = torch.arange(num_classes)
    rows = torch.cat([pixels.flatten().long().unsqueeze(0).expand(num_classes, -1), y_all.unsqueeze(1)], 1)
    observed = torch.zeros_like(rows, dtype=torch.bool)
    marg = torch.ones_like(rows, dtype=torch.bool)
    marg[:, class_var] = False
    with torch.no_grad():
        leaves = spn.leaf_values(rows, observed, False)  # (C, num_leaves) log L
        leaves_m = spn.leaf_values(rows, marg, False)  # log M_L
    var = torch.cat([spn.categorical.var, spn.gaussian.var])
    on_pixel = var != class_var
    if bool((leaves[:, on_pixel] < min_leaf_log).any()):
        return sensitivity_bruteforce(spn, pixels, class_var, num_classes, target, measure=measure)
    with torch.enable_grad():
        lv = leaves.detach().clone().requires_grad_(True)
        propagate = spn.propagate if hasattr(spn, "propagate") else spn._propagate  # older policy.pt files
        root = propagate(lv, False)[:, -1]  # (C,) log S(x, y)
        (g,) = torch.autograd.grad(root.sum(), lv)
    g = g.to(torch.float64)
    change = g * (torch.exp((leaves_m - leaves).to(torch.float64)) - 1.0)  # (C, num_leaves)
    change = change[:, on_pixel]
    ratio = torch.zeros(num_classes, p + 1, dtype=torch.float64).index_add_(1, var[on_pixel], change) + 1.0
    log_full = root.detach().to(torch.float64)  # (C,)
    log_marg = log_full.unsqueeze(1) + torch.log(ratio.clamp_min(1e-300))  # (C, p + 1)
    post_full = log_full - torch.logsumexp(log_full, 0)
    post_marg = log_marg - torch.logsumexp(log_marg, 0, keepdim=True)
    y = int(post_full.argmax()) if target is None else int(target)
    keep = torch.arange(p + 1) != class_var
    delta = _measure(post_full, y, measure) - _measure(post_marg.T, y, measure)[keep]
    return delta.to(torch.float32), y


# ------------------------------------------------------------------ images
def levels_image(levels: np.ndarray, num_levels: int, shape: Tuple[int, int] = (45, 80), scale: int = 4) -> np.ndarray:
    """uint8 gray ``(h * scale, w * scale)``: levels ``0 .. num_levels - 1`` mapped to 0..255, upscaled."""
    img = np.asarray(levels, dtype=np.float64).reshape(shape) * (255.0 / max(1, num_levels - 1))
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return np.kron(img, np.ones((scale, scale), np.uint8))


def signed_map_image(values: np.ndarray, shape: Tuple[int, int] = (45, 80), scale: int = 4) -> np.ndarray:
    """uint8 BGR ``(h * scale, w * scale, 3)``: red where positive, blue where negative, white at 0,
    scaled by the largest magnitude."""
    v = np.asarray(values, dtype=np.float64).reshape(shape)
    v = v / max(float(np.abs(v).max()), 1e-12)
    fade = 255.0 * (1.0 - np.abs(v))
    img = np.stack([np.where(v < 0, 255.0, fade), fade, np.where(v > 0, 255.0, fade)], -1)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return np.repeat(np.repeat(img, scale, 0), scale, 1)


def _row_of(images: List[np.ndarray], gap: int = 4) -> np.ndarray:
    """Concatenate images (gray or BGR, same height) left to right with a grey gap."""
    images = [im if im.ndim == 3 else np.repeat(im[..., None], 3, 2) for im in images]
    sep = np.full((images[0].shape[0], gap, 3), 128, np.uint8)
    parts: List[np.ndarray] = []
    for im in images:
        parts += [im, sep]
    return np.concatenate(parts[:-1], 1)


# ------------------------------------------------------------------ lane policies
def write_insight(policy: Any, frames: np.ndarray, labels: np.ndarray, out_dir: str | Path, writer: Any = None,
                  per_class: int = 6, half: str = "bottom", seed: int = 0) -> Dict[str, Any]:
    """Write the pictures of an SPN lane policy (eager or TorchScript) into ``out_dir``.

    Per class: ``mpe_<A>.png`` (MPE frame), ``samples_<A>.png`` (``per_class`` draws from
    P(x | y)), ``completion_<A>.png`` (a test frame, the frame with its ``half`` covered and
    the MPE completion given the rest and the class) and ``sensitivity_<A>.png`` (the frame, its
    per-pixel map of log P(y | x) and of the log-odds of y; red: the pixel supports y), each a
    titled figure with axes and colour bars (:mod:`spn_torch.lane.insight_figures`). With a
    TensorBoard ``writer`` the same figures go to ``insight/*``.
    ``frames`` uint8 ``(n, 45, 80, 3)``, ``labels`` ``(n,)``. Returns paths and summary numbers.
    """
    from spn_torch.lane import insight_figures as fig

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    spn, cv, nc = policy.spn, int(policy.class_var), int(policy.num_classes)
    nl = int(policy.preprocess.num_levels)
    pre = _preprocess_name(policy)
    with torch.inference_mode():
        levels = policy.preprocess(torch.from_numpy(np.ascontiguousarray(frames)))
    mpe = class_mpe(spn, cv, nc).numpy()
    samples = class_samples(spn, cv, nc, per_class, seed).numpy()
    cover = half_mask((45, 80), half)
    result: Dict[str, Any] = {"files": [], "sensitivity": {}}
    images: Dict[str, np.ndarray] = {}  # RGB figures
    for c in range(nc):
        name = ACTIONS[c] if c < len(ACTIONS) else str(c)
        images[f"mpe_{name}"] = fig.mpe_figure(mpe[c], nl, name, pre)
        images[f"samples_{name}"] = fig.samples_figure(list(samples[c]), nl, name, pre)
        idx = np.flatnonzero(np.asarray(labels) == c)
        if len(idx) == 0:
            continue
        x = levels[int(idx[0])]
        row = torch.cat([x, torch.tensor([c])]).unsqueeze(0)
        missing = torch.cat([cover, torch.zeros(1, dtype=torch.bool)]).unsqueeze(0)
        filled = complete(spn, row, missing)[0, :cv].numpy()
        images[f"completion_{name}"] = fig.completion_figure(x.numpy(), cover.numpy(), filled, nl, name, half, pre)
        delta, _ = sensitivity(spn, x, cv, nc, target=c)
        odds, _ = sensitivity(spn, x, cv, nc, target=c, measure="log_odds")
        images[f"sensitivity_{name}"] = fig.sensitivity_figure(x.numpy(), delta.numpy(), odds.numpy(), nl, name, pre)
        result["sensitivity"][name] = {"posterior_max_abs": float(delta.abs().max()),
                                       "log_odds_max_abs": float(odds.abs().max())}
    import cv2

    for key, img in images.items():
        path = out_dir / f"{key}.png"
        cv2.imwrite(str(path), img[..., ::-1])
        result["files"].append(str(path))
        if writer is not None:
            writer.add_image(f"insight/{key}", np.ascontiguousarray(img), 0, dataformats="HWC")
    return result


def _preprocess_name(policy: Any) -> str:
    method = getattr(policy.preprocess, "method", None)
    if isinstance(method, str):
        return method
    try:
        import json

        return str(json.loads(policy.metadata).get("preprocess", "?"))
    except (AttributeError, ValueError, TypeError):
        return "?"
