"""numpy evaluator of ``policy.npz``: the compiled SPN's arrays plus preprocessing.

Needs only numpy (no torch). The arrays follow ``spn_torch/export.py`` (schema
``spn_torch.arrays/1``): value-buffer columns are categorical leaves, Gaussian leaves, then
each layer in evaluation order, root last. Products add their children's log-values (edges
pre-sorted by parent so one ``np.add.reduceat`` does a whole layer); sums take a stable
logsumexp over ``log_weights + gathered children`` (padding slots carry a huge negative
weight). Everything is evaluated in float64.

The class posterior evaluates the network on ``num_classes`` copies of each pixel row with
the class variable (column ``class_var``) set to 0, 1, 2 and normalizes (softmax), divided by
the policy's calibration ``temperature`` first. A tensorized network (schema
``spn_torch.tensorized/1``) is evaluated by ``deploy/numpy_tensorized.py``, all classes in one pass.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from deploy.numpy_preprocess import num_levels, parse_method, preprocess
from deploy.numpy_tensorized import TENSORIZED_SCHEMA, NumpyTensorizedSPN
from deploy.spec import PolicyFormatError, check_metadata

ARRAYS_SCHEMA = "spn_torch.arrays/1"
HALF_LOG_2PI = 0.9189385332046727


def _key(arrays: dict, key: str, source: str) -> np.ndarray:
    if key not in arrays:
        raise PolicyFormatError(f"{source}: missing array {key!r}")
    return np.asarray(arrays[key])


class _Product:
    """Product layer: ``(batch, columns) -> (batch, num_nodes)`` sum of children."""

    def __init__(self, child: np.ndarray, parent: np.ndarray, num_nodes: int, where: str) -> None:
        order = np.argsort(parent, kind="stable")
        self.child = child[order].astype(np.int64)
        counts = np.bincount(parent, minlength=num_nodes)
        if counts.shape[0] != num_nodes or (counts == 0).any():
            raise PolicyFormatError(f"{where}: every product node needs at least one edge")
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)

    def __call__(self, buf: np.ndarray) -> np.ndarray:
        return np.add.reduceat(buf[:, self.child], self.starts, axis=1)


class _Sum:
    """Sum layer: ``(batch, columns) -> (batch, num_nodes)`` logsumexp of weighted children."""

    def __init__(self, child: np.ndarray, mask: np.ndarray, log_weights: np.ndarray, where: str) -> None:
        if child.shape != mask.shape or child.shape != log_weights.shape or child.ndim != 2:
            raise PolicyFormatError(f"{where}: child, mask and log_weights must share one (n, W) shape")
        self.shape = child.shape
        self.flat_child = child.reshape(-1).astype(np.int64)
        self.log_w = np.where(mask, log_weights.astype(np.float64), -1.0e30)

    def __call__(self, buf: np.ndarray) -> np.ndarray:
        s = buf[:, self.flat_child].reshape(buf.shape[0], *self.shape) + self.log_w
        m = s.max(axis=2)
        return m + np.log(np.exp(s - m[:, :, None]).sum(axis=2))


class NumpySPN:
    """The compiled SPN from its exported arrays. ``log_value(x)``: ``(batch, num_vars) -> (batch,)``."""

    def __init__(self, arrays: dict, source: str = "arrays") -> None:
        schema = str(_key(arrays, "spn_schema", source))
        if schema != ARRAYS_SCHEMA:
            raise PolicyFormatError(f"{source}: spn_schema is {schema!r}, expected {ARRAYS_SCHEMA!r}")
        self.num_vars = int(_key(arrays, "num_vars", source))
        self.cat_var = _key(arrays, "cat_var", source).astype(np.int64)
        self.cat_log_probs = _key(arrays, "cat_log_probs", source).astype(np.float64)
        self.gauss_var = _key(arrays, "gauss_var", source).astype(np.int64)
        self.gauss_mean = _key(arrays, "gauss_mean", source).astype(np.float64)
        self.gauss_log_std = _key(arrays, "gauss_log_std", source).astype(np.float64)
        n_cat, k = self.cat_log_probs.shape if self.cat_log_probs.ndim == 2 else (0, 1)
        self.max_categories = max(int(k), 1)
        self.cat_offset = np.arange(n_cat, dtype=np.int64) * self.max_categories
        self.num_leaves = int(self.cat_var.shape[0] + self.gauss_var.shape[0])
        self.layers: list = []
        self.widths: list[int] = []
        for i in range(int(_key(arrays, "num_layers", source))):
            where = f"{source}: layer{i}"
            kind = str(_key(arrays, f"layer{i}_kind", source))
            n = int(_key(arrays, f"layer{i}_num_nodes", source))
            child = _key(arrays, f"layer{i}_child", source)
            if kind == "product":
                self.layers.append(_Product(child, _key(arrays, f"layer{i}_parent", source), n, where))
            elif kind == "sum":
                mask = _key(arrays, f"layer{i}_mask", source).astype(bool)
                self.layers.append(_Sum(child, mask, _key(arrays, f"layer{i}_log_weights", source), where))
            else:
                raise PolicyFormatError(f"{where}: unknown layer kind {kind!r}")
            self.widths.append(n)
        self.num_columns = self.num_leaves + sum(self.widths)

    def log_value(self, x: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        """log S(x) ``(batch,)`` for ``x`` ``(batch, num_vars)``; missing (default: x < 0) sum out."""
        if x.ndim != 2 or x.shape[1] != self.num_vars:
            raise ValueError(f"SPN input must be (batch, {self.num_vars}), got {x.shape}")
        if missing is None:
            missing = (x < 0) | np.isnan(x) if np.issubdtype(x.dtype, np.floating) else x < 0
        x = np.where(missing, 0, x)
        batch = x.shape[0]
        buf = np.empty((batch, self.num_columns), dtype=np.float64)
        nc = self.cat_var.shape[0]
        if nc:
            codes = np.clip(x[:, self.cat_var].astype(np.int64), 0, self.max_categories - 1)
            vals = np.take(self.cat_log_probs, codes + self.cat_offset)
            buf[:, :nc] = np.where(missing[:, self.cat_var], 0.0, vals)
        if self.gauss_var.shape[0]:
            z = (x[:, self.gauss_var].astype(np.float64) - self.gauss_mean) * np.exp(-self.gauss_log_std)
            vals = -0.5 * z * z - self.gauss_log_std - HALF_LOG_2PI
            buf[:, nc : self.num_leaves] = np.where(missing[:, self.gauss_var], 0.0, vals)
        col = self.num_leaves
        for layer, width in zip(self.layers, self.widths):
            buf[:, col : col + width] = layer(buf[:, :col])
            col += width
        return buf[:, -1].copy()


class NumpyPolicy:
    """A ``policy.npz`` loaded for inference. ``predict(frames)``: uint8 ``(batch, 45, 80, 3)``
    BGR -> float64 ``(batch, 3)`` P(UP), P(LEFT), P(RIGHT)."""

    runtime = "numpy"

    def __init__(self, arrays: dict, source: str = "policy.npz") -> None:
        meta_text = str(_key(arrays, "policy_metadata", source))
        self.metadata = check_metadata(meta_text, source)
        self.method = str(_key(arrays, "preprocess_method", source))
        try:
            parse_method(self.method)
        except ValueError as exc:
            raise PolicyFormatError(f"{source}: preprocess_method: {exc}") from None
        self.legacy_gray = bool(arrays["legacy_gray"]) if "legacy_gray" in arrays else bool(
            self.metadata.get("legacy_gray", False)
        )
        self.class_var = int(_key(arrays, "class_var", source))
        self.num_classes = int(_key(arrays, "num_classes", source))
        if self.num_classes != len(self.metadata["actions"]):
            raise PolicyFormatError(
                f"{source}: num_classes is {self.num_classes}, metadata lists {len(self.metadata['actions'])} actions"
            )
        self.temperature = float(arrays["temperature"]) if "temperature" in arrays else 1.0
        if not (np.isfinite(self.temperature) and self.temperature > 0):
            raise PolicyFormatError(f"{source}: temperature must be a finite number > 0, got {self.temperature}")
        if str(_key(arrays, "spn_schema", source)) == TENSORIZED_SCHEMA:
            self.spn = NumpyTensorizedSPN(arrays, source)
        else:
            self.spn = NumpySPN(arrays, source)
        if not 0 <= self.class_var < self.spn.num_vars or self.spn.num_vars != 3601:
            raise PolicyFormatError(
                f"{source}: expected 3600 pixel variables + class variable, got num_vars={self.spn.num_vars}, "
                f"class_var={self.class_var}"
            )
        self.num_levels = num_levels(self.method)

    def predict(self, frames: np.ndarray) -> np.ndarray:
        """Class posterior ``(batch, num_classes)`` for uint8 BGR frames ``(batch, 45, 80, 3)``."""
        return self.predict_with_evidence(frames)[0]

    def predict_with_evidence(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Class posterior ``(batch, num_classes)`` and log P(frame) ``(batch,)`` (class summed out)."""
        pixels = preprocess(frames, self.method, self.legacy_gray)
        batch, c = pixels.shape[0], self.num_classes
        scores = None
        if isinstance(self.spn, NumpyTensorizedSPN):
            joint = self.spn.class_log_joint(pixels)
            if self.spn.max_classes:  # classified by max-product class scores; log P(frame) stays the sum
                scores = self.spn.class_log_joint(pixels, max_product=True)
        else:
            rows = np.insert(pixels, self.class_var, 0, axis=1)
            rows = np.repeat(rows, c, axis=0)
            rows[:, self.class_var] = np.tile(np.arange(c), batch)
            joint = self.spn.log_value(rows).reshape(batch, c)
        top = joint.max(axis=1, keepdims=True)
        evidence = (top + np.log(np.exp(joint - top).sum(axis=1, keepdims=True)))[:, 0]
        if scores is None:
            scores = joint
        scaled = (scores - scores.max(axis=1, keepdims=True)) / self.temperature  # calibration temperature
        p = np.exp(scaled)
        return p / p.sum(axis=1, keepdims=True), evidence


def load_npz(path: str | Path) -> NumpyPolicy:
    """Load ``policy.npz``; :class:`PolicyFormatError` names the file and the bad field."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # truncated / bit-flipped archives too
        raise PolicyFormatError(f"{path}: cannot read as a numpy .npz archive ({exc})") from None
    return NumpyPolicy(arrays, str(path))

