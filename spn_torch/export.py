"""Plain-array export of a compiled SPN, for runtimes without torch (see ``deploy/numpy_runtime.py``).

:func:`spn_arrays` returns a flat ``dict[str, numpy.ndarray]`` (save it with ``numpy.savez``)
with the schema below; evaluating it reproduces :meth:`CompiledSPN.forward` exactly.

=========================  =====================  ==========================================
key                        shape / dtype          meaning
=========================  =====================  ==========================================
``spn_schema``             () str                 ``"spn_torch.arrays/1"``
``num_vars``               () int64               variables per input row
``cat_var``                (L,) int64             variable of each categorical leaf
``cat_log_probs``          (L, K) float           log-probability tables (padding LOG_ZERO)
``gauss_var``              (G,) int64             variable of each Gaussian leaf
``gauss_mean``             (G,) float             means
``gauss_log_std``          (G,) float             log standard deviations
``num_layers``             () int64               internal layers, evaluation order
``layer{i}_kind``          () str                 ``"product"`` or ``"sum"``
``layer{i}_child``         (E,) / (n, W) int64    child columns (products: flat edges)
``layer{i}_parent``        (E,) int64             products: local parent index of each edge
``layer{i}_num_nodes``     () int64               nodes in the layer
``layer{i}_mask``          (n, W) bool            sums: real edges
``layer{i}_log_weights``   (n, W) float           sums: log-weights (padding ignored)
=========================  =====================  ==========================================

Columns of the value buffer: categorical leaves, Gaussian leaves, then each layer in order;
the root is the last column. A missing variable gives log 1 = 0 at its leaves. These are the
module's public columns without the constant column 0 (the spine layers, which index their own
buffer inside the module, are mapped back to public columns by :func:`public_children`). The
schema is unchanged by the node-major layout: files written before it load and evaluate the same.
"""

from __future__ import annotations

import numpy as np
import torch

from spn_torch.network import CompiledSPN

ARRAYS_SCHEMA = "spn_torch.arrays/1"


def public_children(spn: CompiledSPN) -> list[np.ndarray]:
    """Per layer (``spn.layers`` order), its child rows as public columns (same shape as the rows).

    Free layers index the free-stage buffer, whose rows are the public columns; spine layers
    index the spine buffer (see :mod:`spn_torch.network`), mapped back here. Column 0 is log 1.
    """
    spine_in = spn.spine_inputs.cpu().numpy()
    of_spine = np.concatenate([spine_in, spn.num_free + np.arange(spn.num_spine_nodes)])
    out = []
    for i, layer in enumerate(spn.layers):
        rows = (layer.child if layer.kind == "sum" else layer.edges()[0]).cpu().numpy()
        out.append(rows if i < len(spn.free_layers) else of_spine[rows])
    return out


def spn_arrays(spn: CompiledSPN) -> dict[str, np.ndarray]:
    """The arrays of ``spn`` under the keys documented in this module."""

    def arr(t: torch.Tensor) -> np.ndarray:
        return t.detach().cpu().numpy().copy()

    out: dict[str, np.ndarray] = {
        "spn_schema": np.array(ARRAYS_SCHEMA),
        "num_vars": np.array(spn.num_vars, dtype=np.int64),
        "cat_var": arr(spn.categorical.var),
        "cat_log_probs": arr(spn.categorical.log_probs),
        "gauss_var": arr(spn.gaussian.var),
        "gauss_mean": arr(spn.gaussian.mean),
        "gauss_log_std": arr(spn.gaussian.log_std),
        "num_layers": np.array(len(spn.layers), dtype=np.int64),
    }
    for i, (layer, child) in enumerate(zip(spn.layers, public_children(spn))):
        out[f"layer{i}_num_nodes"] = np.array(layer.num_nodes, dtype=np.int64)
        # the public layout has a constant column 0 in front; the exported layout has none
        if layer.kind == "sum":
            out[f"layer{i}_kind"] = np.array("sum")
            out[f"layer{i}_child"] = np.maximum(child - 1, 0)
            out[f"layer{i}_mask"] = arr(layer.mask)
            out[f"layer{i}_log_weights"] = arr(layer.masked_log_weights())
        elif layer.kind == "product":
            out[f"layer{i}_kind"] = np.array("product")
            out[f"layer{i}_child"] = child - 1
            out[f"layer{i}_parent"] = arr(layer.edges()[1])
        else:
            raise ValueError(f"layer {i}: kind {layer.kind!r} has no entry in schema {ARRAYS_SCHEMA}")
    return out
