"""Readable figures of :mod:`spn_torch.lane.insight`'s pictures: titles, axes in pixels,
colour bars with units, the action and the preprocessing named.

Each function takes the numbers (preprocessed levels ``(45 * 80,)``, maps ``(45 * 80,)``) and
returns the figure as RGB ``uint8 (height, width, 3)``, for a PNG file and TensorBoard alike.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

SHAPE = (45, 80)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rgb(fig) -> np.ndarray:
    """The drawn figure as RGB ``(h, w, 3)`` uint8; closes it."""
    plt = _plt()
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return img


def _levels_panel(ax, levels: np.ndarray, num_levels: int, title: str):
    im = ax.imshow(np.asarray(levels, dtype=np.float64).reshape(SHAPE), cmap="gray", vmin=0,
                   vmax=max(1, num_levels - 1), interpolation="nearest")
    ax.set_title(title, fontsize=9)
    _pixel_axes(ax)
    ax.set_ylabel("y (pixel)", fontsize=8)
    return im


def _pixel_axes(ax) -> None:
    """Few ticks (drawing ticks is most of a figure's cost): x 0..79, y 0..44."""
    ax.set_xticks([0, 20, 40, 60, 79])
    ax.set_yticks([0, 22, 44])
    ax.set_xlabel("x (pixel)", fontsize=8)
    ax.tick_params(labelsize=7)


def _bar_ticks(cb) -> None:
    from matplotlib.ticker import MaxNLocator

    cb.locator = MaxNLocator(5)
    cb.update_ticks()
    cb.ax.tick_params(labelsize=7)


def _level_bar(fig, im, ax, num_levels: int) -> None:
    cb = fig.colorbar(im, ax=ax, fraction=0.035, pad=0.02)
    cb.set_label(f"level (0..{num_levels - 1})", fontsize=8)
    _bar_ticks(cb)


def mpe_figure(levels: np.ndarray, num_levels: int, action: str, preprocess: str) -> np.ndarray:
    """The most probable frame given the action (max-product MPE of P(x | y))."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 3.4), dpi=100)
    im = _levels_panel(ax, levels, num_levels, f"most probable frame given {action}\n(MPE of P(x | y={action}), {preprocess})")
    _level_bar(fig, im, ax, num_levels)
    fig.subplots_adjust(left=0.12, right=0.9, top=0.84, bottom=0.14)
    return _rgb(fig)


def samples_figure(samples: Sequence[np.ndarray], num_levels: int, action: str, preprocess: str) -> np.ndarray:
    """Exact draws from P(x | y), tiled in rows of three (one image, grey gaps between draws)."""
    plt = _plt()
    n = len(samples)
    cols = min(3, max(n, 1))
    rows = -(-n // cols)
    h, w = SHAPE
    gap = 3
    tiles = np.full((rows * (h + gap) - gap, cols * (w + gap) - gap), np.nan)
    for i, sample in enumerate(samples):
        r, c = divmod(i, cols)
        tiles[r * (h + gap): r * (h + gap) + h, c * (w + gap): c * (w + gap) + w] = np.asarray(sample, float).reshape(SHAPE)
    cmap = plt.get_cmap("gray").with_extremes(bad="0.85")
    fig, ax = plt.subplots(figsize=(2.6 * cols + 1.2, 1.6 * rows + 0.9), dpi=100)
    im = ax.imshow(tiles, cmap=cmap, vmin=0, vmax=max(1, num_levels - 1), interpolation="nearest")
    ax.set_title(f"{n} samples from P(x | y={action}) ({preprocess})", fontsize=10)
    ax.set_xticks([c * (w + gap) + w // 2 for c in range(cols)], [f"{c + 1}" for c in range(cols)], fontsize=7)
    ax.set_yticks([r * (h + gap) + h // 2 for r in range(rows)], [f"row {r + 1}" for r in range(rows)], fontsize=7)
    ax.set_xlabel(f"each draw {w} x {h} pixels", fontsize=8)
    _level_bar(fig, im, ax, num_levels)
    fig.subplots_adjust(left=0.08, right=0.9, top=0.86, bottom=0.14)
    return _rgb(fig)


def completion_figure(frame: np.ndarray, covered: np.ndarray, filled: np.ndarray, num_levels: int, action: str,
                      half: str, preprocess: str) -> np.ndarray:
    """A test frame, the frame with ``half`` covered (``covered`` bool ``(45 * 80,)``), and the
    MPE completion given the rest and the action."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(11, 2.9), dpi=100)
    _levels_panel(axes[0], frame, num_levels, f"test frame (action {action})")
    shown = np.asarray(frame, dtype=np.float64).copy()
    shown[np.asarray(covered, bool)] = np.nan
    cmap = _plt().get_cmap("gray").with_extremes(bad="tab:orange")
    axes[1].imshow(shown.reshape(SHAPE), cmap=cmap, vmin=0, vmax=max(1, num_levels - 1), interpolation="nearest")
    axes[1].set_title(f"{half} half hidden (orange)", fontsize=9)
    _pixel_axes(axes[1])
    im = _levels_panel(axes[2], filled, num_levels, f"MPE completion given the rest and {action}")
    axes[2].set_ylabel("")
    _level_bar(fig, im, axes[2], num_levels)
    fig.suptitle(f"completing a half-covered frame ({preprocess})", fontsize=10)
    fig.subplots_adjust(left=0.05, right=0.95, top=0.8, bottom=0.16, wspace=0.15)
    return _rgb(fig)


def _signed_panel(fig, ax, values: np.ndarray, title: str, unit: str) -> None:
    v = np.asarray(values, dtype=np.float64).reshape(SHAPE)
    top = float(np.abs(v).max())
    lim = top if top > 0 else 1.0
    im = ax.imshow(v, cmap="RdBu_r", vmin=-lim, vmax=lim, interpolation="nearest")
    ax.set_title(title if top > 0 else f"{title}\n(0 everywhere: no single pixel moves it)", fontsize=9)
    _pixel_axes(ax)
    cb = fig.colorbar(im, ax=ax, fraction=0.035, pad=0.02)
    cb.set_label(unit, fontsize=8)
    _bar_ticks(cb)


def sensitivity_figure(frame: np.ndarray, delta: np.ndarray, odds: np.ndarray, num_levels: int, action: str,
                       preprocess: str) -> np.ndarray:
    """The frame and, per pixel, how much observing it moves log P(y | x) and the log-odds of y
    (the value with the pixel minus the value with it marginalized; red: the pixel supports y)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.0), dpi=100)
    im = _levels_panel(axes[0], frame, num_levels, f"test frame (action {action}, {preprocess})")
    _level_bar(fig, im, axes[0], num_levels)
    _signed_panel(fig, axes[1], delta, f"pixel's effect on log P({action} | x)", "nats (red: supports, blue: against)")
    _signed_panel(fig, axes[2], odds, f"pixel's effect on the log-odds of {action}", "nats (red: supports, blue: against)")
    fig.suptitle(f"which pixels speak for {action}: log P(y | x) minus log P(y | x without the pixel)", fontsize=10)
    fig.subplots_adjust(left=0.05, right=0.96, top=0.8, bottom=0.16, wspace=0.3)
    return _rgb(fig)
