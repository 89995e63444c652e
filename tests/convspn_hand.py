"""The hand-computed tiny convspn of the hard-EM tests (tests/test_convspn.py, test_stepwise_em.py).

A 1x2 image with 2 levels, K = 2 components and one 1x2 stage (one sum per class). Leaves:
component 0 gives level 0 with 0.8 (pixel 0) and 0.7 (pixel 1), component 1 gives level 1 with
0.9 at both pixels. Class sums: class 0 (0.6, 0.4), class 1 (0.3, 0.7), class 2 (0.5, 0.5);
prior uniform. MPE children of the rows ``(0, 0, y=0)``, ``(1, 1, y=1)``, ``(0, 1, y=2)``:
0, 1, 0 (worked out in test_convspn.py's hard-EM test).
"""

from __future__ import annotations

from typing import Tuple

import torch

from spn_torch.tensorized import ConvSPNConfig, TensorizedSPN, build_convspn

HAND_ROWS = torch.tensor([[0, 0, 0], [1, 1, 1], [0, 1, 2]])


def hand_convspn() -> Tuple[TensorizedSPN, torch.Tensor]:
    """The network above (float64) and its class-sum weights ``(3 classes, 2 children)``."""
    cfg = ConvSPNConfig(components=2, channels=(), patches=((1, 2),), shared_stages=0, init_noise=0.0, leaf_init="uniform")
    net = build_convspn(cfg, 1, 2, 2, 3, dtype=torch.float64)
    p = torch.tensor([[[0.8, 0.1], [0.2, 0.9]], [[0.7, 0.1], [0.3, 0.9]]], dtype=torch.float64)  # (W, level, K)
    w = torch.tensor([[0.6, 0.4], [0.3, 0.7], [0.5, 0.5]], dtype=torch.float64)
    with torch.no_grad():
        net.leaf.logits.copy_(torch.log(p).unsqueeze(0))
        net.stages[0].sum.logits.copy_(torch.log(w).view(1, 1, 3, 2))
    return net, w
