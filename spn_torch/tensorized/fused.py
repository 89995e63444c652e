"""The fused inference tables of a frozen :class:`~spn_torch.tensorized.network.TensorizedSPN`.

A frozen network answers fully observed sum-product queries in a handful of fat tensor ops
instead of a pad / reshape / sum / max-shift chain per layer. Built once at freeze time:

* **Tree order.** The regions of every stage's output are laid out so that the children of
  each product of the next stage are consecutive: a product is then ``view + sum`` over
  one axis (no pad, no permute copy). Regions that pad a grid the patch does not tile get
  slots of their own whose value is exactly log 1 = 0 (a zero table block at stage 0, the
  weight row ``[0, LOG_PAD, ...]`` above), so adding them changes nothing.
* **Stage 0 from one table.** The first stage's sums of every configuration of a patch's
  pixel levels (``TensorizedSPN._lookup_table``) in slot order; a frame's slots read their
  rows (code ``sum_p level_p * levels ** p`` plus the slot's offset), and ``embedding_bag``
  sums the rows of each product of the next stage (or of the top product) in the same op.
* **Per-slot weights.** A stage above holds its linear weights per slot ``(slots, K_in, K_out)``
  (``bmm``), its output channels already in the order the next product reads them (the channel
  permutation of ``pairing=shuffled`` folded in) and a unit row for padding slots (output =
  input channel 0 = log 1); a shared stage that needs neither keeps one ``(K_in, K_out)``
  matrix (``matmul``). A stage is then the log-sum-exp trick ``m + log(exp(x - m) @ w)``
  on values laid out slot-major ``(slots, batch, K)``.

The values equal the layer-by-layer pass up to float rounding (tests/test_convspn.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List

import torch
from torch import Tensor

from spn_torch.layers.patch_product import PatchProductLayer


@dataclass
class FusedTables:
    """Everything the fused pass reads (see the module docstring).

    Attributes:
        pixels: ``(slots_0 * P_0,)`` int64 pixel index (row-major) of each patch pixel of each
            stage-0 slot (padding pixels and padding slots read pixel 0: their digit does not
            change the row they pick).
        powers: ``(P_0,)`` int64 ``levels ** offset``: a patch's configuration code.
        offsets: ``(slots_0,)`` int64 first table row of each slot.
        bag_offsets: ``(slots_1,)`` int64 first slot of each product of stage 1 (or of the top
            product), for ``embedding_bag`` on one frame.
        table: ``(slots_0 * configs, K_0)`` stage-0 sums, slot-major, channels in the order the
            next product reads them; padding slots' rows are 0.
        weights: per stage above the first, the linear weights ``(slots_i, K_in, K_out)`` (``bmm``),
            or ``(K_in, K_out)`` shared by every slot (``matmul``).
        slots: number of slots of every stage's output, bottom up, then 1 (the top product).
        bags: children per product of stage 1, 2, ... and of the top product.
    """

    pixels: Tensor
    powers: Tensor
    offsets: Tensor
    bag_offsets: Tensor
    table: Tensor
    weights: List[Tensor]
    slots: List[int]
    bags: List[int]


def _children(parents: Tensor, product: PatchProductLayer) -> Tensor:
    """Slots ``(len(parents) * P, 2)`` of the product's input grid in tree order:
    ``[region index or -1, patch offset]`` for every patch child of every parent
    (``parents`` ``(n,)`` region indices of the product's output grid, -1 for padding)."""
    a = torch.arange(product.patch_h).repeat_interleave(product.patch_w)
    b = torch.arange(product.patch_w).repeat(product.patch_h)
    row = (parents // product.out_width).unsqueeze(1) * product.patch_h + a
    col = (parents % product.out_width).unsqueeze(1) * product.patch_w + b
    real = (parents >= 0).unsqueeze(1) & (row < product.height) & (col < product.width)
    index = torch.where(real, row * product.width + col, torch.full_like(row, -1))
    offset = torch.arange(product.patch_h * product.patch_w).expand_as(index)
    return torch.stack([index.reshape(-1), offset.reshape(-1)], 1)


def _channel_order(slots: Tensor, reader: PatchProductLayer, channels: int) -> Tensor:
    """``(n, channels)`` int64: output channel ``k`` of slot ``s`` is the region's channel
    ``perm[offset_s, k]`` of the product ``reader`` above (identity when it is aligned)."""
    perm = reader.permutation.reshape(-1, channels)
    return perm.index_select(0, slots[:, 1])


def build_fused(net, lookup: List[Tensor], log_params: List[Tensor]) -> FusedTables:
    """The :class:`FusedTables` of a network (``net``: a TensorizedSPN) from its stage-0
    lookup ``[values, first rows, powers]`` and normalized ``log_params``."""
    stages = list(net.stages)
    readers = [s.product for s in stages[1:]] + [net.top]
    # slot lists bottom up: level i = stage i's output, as read by reader i
    top = torch.arange(net.top.height * net.top.width)
    levels = [torch.stack([top, torch.zeros_like(top)], 1)]  # the top product reads every region once
    for reader in reversed(readers[:-1]):
        levels.insert(0, _children(levels[0][:, 0], reader))
    first = stages[0].product
    size = first.patch_h * first.patch_w
    configs = net.num_values ** size
    values, _, powers = lookup
    k0 = values.shape[1]
    s0 = levels[0]
    real = s0[:, 0] >= 0
    region = s0[:, 0].clamp_min(0)
    pix = _children(s0[:, 0], first)[:, 0].reshape(-1, size)
    pixels = pix.clamp_min(0)  # the first product reads the image: a row-major pixel index
    blocks = values.view(-1, configs, k0).index_select(0, region)  # (slots, configs, K0)
    order = _channel_order(s0, readers[0], k0)  # (slots, K0)
    blocks = blocks.gather(2, order.unsqueeze(1).expand(-1, configs, -1))
    blocks = torch.where(real.view(-1, 1, 1), blocks, torch.zeros_like(blocks))
    weights: List[Tensor] = []
    for i in range(1, len(stages)):
        s = stages[i].sum
        slots = levels[i]
        w = torch.exp(log_params[i + 1]).clamp_min(1e-30)  # as RegionSumLayer.linear_weights
        pad = bool((slots[:, 0] < 0).any())
        if s.shared and not readers[i].permuted and not pad:
            weights.append(w.t().contiguous())  # (K_in, K_out), one matmul for every slot
            continue
        per_region = w.expand(s.height, s.width, -1, -1) if s.shared else w
        w = per_region.reshape(-1, s.out_channels, s.in_channels).index_select(0, slots[:, 0].clamp_min(0))
        rows = _channel_order(slots, readers[i], s.out_channels)
        w = w.gather(1, rows.unsqueeze(2).expand(-1, -1, s.in_channels))
        unit = torch.zeros_like(w)
        unit[:, :, 0] = 1.0  # a padding slot: every output is its input's channel 0, exactly log 1 = 0
        w = torch.where((slots[:, 0] >= 0).view(-1, 1, 1), w, unit).transpose(1, 2).contiguous()  # (slots, K_in, K_out)
        weights.append(w[0].contiguous() if len(slots) == 1 else w)  # one slot: a plain matmul
    counts = [int(lv.shape[0]) for lv in levels] + [1]
    bags = [counts[i] // counts[i + 1] for i in range(len(counts) - 1)]
    return FusedTables(pixels.reshape(-1).contiguous(), powers.long(), torch.arange(len(s0)) * configs,
                       torch.arange(counts[1]) * bags[0], blocks.reshape(-1, k0).contiguous(), weights, counts, bags)
