"""Tensorized SPN structures: dense layers over an image instead of gathered node lists.

:class:`ConvSPNConfig` describes a deep convolutional SPN (per-pixel leaves, patch products,
region sums, one root per class); :func:`build_convspn` makes the :class:`TensorizedSPN`
module, which answers the same queries as :class:`spn_torch.network.CompiledSPN`.
See docs/convspn.md.
"""

from spn_torch.tensorized.build import build_convspn
from spn_torch.tensorized.config import ConvSPNConfig, ConvSPNConfigError, StagePlan, plan_stages
from spn_torch.tensorized.network import ConvStage, TensorizedSPN

__all__ = ["ConvSPNConfig", "ConvSPNConfigError", "ConvStage", "StagePlan", "TensorizedSPN", "build_convspn", "plan_stages"]
