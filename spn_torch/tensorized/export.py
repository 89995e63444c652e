"""Plain arrays of a :class:`TensorizedSPN` (``policy.npz``, the trained-network file) and back.

:func:`tensorized_arrays` returns a flat ``dict[str, numpy.ndarray]`` with the schema below
(normalized log-parameters, so a reader needs no softmax); :func:`tensorized_from_arrays`
rebuilds the module; :func:`save_tensorized` / :func:`load_tensorized` write and read the
run folder's ``structure.json`` + ``structure_weights.npz``. The numpy runtime in
``deploy/numpy_tensorized.py`` evaluates the same arrays.

============================  =====================  =========================================
key                           shape / dtype          meaning
============================  =====================  =========================================
``spn_schema``                () str                 ``"spn_torch.tensorized/1"``
``num_vars``                  () int64               ``height * width + 1`` (class last)
``height``, ``width``         () int64               image size
``num_values``                () int64               levels per pixel ``L``
``components``                () int64               leaves per pixel ``K``
``num_classes``               () int64               classes ``C``
``num_stages``                () int64               merge stages ``S``
``leaf_log_probs``            (H, W, L, K) float     log P(level | pixel, component)
``stage{i}_grid``             (2,) int64             input region grid (h, w) of stage i
``stage{i}_patch``            (2,) int64             patch (patch_h, patch_w)
``stage{i}_permutation``      (ph, pw, K_in) int64   channel read at each patch offset
``stage{i}_log_weights``      (K_out, K_in) or       log sum weights, shared or per region
                              (h', w', K_out, K_in)  (h', w' the stage's output grid)
``log_prior``                 (C,) float             log P(y)
``class_scores``              () str                 ``"sum"``: classify by log P(x, y); ``"max"``:
                                                     by the max-product values (hard-GD training)
``structure_config``          () str                 the structure options (JSON)
============================  =====================  =========================================

Stage i: pad the grid at the bottom/right with log 1 to a multiple of the patch, add the
channel ``permutation[a, b, k]`` of the region at patch offset (a, b) into product k, then
``logsumexp(log_weights + products)`` per sum. The last stage has ``C`` sums per region; one
product over its grid gives log S_c(x); the root is ``logsumexp_c(log_prior + log S_c)``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Dict

import numpy as np
import torch

from spn_torch.layers.class_root import ClassRootLayer
from spn_torch.layers.patch_product import PatchProductLayer
from spn_torch.layers.pixel_leaf import PixelCategoricalLayer
from spn_torch.layers.region_sum import RegionSumLayer
from spn_torch.tensorized.network import ConvStage, TensorizedSPN

TENSORIZED_SCHEMA = "spn_torch.tensorized/1"
WEIGHTS_FILE = "structure_weights.npz"


def tensorized_arrays(net: TensorizedSPN) -> Dict[str, np.ndarray]:
    """The arrays of ``net`` under the keys documented in this module."""

    def arr(t: torch.Tensor) -> np.ndarray:
        return t.detach().cpu().numpy().copy()

    with torch.no_grad():
        params = net.log_params()
    out: Dict[str, np.ndarray] = {
        "spn_schema": np.array(TENSORIZED_SCHEMA),
        "num_vars": np.array(net.num_vars, dtype=np.int64),
        "height": np.array(net.height, dtype=np.int64),
        "width": np.array(net.width, dtype=np.int64),
        "num_values": np.array(net.num_values, dtype=np.int64),
        "components": np.array(net.components, dtype=np.int64),
        "num_classes": np.array(net.num_classes, dtype=np.int64),
        "num_stages": np.array(net.num_stages, dtype=np.int64),
        "leaf_log_probs": arr(params[0]),
        "log_prior": arr(params[-1]),
        "structure_config": np.array(net.config_json),
        "class_scores": np.array("max" if net.max_classes else "sum"),
    }
    for i, stage in enumerate(net.stages):
        p = stage.product
        out[f"stage{i}_grid"] = np.array([p.height, p.width], dtype=np.int64)
        out[f"stage{i}_patch"] = np.array([p.patch_h, p.patch_w], dtype=np.int64)
        out[f"stage{i}_permutation"] = arr(p.permutation)
        out[f"stage{i}_log_weights"] = arr(params[i + 1])
    return out


def tensorized_from_arrays(arrays: Dict[str, np.ndarray], dtype: torch.dtype = torch.float32,
                           source: str = "arrays") -> TensorizedSPN:
    """Rebuild the module from :func:`tensorized_arrays` output (logits = the stored log-parameters)."""

    def get(key: str) -> np.ndarray:
        if key not in arrays:
            raise ValueError(f"{source}: missing array {key!r}")
        return np.asarray(arrays[key])

    schema = str(get("spn_schema"))
    if schema != TENSORIZED_SCHEMA:
        raise ValueError(f"{source}: spn_schema is {schema!r}, expected {TENSORIZED_SCHEMA!r}")
    h, w = int(get("height")), int(get("width"))
    lv, k, c = int(get("num_values")), int(get("components")), int(get("num_classes"))
    leaf = PixelCategoricalLayer(h, w, lv, k, torch.as_tensor(get("leaf_log_probs"), dtype=dtype))
    stages = []
    for i in range(int(get("num_stages"))):
        gh, gw = (int(v) for v in get(f"stage{i}_grid"))
        ph, pw = (int(v) for v in get(f"stage{i}_patch"))
        perm = torch.as_tensor(get(f"stage{i}_permutation"), dtype=torch.long)
        lw = torch.as_tensor(get(f"stage{i}_log_weights"), dtype=dtype)
        identity = bool((perm == torch.arange(perm.shape[-1])).all())
        product = PatchProductLayer(gh, gw, int(perm.shape[-1]), ph, pw, None if identity else perm, True)
        shared = lw.dim() == 2
        region_sum = RegionSumLayer(product.out_height, product.out_width, int(lw.shape[-1]), int(lw.shape[-2]), shared, lw)
        stages.append(ConvStage(product, region_sum))
    root = ClassRootLayer(c, torch.as_tensor(get("log_prior"), dtype=dtype))
    config = str(arrays["structure_config"]) if "structure_config" in arrays else "{}"
    net = TensorizedSPN(leaf, stages, root, config)
    net.max_classes = str(arrays["class_scores"]) == "max" if "class_scores" in arrays else False
    return net


def save_tensorized(net: TensorizedSPN, path: str | Path) -> Path:
    """Write ``path`` (JSON: schema, structure options, sizes, the weights file name) and the
    trained parameters as ``structure_weights.npz`` beside it; returns the JSON path."""
    path = Path(path)
    weights = path.with_name(WEIGHTS_FILE)
    np.savez(weights, **tensorized_arrays(net))
    doc = {"schema": TENSORIZED_SCHEMA, "kind": "tensorized", "weights_file": weights.name,
           "structure": json.loads(net.config_json), "size": net.size_stats()}
    path.write_text(json.dumps(doc, indent=2))
    return path


def load_tensorized(path: str | Path, dtype: torch.dtype = torch.float32) -> TensorizedSPN:
    """Read a network written by :func:`save_tensorized`."""
    path = Path(path)
    doc = json.loads(path.read_text())
    if doc.get("schema") != TENSORIZED_SCHEMA:
        raise ValueError(f"{path}: schema is {doc.get('schema')!r}, expected {TENSORIZED_SCHEMA!r}")
    weights = path.with_name(str(doc.get("weights_file", WEIGHTS_FILE)))
    with np.load(weights, allow_pickle=False) as data:
        return tensorized_from_arrays({k: data[k] for k in data.files}, dtype, str(weights))
