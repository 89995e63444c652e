"""numpy evaluator of a tensorized (convolutional) SPN from ``policy.npz`` arrays.

Needs only numpy. The arrays follow ``spn_torch/tensorized/export.py`` (schema
``spn_torch.tensorized/1``): per-pixel leaf tables ``leaf_log_probs (H, W, L, K)``, per stage
a patch product (grid padded with log 1 at the bottom/right, channel ``permutation`` per patch
offset) and region sums (``log_weights`` shared ``(K_out, K_in)`` or per region
``(h, w, K_out, K_in)``), one product over the last grid and the class prior. Everything is
evaluated in float64; sums use ``m + log(exp(x - m) @ w^T)`` with ``m`` the per-region maximum.
Sum-product queries of networks whose first-stage patches have few level configurations run the
fused pass of ``deploy/numpy_fused.py`` (built at load time from the same arrays); max-product
queries and other networks run stage by stage.
"""

from __future__ import annotations

import numpy as np

from deploy.numpy_fused import MAX_CONFIGS, FusedPass
from deploy.spec import PolicyFormatError

TENSORIZED_SCHEMA = "spn_torch.tensorized/1"


def _key(arrays: dict, key: str, source: str) -> np.ndarray:
    if key not in arrays:
        raise PolicyFormatError(f"{source}: missing array {key!r}")
    return np.asarray(arrays[key])


class _Stage:
    """Patch product + region sums: ``(batch, h, w, K_in) -> (batch, h', w', K_out)``."""

    def __init__(self, grid: np.ndarray, patch: np.ndarray, perm: np.ndarray, log_w: np.ndarray, where: str) -> None:
        self.h, self.w = (int(v) for v in grid)
        self.ph, self.pw = (int(v) for v in patch)
        if self.ph < 1 or self.pw < 1 or self.ph > self.h or self.pw > self.w:
            raise PolicyFormatError(f"{where}: patch {self.ph}x{self.pw} does not fit the {self.h}x{self.w} grid")
        self.oh, self.ow = -(-self.h // self.ph), -(-self.w // self.pw)
        k_in = int(log_w.shape[-1])
        if perm.shape != (self.ph, self.pw, k_in) or not (np.sort(perm, -1) == np.arange(k_in)).all():
            raise PolicyFormatError(f"{where}: permutation must be ({self.ph}, {self.pw}, {k_in}) permutations")
        if log_w.ndim == 4 and log_w.shape[:2] != (self.oh, self.ow) or log_w.ndim not in (2, 4):
            raise PolicyFormatError(f"{where}: log_weights must be (K_out, K_in) or ({self.oh}, {self.ow}, K_out, K_in)")
        self.k_in, self.k_out = k_in, int(log_w.shape[-2])
        self.aligned = bool((perm == np.arange(k_in)).all())
        self.perm = perm.astype(np.int64)
        self.weights = np.exp(log_w.astype(np.float64))

    def __call__(self, x: np.ndarray, max_product: bool = False) -> np.ndarray:
        b = x.shape[0]
        if x.shape[1:] != (self.h, self.w, self.k_in):
            raise ValueError(f"stage input must be (batch, {self.h}, {self.w}, {self.k_in}), got {x.shape}")
        x = np.pad(x, ((0, 0), (0, self.oh * self.ph - self.h), (0, self.ow * self.pw - self.w), (0, 0)))
        x = x.reshape(b, self.oh, self.ph, self.ow, self.pw, self.k_in)
        if not self.aligned:
            x = np.take_along_axis(x, self.perm[None, None, :, None, :, :], axis=5)
        prod = x.sum(axis=4).sum(axis=2)  # (b, oh, ow, K_in)
        if max_product:
            with np.errstate(divide="ignore"):
                log_w = np.log(self.weights)
            if log_w.ndim == 2:
                return (prod[..., None, :] + log_w).max(axis=-1)
            return (prod[..., None, :] + log_w[None]).max(axis=-1)
        m = prod.max(axis=-1, keepdims=True)
        e = np.exp(prod - m)
        if self.weights.ndim == 2:
            y = e @ self.weights.T
        else:
            y = np.einsum("bhwi,hwoi->bhwo", e, self.weights)
        with np.errstate(divide="ignore"):
            return np.log(y) + m


class NumpyTensorizedSPN:
    """The tensorized SPN from its arrays. ``class_log_joint(pixels)``: int ``(batch, H * W)`` -> ``(batch, C)``."""

    def __init__(self, arrays: dict, source: str = "arrays") -> None:
        schema = str(_key(arrays, "spn_schema", source))
        if schema != TENSORIZED_SCHEMA:
            raise PolicyFormatError(f"{source}: spn_schema is {schema!r}, expected {TENSORIZED_SCHEMA!r}")
        self.height = int(_key(arrays, "height", source))
        self.width = int(_key(arrays, "width", source))
        self.num_values = int(_key(arrays, "num_values", source))
        self.num_classes = int(_key(arrays, "num_classes", source))
        self.num_vars = int(_key(arrays, "num_vars", source))
        self.leaf = _key(arrays, "leaf_log_probs", source).astype(np.float64)
        k = int(_key(arrays, "components", source))
        if self.leaf.shape != (self.height, self.width, self.num_values, k):
            raise PolicyFormatError(f"{source}: leaf_log_probs must be ({self.height}, {self.width}, {self.num_values}, {k}), "
                                    f"got {self.leaf.shape}")
        self.log_prior = _key(arrays, "log_prior", source).astype(np.float64)
        if self.log_prior.shape != (self.num_classes,):
            raise PolicyFormatError(f"{source}: log_prior must be ({self.num_classes},)")
        self.stages = []
        for i in range(int(_key(arrays, "num_stages", source))):
            self.stages.append(_Stage(_key(arrays, f"stage{i}_grid", source), _key(arrays, f"stage{i}_patch", source),
                                      _key(arrays, f"stage{i}_permutation", source),
                                      _key(arrays, f"stage{i}_log_weights", source), f"{source}: stage{i}"))
        if not self.stages or self.stages[-1].k_out != self.num_classes:
            raise PolicyFormatError(f"{source}: the last stage must have one sum per class ({self.num_classes})")
        self.max_classes = str(arrays["class_scores"]) == "max" if "class_scores" in arrays else False
        # gather index of leaf_log_probs: pixel p, level v -> row p * L + v
        self.table = self.leaf.reshape(self.height * self.width * self.num_values, k)
        self.row_offset = np.arange(self.height * self.width, dtype=np.int64) * self.num_values
        first = self.stages[0]
        small = self.num_values ** (first.ph * first.pw) <= MAX_CONFIGS and len(self.stages) >= 2
        # sum-product queries of few-level patches: one table read and one gather per stage (deploy/numpy_fused.py)
        self.fused = FusedPass(self.table, self.stages, self.height, self.width, self.num_values) if small else None

    def class_log_joint(self, pixels: np.ndarray, max_product: bool = False) -> np.ndarray:
        """log S(x, y) for every class ``(batch, C)`` from fully observed levels ``(batch, H * W)``
        (``max_product``: the max-product values, the class scores of ``class_scores = "max"``)."""
        pixels = np.asarray(pixels)
        if pixels.ndim != 2 or pixels.shape[1] != self.height * self.width:
            raise ValueError(f"pixels must be (batch, {self.height * self.width}), got {pixels.shape}")
        if pixels.size and (pixels.min() < 0 or pixels.max() >= self.num_values):
            raise ValueError(f"pixel levels must lie in 0..{self.num_values - 1}")
        b = pixels.shape[0]
        if self.fused is not None and not max_product:
            return self.fused(pixels.astype(np.int64, copy=False)) + self.log_prior
        x = self.table[pixels.astype(np.int64) + self.row_offset].reshape(b, self.height, self.width, -1)
        for stage in self.stages:
            x = stage(x, max_product)
        return x.reshape(b, -1, self.num_classes).sum(axis=1) + self.log_prior
