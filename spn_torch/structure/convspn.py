"""The ``convspn`` structure: a deep convolutional SPN over an image (:mod:`spn_torch.tensorized`).

Its structure is fixed by the options (a region graph of patch merges), so "learning" it means
building the dense network and starting its leaves at the data's per-pixel level frequencies
and its class prior at the label frequencies; the weight learner then trains every parameter.
"""

from __future__ import annotations

import time
from typing import Optional, Sequence, Tuple

import numpy as np
import torch

from spn_torch.structure.learnspn import LearnResult
from spn_torch.structure.validation import StructureInputError, check_labels
from spn_torch.tensorized import ConvSPNConfig, build_convspn


def learn_convspn(data: np.ndarray, *, num_categories: Sequence[int] | np.ndarray | None = None,
                  labels: np.ndarray | None = None, num_classes: int | None = None,
                  config: ConvSPNConfig | None = None, seed: int = 0, progress: bool = False,
                  image_shape: Optional[Tuple[int, int]] = None, dtype: torch.dtype = torch.float32) -> LearnResult:
    """Build a :class:`~spn_torch.tensorized.TensorizedSPN` for pixels ``data`` ``(n, height * width)``.

    Args:
        num_categories: levels of every pixel (all equal; their common value is used).
        labels, num_classes: the classes (required: the network has one root per class).
        image_shape: ``(height, width)`` of the images (required).
    Returns:
        a :class:`LearnResult` with ``network`` set and ``graph`` None; ``stats`` hold the
        network's sizes (:meth:`TensorizedSPN.size_stats`).
    """
    start = time.perf_counter()
    if image_shape is None:
        raise StructureInputError("convspn needs image_shape=(height, width)")
    if labels is None or num_classes is None:
        raise StructureInputError("convspn is class-conditional: labels and num_classes are required")
    x = np.asarray(data)
    h, w = (int(v) for v in image_shape)
    if x.ndim != 2 or x.shape[1] != h * w:
        raise StructureInputError(f"convspn: data must be (n, {h * w}) pixels of a {h}x{w} image, got {x.shape}")
    y = check_labels(labels, x.shape[0], num_classes)
    if num_categories is None:
        levels = int(x.max()) + 1 if x.size else 2
    else:
        cats = np.unique(np.asarray(num_categories))
        if len(cats) != 1:
            raise StructureInputError(f"convspn needs one level count for all pixels, got {cats.tolist()}")
        levels = int(cats[0])
    net = build_convspn(config or ConvSPNConfig(), h, w, levels, int(num_classes), seed=seed, levels=x, labels=y, dtype=dtype)
    seconds = time.perf_counter() - start
    stats = net.size_stats()
    stats.update(learn_seconds=seconds, num_vars=h * w + 1, nodes=stats["sum_nodes"] + stats["product_nodes"] + stats["leaves"])
    return LearnResult(None, seconds, stats, network=net)
