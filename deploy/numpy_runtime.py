"""numpy evaluator of ``policy.npz``: the compiled SPN's arrays plus preprocessing.

Needs only numpy (no torch). The arrays follow ``spn_torch/export.py`` (schema
``spn_torch.arrays/1``): value columns are categorical leaves, Gaussian leaves, then each layer
in evaluation order, root last. Everything is evaluated in float64.

At load the runtime compiles the arrays into a plan (:class:`_Plan`), as the torch engine does:

* values are node-major, ``(rows, batch)``, so each layer gathers whole rows;
* products whose children are all categorical leaves ("blocks") are read straight from the
  codes, without writing their leaves: blocks whose scope at least four blocks share are
  grouped by scope (one gather from a per-group table and one ``np.add.reduceat`` per pass),
  the others read one row per variable holding all their leaves on it, then one
  ``np.add.reduceat`` over each block's entries;
* for the class posterior, the nodes whose scope holds the class variable (the *spine*) are
  evaluated once per class value over copies of the rows they read, everything else once per
  frame. Other products use ``np.add.reduceat`` over children sorted by parent, sums a stable
  log-sum-exp over ``(children, nodes, batch)``.

``NumpySPN.log_value(x)`` is log S(x); ``NumpySPN.class_log_joint(x, class_var, C)`` is
log S(x, y) for every class value y.

The class posterior is divided by the policy's calibration ``temperature`` before the softmax (or,
when the file has a ``temperature_map``, by each frame's own temperature
``exp(clip(log_t0 + slope * (max_y score(x, y) - ref), log_t_lo, log_t_hi))``, the top class score).
A tensorized network (schema ``spn_torch.tensorized/1``) is evaluated by
``deploy/numpy_tensorized.py`` instead, all classes in one pass.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from deploy.numpy_frame_stats import NumpyAppearance
from deploy.numpy_preprocess import num_levels, parse_method, preprocess
from deploy.numpy_tensorized import TENSORIZED_SCHEMA, NumpyTensorizedSPN
from deploy.spec import PolicyFormatError, check_metadata

ARRAYS_SCHEMA = "spn_torch.arrays/1"
HALF_LOG_2PI = 0.9189385332046727
LOG_PAD = -1.0e30
WIDE = 4  # blocks sharing a scope from which a group table pays off


def _key(arrays: dict, key: str, source: str) -> np.ndarray:
    if key not in arrays:
        raise PolicyFormatError(f"{source}: missing array {key!r}")
    return np.asarray(arrays[key])


class _Product:
    """Products of one layer: ``(rows, batch) -> (n, batch)`` sums of children."""

    def __init__(self, child: np.ndarray, parent: np.ndarray, num_nodes: int) -> None:
        order = np.argsort(parent, kind="stable")
        self.child = child[order]
        counts = np.bincount(parent, minlength=num_nodes)
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)

    def __call__(self, buf: np.ndarray) -> np.ndarray:
        return np.add.reduceat(buf[self.child], self.starts, axis=0)


class _Sum:
    """Sums of one layer: ``(rows, batch) -> (n, batch)`` log-sum-exp of weighted children."""

    def __init__(self, child: np.ndarray, log_w: np.ndarray) -> None:
        self.child = np.ascontiguousarray(child.T)  # (W, n): reduce over the outer axis
        self.log_w = np.ascontiguousarray(log_w.T)[:, :, None]

    def __call__(self, buf: np.ndarray) -> np.ndarray:
        s = buf[self.child] + self.log_w  # (W, n, batch)
        m = s.max(axis=0)
        return m + np.log(np.exp(s - m).sum(axis=0))


class _Stage:
    """Layers over one buffer whose first ``num_inputs`` rows are given."""

    def __init__(self, num_inputs: int) -> None:
        self.num_inputs = num_inputs
        self.ops: list = []
        self.size = num_inputs

    def add(self, op, n: int) -> int:
        """Append ``op`` writing ``n`` rows; returns its first row."""
        self.ops.append((op, self.size, n))
        self.size += n
        return self.size - n

    def run(self, inputs: np.ndarray) -> np.ndarray:
        buf = np.empty((self.size, inputs.shape[1]))
        buf[: self.num_inputs] = inputs
        for op, start, n in self.ops:
            buf[start : start + n] = op(buf)
        return buf


class NumpySPN:
    """The compiled SPN from its exported arrays.

    ``log_value(x)``: ``(batch, num_vars) -> (batch,)``; ``class_log_joint(x, class_var, C)``:
    ``(batch, num_vars) -> (batch, C)``. Negative (or NaN) entries of ``x`` are missing and
    summed out.
    """

    def __init__(self, arrays: dict, source: str = "arrays") -> None:
        schema = str(_key(arrays, "spn_schema", source))
        if schema != ARRAYS_SCHEMA:
            raise PolicyFormatError(f"{source}: spn_schema is {schema!r}, expected {ARRAYS_SCHEMA!r}")
        self.source = source
        self.num_vars = int(_key(arrays, "num_vars", source))
        self.cat_var = _key(arrays, "cat_var", source).astype(np.intp)
        lp = _key(arrays, "cat_log_probs", source).astype(np.float64)
        self.max_categories = int(lp.shape[1]) if lp.ndim == 2 else 1
        self.cat_log_probs = lp.reshape(len(self.cat_var), self.max_categories)
        self.extended = np.concatenate([self.cat_log_probs, np.zeros((len(lp), 1))], 1)  # code K: missing
        self.gauss_var = _key(arrays, "gauss_var", source).astype(np.intp)
        self.gauss_mean = _key(arrays, "gauss_mean", source).astype(np.float64)
        self.gauss_log_std = _key(arrays, "gauss_log_std", source).astype(np.float64)
        self.num_cat = len(self.cat_var)
        self.cat_vars = np.unique(self.cat_var)
        self.num_leaves = self.num_cat + len(self.gauss_var)
        self.layers: list[tuple[str, int, np.ndarray, np.ndarray]] = []
        for i in range(int(_key(arrays, "num_layers", source))):
            where = f"{source}: layer{i}"
            kind = str(_key(arrays, f"layer{i}_kind", source))
            n = int(_key(arrays, f"layer{i}_num_nodes", source))
            child = _key(arrays, f"layer{i}_child", source).astype(np.intp)
            if kind == "product":
                parent = _key(arrays, f"layer{i}_parent", source).astype(np.intp)
                counts = np.bincount(parent, minlength=n) if parent.size else np.zeros(n, np.intp)
                if child.shape != parent.shape or counts.shape[0] != n or (counts == 0).any():
                    raise PolicyFormatError(f"{where}: every product node needs at least one edge")
                self.layers.append((kind, n, child, parent))
            elif kind == "sum":
                mask = _key(arrays, f"layer{i}_mask", source).astype(bool)
                log_w = _key(arrays, f"layer{i}_log_weights", source).astype(np.float64)
                if child.shape != mask.shape or child.shape != log_w.shape or child.ndim != 2:
                    raise PolicyFormatError(f"{where}: child, mask and log_weights must share one (n, W) shape")
                self.layers.append((kind, n, child, np.where(mask, log_w, LOG_PAD)))
            else:
                raise PolicyFormatError(f"{where}: unknown layer kind {kind!r}")
        self.num_columns = self.num_leaves + sum(layer[1] for layer in self.layers)
        start = self.num_leaves
        for i, (_, n, child, _) in enumerate(self.layers):
            if child.size and (child.min() < 0 or child.max() >= start):
                raise PolicyFormatError(f"{source}: layer{i}_child refers to a column that is not computed before it")
            start += n
        self._plans: dict[int, _Plan] = {}

    def plan(self, class_var: int) -> "_Plan":
        """The evaluation plan for ``class_var`` (-1: plain evaluation), built once."""
        if class_var not in self._plans:
            self._plans[class_var] = _Plan(self, class_var)
        return self._plans[class_var]

    def codes(self, x: np.ndarray, missing: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """``(codes (batch, num_vars) intp, missing)``: a missing entry becomes code ``K`` (log 1)."""
        x = np.asarray(x)
        if x.ndim != 2 or x.shape[1] != self.num_vars:
            raise ValueError(f"SPN input must be (batch, {self.num_vars}), got {x.shape}")
        if missing is None:
            missing = (x < 0) | np.isnan(x) if np.issubdtype(x.dtype, np.floating) else x < 0
        codes = np.where(missing, 0, x).astype(np.intp)
        if self.num_cat and codes.size and codes[:, self.cat_vars].max() >= self.max_categories:
            raise ValueError(f"{self.source}: a categorical value is {self.max_categories} or more")
        codes[missing] = self.max_categories
        return codes, missing

    def log_value(self, x: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        """log S(x) ``(batch,)`` for ``x`` ``(batch, num_vars)``; missing (default: x < 0) sum out."""
        codes, missing = self.codes(x, missing)
        return self.plan(-1).run(x, codes, missing, 1)[:, 0]

    def class_log_joint(self, x: np.ndarray, class_var: int, num_classes: int) -> np.ndarray:
        """log S(x, y) ``(batch, num_classes)`` for every class value y; the class column of ``x`` is ignored."""
        if not 0 <= class_var < self.num_vars:
            raise ValueError(f"class_var {class_var} is not a variable of the network")
        if num_classes > self.max_categories:
            raise ValueError(f"{num_classes} classes but the leaf tables hold {self.max_categories} values")
        x = np.array(x, copy=True)
        x[:, class_var] = -1
        codes, missing = self.codes(x, None)
        return self.plan(class_var).run(x, codes, missing, num_classes)


class _Plan:
    """Two-stage evaluation of a :class:`NumpySPN` for one class variable (-1: none).

    Free stage rows: the leaves other nodes read, the Gaussian leaves, the blocks, then the
    free internal nodes in layer order. Spine stage rows: the free rows the spine reads, the
    class leaves, then the spine nodes in layer order.
    """

    def __init__(self, spn: NumpySPN, class_var: int) -> None:
        self.spn = spn
        total, n_cat = spn.num_columns, spn.num_cat
        is_cat = np.zeros(total, dtype=bool)
        is_cat[:n_cat] = True
        dep = np.zeros(total, dtype=bool)  # the scope holds the class variable
        if class_var >= 0:
            dep[:n_cat] = spn.cat_var == class_var
        edges = []  # per layer: (node columns, children (E,), local parent (E,)) of the real edges
        col = spn.num_leaves
        for kind, n, child, extra in spn.layers:
            cols = np.arange(col, col + n)
            if kind == "product":
                kid, par = child, extra
            else:
                real = extra > LOG_PAD / 2
                kid, par = child[real], np.nonzero(real)[0]
            hit = np.zeros(n, dtype=bool)
            np.logical_or.at(hit, par, dep[kid])
            dep[cols] = hit
            edges.append((cols, kid, par))
            col += n
        # blocks: free products of categorical leaves; those whose scope at least WIDE blocks share
        # get group tables, narrower ones per-variable rows (a group table would be mostly padding)
        found: list[tuple[int, np.ndarray]] = []
        for (cols, kid, par), (kind, n, _, _) in zip(edges, spn.layers):
            if kind != "product":
                continue
            leafy = np.ones(n, dtype=bool)
            np.logical_and.at(leafy, par, is_cat[kid])
            order = np.argsort(par, kind="stable")
            groups = np.split(kid[order], np.cumsum(np.bincount(par, minlength=n))[:-1])
            found.extend((int(cols[i]), groups[i]) for i in np.flatnonzero(leafy & ~dep[cols]))
        share: dict[tuple, int] = {}
        for _, leaves in found:
            key = tuple(sorted(spn.cat_var[leaves].tolist()))
            share[key] = share.get(key, 0) + 1
        wide = [share[tuple(sorted(spn.cat_var[leaves].tolist()))] >= WIDE for _, leaves in found]
        chosen = [f for f, w in zip(found, wide) if w]
        narrow = sorted((f for f, w in zip(found, wide) if not w), key=lambda t: t[0])
        is_block = np.zeros(total, dtype=bool)
        is_block[[c for c, _ in found]] = True
        blocks = [leaves for _, leaves in sorted(chosen, key=lambda t: t[0])]
        block_cols = np.array(sorted(c for c, _ in chosen), dtype=np.intp)
        narrow_cols = np.array([c for c, _ in narrow], dtype=np.intp)
        needed = np.zeros(total, dtype=bool)  # read by a node that is not a block
        for cols, kid, par in edges:
            needed[kid[~is_block[cols[par]]]] = True
        self.leaves = np.flatnonzero(needed[:n_cat] & ~dep[:n_cat])
        self.class_leaves = np.flatnonzero(dep[:n_cat])
        row = np.full(total, -1, dtype=np.intp)
        start = 0
        for part in (self.leaves, np.arange(n_cat, spn.num_leaves), block_cols, narrow_cols):
            row[part] = start + np.arange(len(part))
            start += len(part)
        self.free = _Stage(start)
        self._blocks(blocks)
        self._narrow_blocks([leaves for _, leaves in narrow])
        for (cols, kid, par), (kind, n, child, extra) in zip(edges, spn.layers):
            keep = ~dep[cols] & ~is_block[cols]
            if keep.any():
                first = self.free.add(self._op(kind, child, extra, kid, par, keep, row), int(keep.sum()))
                row[cols[keep]] = first + np.arange(int(keep.sum()))
        self.root_in_spine = bool(dep[total - 1])
        self.root_row = int(row[total - 1])
        if not self.root_in_spine:
            return
        read = np.zeros(total, dtype=bool)
        for cols, kid, par in edges:
            sel = dep[cols[par]] & ~dep[kid]
            read[kid[sel]] = True
        read_cols = np.flatnonzero(read)
        self.spine_reads = row[read_cols]
        srow = np.full(total, -1, dtype=np.intp)
        srow[read_cols] = np.arange(len(read_cols))
        srow[self.class_leaves] = len(read_cols) + np.arange(len(self.class_leaves))
        self.spine = _Stage(len(read_cols) + len(self.class_leaves))
        for (cols, kid, par), (kind, n, child, extra) in zip(edges, spn.layers):
            keep = dep[cols]
            if keep.any():
                first = self.spine.add(self._op(kind, child, extra, kid, par, keep, srow), int(keep.sum()))
                srow[cols[keep]] = first + np.arange(int(keep.sum()))
        self.root_row = int(srow[total - 1])

    @staticmethod
    def _op(kind: str, child: np.ndarray, extra: np.ndarray, kid: np.ndarray, par: np.ndarray,
            keep: np.ndarray, row: np.ndarray):
        """The layer restricted to the nodes ``keep``, children mapped to stage rows ``row``."""
        if kind == "product":
            local = np.cumsum(keep) - 1
            edge = keep[par]
            return _Product(row[kid[edge]], local[par[edge]], int(keep.sum()))
        real = extra[keep] > LOG_PAD / 2
        return _Sum(np.where(real, row[child[keep]], 0), extra[keep])

    def _blocks(self, blocks: list[np.ndarray]) -> None:
        """Group the blocks by scope; table row ``(scope variable, value)`` holds the group's leaves."""
        spn = self.spn
        k1 = spn.max_categories + 1
        groups: dict[tuple, list[int]] = {}
        for b, leaves in enumerate(blocks):
            groups.setdefault(tuple(sorted(spn.cat_var[leaves].tolist())), []).append(b)
        width = max((len(g) for g in groups.values()), default=1)  # the table is stored slot-major (width, rows)
        bag_var: list[int] = []
        starts: list[int] = []
        table: list[np.ndarray] = []
        slot = np.zeros(len(blocks), dtype=np.intp)
        for gi, (scope, members) in enumerate(groups.items()):
            starts.append(len(bag_var))
            by_var = [dict(zip(spn.cat_var[blocks[b]].tolist(), blocks[b].tolist())) for b in members]
            leaf = np.array([[d[v] for d in by_var] for v in scope], dtype=np.intp)  # (|scope|, k_g)
            rows = np.zeros((len(scope), k1, width))
            rows[:, :, : len(members)] = spn.extended[leaf].transpose(0, 2, 1)
            table.append(rows.reshape(-1, width))
            bag_var.extend(scope)
            slot[members] = gi * width + np.arange(len(members))
        self.bag_var = np.array(bag_var, dtype=np.intp)
        self.bag_base = np.arange(len(bag_var), dtype=np.intp) * k1
        self.bag_starts = np.array(starts, dtype=np.intp)
        self.bag_table = np.ascontiguousarray((np.concatenate(table) if table else np.zeros((0, width))).T)  # (width, rows)
        self.block_slot = slot

    def _narrow_blocks(self, blocks: list[np.ndarray]) -> None:
        """Blocks whose scope fewer than WIDE blocks share: table row ``(variable, value)`` holds
        every such block's leaf on that variable, so a frame gathers one contiguous row per
        variable and each block adds its entries (``np.add.reduceat`` over them in block order)."""
        spn = self.spn
        k1 = spn.max_categories + 1
        leaves = np.concatenate(blocks) if blocks else np.zeros(0, dtype=np.intp)
        row_var, pos = np.unique(spn.cat_var[leaves], return_inverse=True)
        counts = np.bincount(pos, minlength=len(row_var))
        width = int(counts.max()) if len(counts) else 1
        order = np.argsort(pos, kind="stable")
        first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
        slot = np.empty(len(leaves), dtype=np.intp)  # each leaf's place among the gathered rows
        slot[order] = pos[order] * width + (np.arange(len(leaves)) - first[pos[order]])
        table = np.zeros((len(row_var), k1, width))  # (variable, value, slot); empty slots stay 0
        r, c = np.divmod(slot, width)
        table[r, :, c] = spn.extended[leaves]
        self.narrow_var = row_var.astype(np.intp)
        self.narrow_base = np.arange(len(row_var), dtype=np.intp) * k1
        self.narrow_table = table.reshape(len(row_var) * k1, width)
        self.narrow_slot = slot  # leaves in block order
        sizes = np.array([len(b) for b in blocks], dtype=np.intp)
        self.narrow_starts = (np.cumsum(sizes) - sizes).astype(np.intp)

    def run(self, x: np.ndarray, codes: np.ndarray, missing: np.ndarray, copies: int) -> np.ndarray:
        """Root log-values ``(batch, copies)``: copy ``c`` sets the class leaves to class value ``c``."""
        spn = self.spn
        batch = codes.shape[0]
        inputs = np.empty((self.free.num_inputs, batch))
        n_leaf, n_g = len(self.leaves), len(spn.gauss_var)
        if n_leaf:
            idx = self.leaves[:, None] * (spn.max_categories + 1) + codes[:, spn.cat_var[self.leaves]].T
            inputs[:n_leaf] = spn.extended.reshape(-1)[idx]
        if n_g:
            xs = np.where(missing, 0.0, x).astype(np.float64)[:, spn.gauss_var].T
            z = (xs - spn.gauss_mean[:, None]) * np.exp(-spn.gauss_log_std)[:, None]
            vals = -0.5 * z * z - (spn.gauss_log_std + HALF_LOG_2PI)[:, None]
            inputs[n_leaf : n_leaf + n_g] = np.where(missing[:, spn.gauss_var].T, 0.0, vals)
        if len(self.bag_var) and batch:
            picked = np.take(self.bag_table, codes[:, self.bag_var] + self.bag_base, axis=1)  # (width, batch, bag rows)
            sums = np.add.reduceat(picked, self.bag_starts, axis=2).transpose(1, 2, 0).reshape(batch, -1)
            inputs[n_leaf + n_g : n_leaf + n_g + len(self.block_slot)] = sums[:, self.block_slot].T
        if len(self.narrow_starts) and batch:
            at = n_leaf + n_g + len(self.block_slot)
            if batch == 1:
                rows = self.narrow_table[codes[0, self.narrow_var] + self.narrow_base]  # (vars, width)
                inputs[at:, 0] = np.add.reduceat(rows.reshape(-1)[self.narrow_slot], self.narrow_starts)
            else:  # node-major (vars * width, batch) rows, so the sums run over whole rows
                rows = self.narrow_table[(codes[:, self.narrow_var] + self.narrow_base).T]  # (vars, batch, width)
                leaves = rows.transpose(0, 2, 1).reshape(-1, batch)
                inputs[at:] = np.add.reduceat(leaves[self.narrow_slot], self.narrow_starts, axis=0)
        free = self.free.run(inputs)
        if not self.root_in_spine:
            return np.repeat(free[self.root_row][:, None], copies, axis=1)
        shared = np.tile(free[self.spine_reads], (1, copies))  # column c * batch + b
        cls = np.repeat(spn.cat_log_probs[self.class_leaves, :copies], batch, axis=1)
        out = self.spine.run(np.concatenate([shared, cls], 0))
        return out[self.root_row].reshape(copies, batch).T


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
        # the evidence temperature map [log_t0, slope, ref, log_t_lo, log_t_hi]; files without it: `temperature`
        self.temperature_map = None
        if "temperature_map" in arrays:
            tmap = np.asarray(arrays["temperature_map"], dtype=np.float64)
            if tmap.shape != (5,) or not np.isfinite(tmap).all() or tmap[3] > tmap[4]:
                raise PolicyFormatError(f"{source}: temperature_map must be 5 finite numbers [log_t0, slope, ref, "
                                        f"log_t_lo, log_t_hi] with log_t_lo <= log_t_hi, got {tmap.tolist()}")
            self.temperature_map = tmap
        if str(_key(arrays, "spn_schema", source)) == TENSORIZED_SCHEMA:
            self.spn = NumpyTensorizedSPN(arrays, source)
        else:
            self.spn = NumpySPN(arrays, source)
        if not 0 <= self.class_var < self.spn.num_vars or self.spn.num_vars != 3601:
            raise PolicyFormatError(
                f"{source}: expected 3600 pixel variables + class variable, got num_vars={self.spn.num_vars}, "
                f"class_var={self.class_var}"
            )
        if isinstance(self.spn, NumpySPN):
            if self.num_classes > self.spn.max_categories:
                raise PolicyFormatError(
                    f"{source}: {self.num_classes} classes but the leaf tables hold {self.spn.max_categories} values"
                )
            self.spn.plan(self.class_var)
        self.num_levels = num_levels(self.method)
        # the appearance model (a factor of log P(frame)); files without it: log P(pixels) alone
        self.appearance = NumpyAppearance(arrays, source) if "appearance_version" in arrays else None

    def predict(self, frames: np.ndarray) -> np.ndarray:
        """Class posterior ``(batch, num_classes)`` for uint8 BGR frames ``(batch, 45, 80, 3)``."""
        return self._posterior_and_pixel_evidence(frames)[0]

    def predict_with_evidence(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Class posterior ``(batch, num_classes)`` and log P(frame) ``(batch,)`` (class summed out;
        the pixel network's log P(pixels) plus the appearance model's log-density, when the file has one)."""
        probs, evidence = self._posterior_and_pixel_evidence(frames)
        if self.appearance is not None:
            evidence = evidence + self.appearance(frames)
        return probs, evidence

    def _posterior_and_pixel_evidence(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Class posterior ``(batch, num_classes)`` and the pixel network's log P(pixels) ``(batch,)``."""
        pixels = preprocess(frames, self.method, self.legacy_gray)
        scores = None
        if isinstance(self.spn, NumpyTensorizedSPN):
            joint = self.spn.class_log_joint(pixels)
            if self.spn.max_classes:  # classified by max-product class scores; log P(frame) stays the sum
                scores = self.spn.class_log_joint(pixels, max_product=True)
        else:
            rows = np.insert(pixels, self.class_var, 0, axis=1)
            joint = self.spn.class_log_joint(rows, self.class_var, self.num_classes)
        top = joint.max(axis=1, keepdims=True)
        evidence = (top + np.log(np.exp(joint - top).sum(axis=1, keepdims=True)))[:, 0]
        if scores is None:
            scores = joint
        top_score = scores.max(axis=1, keepdims=True)
        if self.temperature_map is None:
            temperature = self.temperature  # calibration temperature
        else:  # the frame's own temperature, a function of its top class score
            log_t0, slope, ref, lo, hi = self.temperature_map
            temperature = np.exp(np.clip(log_t0 + slope * (top_score - ref), lo, hi))
        scaled = (scores - top_score) / temperature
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
