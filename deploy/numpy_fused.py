"""The fused sum-product pass of the numpy tensorized runtime (``deploy/numpy_tensorized.py``).

Built once when a ``policy.npz`` is loaded, from the same arrays (the file format does not
change; every file the layer-by-layer evaluator reads, this pass reads too):

* **Stage 0 from one table.** When a first-stage patch has at most ``MAX_CONFIGS``
  configurations of its pixel levels (binarized 2x2 patches: 16), the leaves, the first
  products and the first sums of every configuration of every region are tabulated
  (``table`` ``(regions_0 * configs, K_0)``): a frame's region ``r`` reads row
  ``r * configs + sum_p level_p * levels ** p``. Pixels a border patch lacks (the grid is
  padded with log 1) do not change its row, so they read pixel 0.
* **One gather per product.** Each stage above reads its children through one precomputed
  index ``(patch, K, regions_out)`` into a frame's values of the stage below, channel-major
  ``(K, regions + 1)`` with a last column of 0 (log 1): the padding of the grid and the channel
  ``permutation`` are folded into the index, so a product is ``take + sum`` over the outer
  ``patch`` axis (no pad, reshape or take_along_axis copies).
* Sums are ``m + log(exp(x - m) @ w)`` with ``m`` the per-region maximum, as in the layered pass.
* **Layout for batches.** Values are channel-major ``(batch, K, regions)`` (stage 0 reads
  ``(K, batch, slots)`` from a channel-major table, slots child-major), so the maximum, the shift
  and the products reduce over outer axes, which numpy vectorizes (a reduction over a last axis
  of 8 channels is ten times slower); a batch runs in chunks of :data:`CHUNK` frames, whose
  temporaries stay in cache. Batch 256 costs 0.25 ms per frame instead of 0.38 (docs/benchmarks.md).

:class:`FusedPass` evaluates log S_c(x) (without the prior) of fully observed levels; the
values equal the layer-by-layer pass up to float64 rounding (tests/test_convspn_export.py).
"""

from __future__ import annotations

from typing import List

import numpy as np

MAX_CONFIGS = 256  # stage 0 is tabulated up to this many patch configurations (table: 15 MB at 920 regions, K = 8)
_CHUNK = 64  # configurations evaluated at once while tabulating
CHUNK = 32  # frames evaluated at once by FusedPass (a batch of 256: its temporaries stay in cache)


def _child_index(h: int, w: int, ph: int, pw: int, perm: np.ndarray, k: int) -> np.ndarray:
    """``(oh * ow, ph * pw, k)`` int64 index into the flattened ``(h * w * k)`` values of a stage's
    input grid plus one trailing log-1 entry (index ``h * w * k``): child ``(a, b)`` of output region
    ``(r, c)`` adds channel ``perm[a, b, j]`` of region ``(r * ph + a, c * pw + b)`` into product ``j``."""
    oh, ow = -(-h // ph), -(-w // pw)
    r = np.arange(oh)[:, None, None, None] * ph + np.arange(ph)[None, None, :, None]  # (oh, 1, ph, 1)
    c = np.arange(ow)[None, :, None, None] * pw + np.arange(pw)[None, None, None, :]  # (1, ow, 1, pw)
    real = (r < h) & (c < w)  # (oh, ow, ph, pw)
    base = (r * w + c) * k
    idx = base[..., None] + perm[None, None].astype(np.int64)  # (oh, ow, ph, pw, k)
    idx = np.where(real[..., None], idx, h * w * k)
    return idx.reshape(oh * ow, ph * pw, k)


class FusedPass:
    """log S_c(x) ``(batch, C)`` of fully observed levels ``(batch, H * W)`` in one table read for the
    first stage and the product above it, then one gather + sum + log-sum-exp per stage (see the
    module docstring).

    Args:
        leaf_table: ``(H * W * L, K)`` log P(level | pixel, component), row ``p * L + v``.
        stages: the ``_Stage`` objects of ``numpy_tensorized`` (grid, patch, permutation, weights);
            at least two.
        height, width, levels: the image and the levels per pixel.
    """

    def __init__(self, leaf_table: np.ndarray, stages: list, height: int, width: int, levels: int) -> None:
        assert len(stages) >= 2, "the fused pass needs two stages or more"
        first, second = stages[0], stages[1]
        size = first.ph * first.pw
        self.configs = levels ** size
        self.num_pixels = height * width
        self.powers = (levels ** np.arange(size)).astype(np.int64)  # (P,)
        k0 = first.k_out
        table = self._tabulate(leaf_table, first, height, width, levels)  # (regions_0, configs, K_0)
        # the stage-1 products read stage-0 regions in "slots" (children side by side); a slot's block
        # holds its region's table with the channels in the order the product reads them
        child = _child_index(first.oh, first.ow, second.ph, second.pw, second.perm, k0)  # (regions_1, P_1, K_0)
        self.children = child.shape[:2]
        pad = child[..., 0].reshape(-1) == first.oh * first.ow * k0  # padding slots: log 1
        region = np.where(pad, 0, child[..., 0].reshape(-1) // k0)  # (slots,)
        blocks = np.take_along_axis(table[region], (child.reshape(-1, k0) % k0)[:, None, :], axis=2)
        blocks[pad] = 0.0
        # channel-major (K_0, slots * configs): a frame batch reads (K_0, batch, slots) in one take
        self.table = np.ascontiguousarray(blocks.reshape(-1, k0).T)
        # pixel of each patch offset of each slot's region (row-major); border pixels a patch lacks: pixel 0
        pix = _child_index(height, width, first.ph, first.pw, np.zeros((first.ph, first.pw, 1), np.int64), 1)[..., 0]
        # slots child-major ``(P_1, regions_1)``: a product is the sum of P_1 contiguous slabs
        order = np.arange(len(region)).reshape(self.children).T.reshape(-1)
        self.pixels = np.where(pix == self.num_pixels, 0, pix)[region][order]  # (slots, P), child-major
        self.offsets = (np.arange(len(region), dtype=np.int64) * self.configs)[order]  # (slots,)
        self.stages = stages[1:]
        # the products of stage 2, 3, ...: an index (P, K, regions_out) into a frame's values of the stage
        # below laid out channel-major (K, regions + 1), the extra column log 1 (padding)
        self.index: List[np.ndarray] = []
        for prev, stage in zip(stages[1:-1], stages[2:]):
            idx = _child_index(prev.oh, prev.ow, stage.ph, stage.pw, stage.perm, stage.k_in)  # region * K + channel
            regions = prev.oh * prev.ow
            pad = idx == regions * stage.k_in
            idx = np.where(pad, regions, (idx % stage.k_in) * (regions + 1) + idx // stage.k_in)
            self.index.append(np.ascontiguousarray(idx.transpose(1, 2, 0)))
        # shared weights (K_out, K_in) for (K_out, K_in) @ (batch, K_in, regions); per-region ones
        # (regions, K_in, K_out) for a (regions, batch, K_in) stack (floored at 1e-300: log never sees 0)
        self.weights = [np.maximum(s.weights if s.weights.ndim == 2 else
                                   s.weights.reshape(-1, s.k_out, s.k_in).transpose(0, 2, 1), 1e-300).copy()
                        for s in self.stages]

    def _tabulate(self, leaf_table: np.ndarray, first, height: int, width: int, levels: int) -> np.ndarray:
        """``(regions_0, configs, K_0)``: the first stage's sums of every patch configuration."""
        digits = (np.arange(self.configs)[:, None] // self.powers[None, :]) % levels  # (configs, P)
        offset = (np.arange(height)[:, None] % first.ph) * first.pw + np.arange(width)[None, :] % first.pw  # (H, W)
        row = np.arange(self.num_pixels, dtype=np.int64) * levels
        out = []
        for lo in range(0, self.configs, _CHUNK):
            d = digits[lo: lo + _CHUNK]  # (c, P)
            img = d[:, offset.reshape(-1)]  # (c, H * W): every patch of the image in configuration c
            x = leaf_table[img + row[None, :]].reshape(len(d), height, width, -1)
            out.append(first(x).reshape(len(d), first.oh * first.ow, -1))  # (c, regions_0, K_0)
        return np.ascontiguousarray(np.concatenate(out, 0).transpose(1, 0, 2))

    def __call__(self, pixels: np.ndarray) -> np.ndarray:
        """``(batch, C)`` log S_c from int levels ``(batch, H * W)`` (checked by the caller), in chunks of
        :data:`CHUNK` frames (every temporary of a chunk stays in cache)."""
        b = pixels.shape[0]
        if b <= CHUNK:
            return self._chunk(pixels)
        return np.concatenate([self._chunk(pixels[i: i + CHUNK]) for i in range(0, b, CHUNK)], axis=0)

    def _chunk(self, pixels: np.ndarray) -> np.ndarray:
        """:meth:`__call__` of at most :data:`CHUNK` frames. Values are channel-major ``(b, K, regions)``
        (stage 0: ``(K, b, regions)``): the per-region maximum, the shift and the products reduce over
        outer axes, which numpy vectorizes (a max over a last axis of 8 is ten times slower)."""
        b = pixels.shape[0]
        codes = np.take(pixels, self.pixels, axis=1) @ self.powers  # (b, slots)
        codes += self.offsets
        x = np.take(self.table, codes, axis=1)  # (K_0, b, P_1 * regions_1)
        k0 = x.shape[0]
        prod = x.reshape(k0, b, self.children[1], self.children[0]).sum(axis=2).transpose(1, 0, 2)  # (b, K_0, regions_1)
        for i, w in enumerate(self.weights):
            if i > 0:  # the product of stage i + 1: one gather (padding and permutation folded in) and a sum
                prod = np.take(flat.reshape(b, -1), self.index[i - 1], axis=1).sum(axis=1)  # flat: the stage below
            m = prod.max(axis=1, keepdims=True)  # (b, 1, regions)
            e = np.exp(prod - m)
            if w.ndim == 2:
                y = np.matmul(w, e)  # (K_out, K_in) @ (b, K_in, regions)
            else:
                y = np.matmul(e.transpose(2, 0, 1), w).transpose(1, 2, 0)  # (regions, b, K_in) @ (regions, K_in, K_out)
            r = y.shape[2]
            flat = np.empty((b, y.shape[1], r + 1))  # the values and one log-1 column, read by the next product
            flat[:, :, r] = 0.0
            x = flat[:, :, :r]
            np.log(y, out=x)  # y >= 1e-300 (weights floored)
            x += m
        return x.sum(axis=2)
