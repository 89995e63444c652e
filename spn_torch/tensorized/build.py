"""Build a :class:`TensorizedSPN` from a :class:`ConvSPNConfig` (and, optionally, data to start from)."""

from __future__ import annotations

import json
from typing import Optional

import numpy as np
import torch

from spn_torch.layers.class_root import ClassRootLayer
from spn_torch.layers.patch_product import PatchProductLayer
from spn_torch.layers.pixel_leaf import PixelCategoricalLayer
from spn_torch.layers.region_sum import RegionSumLayer
from spn_torch.tensorized.config import ConvSPNConfig, ConvSPNConfigError, plan_stages
from spn_torch.tensorized.network import ConvStage, TensorizedSPN


def build_convspn(
    config: ConvSPNConfig,
    height: int,
    width: int,
    num_values: int,
    num_classes: int,
    seed: int = 0,
    levels: Optional[np.ndarray] = None,
    labels: Optional[np.ndarray] = None,
    dtype: torch.dtype = torch.float32,
) -> TensorizedSPN:
    """A convolutional SPN over ``height x width`` pixels with ``num_values`` levels each.

    Args:
        config: the structure options (validated; :func:`plan_stages` checks them against the image).
        seed: seed of the initial noise and of the shuffled pairings.
        levels: optional training pixels ``(n, height * width)`` int; with ``leaf_init = "data"``
            the leaves start at the per-pixel level frequencies (plus noise).
        labels: optional ``(n,)`` labels; the class prior starts at their frequencies.
    Raises:
        ConvSPNConfigError: a bad option or one the image cannot take (named).
    """
    if not isinstance(num_values, int) or num_values < 2:
        raise ConvSPNConfigError(f"num_values = {num_values!r} must be an integer >= 2 (pixel levels)")
    plans = plan_stages(config, height, width, num_classes)
    gen = torch.Generator().manual_seed(int(seed))
    noise = float(config.init_noise)

    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=gen, dtype=torch.float64) * noise

    k = config.components
    logits = torch.zeros(height, width, num_values, k, dtype=torch.float64)
    if config.leaf_init == "data" and levels is not None and len(levels):
        lv = torch.as_tensor(np.asarray(levels), dtype=torch.long).reshape(-1, height * width)
        if int(lv.min()) < 0 or int(lv.max()) >= num_values:
            raise ConvSPNConfigError(f"training pixels must lie in 0..{num_values - 1}, got {int(lv.min())}..{int(lv.max())}")
        counts = torch.nn.functional.one_hot(lv, num_values).sum(0).to(torch.float64) + config.smoothing
        freq = counts / counts.sum(-1, keepdim=True)
        logits = logits + torch.log(freq).view(height, width, num_values, 1)
    leaf = PixelCategoricalLayer(height, width, num_values, k, (logits + randn(height, width, num_values, k)).to(dtype))
    stages = []
    for plan in plans:
        perm = None
        if config.pairing == "shuffled":
            rows = [torch.randperm(plan.in_channels, generator=gen) for _ in range(plan.patch_h * plan.patch_w)]
            perm = torch.stack(rows).view(plan.patch_h, plan.patch_w, plan.in_channels)
            perm[0, 0] = torch.arange(plan.in_channels)
        product = PatchProductLayer(plan.in_h, plan.in_w, plan.in_channels, plan.patch_h, plan.patch_w, perm, config.padding)
        shape = (plan.out_channels, plan.in_channels) if plan.shared else (plan.out_h, plan.out_w, plan.out_channels, plan.in_channels)
        region_sum = RegionSumLayer(plan.out_h, plan.out_w, plan.in_channels, plan.out_channels, plan.shared,
                                    randn(*shape).to(dtype))
        stages.append(ConvStage(product, region_sum))
    prior = torch.zeros(num_classes, dtype=torch.float64)
    if labels is not None and len(labels):
        prior = torch.log(torch.bincount(torch.as_tensor(np.asarray(labels), dtype=torch.long), minlength=num_classes)
                          .to(torch.float64) + 1.0)
    root = ClassRootLayer(num_classes, prior.to(dtype))
    description = {"kind": "convspn", "height": height, "width": width, "num_values": num_values,
                   "num_classes": num_classes, "seed": int(seed), **config.to_dict()}
    return TensorizedSPN(leaf, stages, root, json.dumps(description))
