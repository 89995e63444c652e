"""The compiled SPN: a ``torch.nn.Module`` of leaf, product and sum layers over node-major buffers.

Public column layout (what :meth:`CompiledSPN.values`, :meth:`propagate` and :meth:`top_down`
speak, ``(batch, num_columns)``, and what ``spn_torch.export`` writes): column 0 holds
log 1 = 0 (padding reads it), then the categorical leaves, the Gaussian leaves, and each
internal layer's nodes in evaluation order; the root is the last column.

Inside, values live in *node-major* buffers ``(rows, batch)``: row ``r`` holds one node's
log-values for the whole batch, so a layer reads its children as whole contiguous rows and the
cost per frame falls with the batch. Evaluation runs in two stages:

* the **free stage** ``(num_free, batch)``, laid out like the public columns: row 0 = 0, the
  categorical and Gaussian leaves, then every node whose scope lacks the class variable. When
  the first free layer holds only products of categorical leaves, the *fast* passes (root
  values, class posterior, MPE, counts, sampling) read those products straight from the input
  codes (:class:`~spn_torch.layers.leaf_blocks.LeafBlocks`) and write only the leaves that
  other nodes read; :meth:`values`, :meth:`propagate` and leaf learning use every row;
* the **spine stage**: the nodes whose scope holds the class variable (for a LearnSPN with a
  class split: the root and one product per class) over their own buffer, whose first rows are
  the free rows and class leaves they read. :meth:`class_log_joint` runs the free stage once per
  frame and only the spine once per class value.

Every query is a batched pass over whole layers (no Python loop over nodes), scriptable with
``torch.jit.script`` and traceable by ``torch.export``. Semirings are the ints of
:mod:`spn_torch.semiring`.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

from spn_torch.layers import CategoricalLeafLayer, GaussianLeafLayer
from spn_torch.layers.columns import add_rows_, gather_rows
from spn_torch.logspace import LOG_PAD
from spn_torch.semiring import Semiring


class CompiledSPN(nn.Module):
    """Layered log-space evaluator of a valid SPN (built by :func:`spn_torch.compile_graph`).

    Args:
        num_vars: number of variables of the input rows.
        categorical: the categorical/indicator leaf layer (may hold zero leaves).
        gaussian: the Gaussian leaf layer (may hold zero leaves).
        layers: internal layers of the free stage in evaluation order; their rows index the
            free-stage buffer.
        num_categories: ``(num_vars,)`` category count of each categorical variable (0 for
            continuous ones).
        class_var: the class variable (-1: none); the spine holds the nodes above its leaves.
        spine_layers: layers of the spine stage; their rows index the spine buffer, whose first
            ``len(spine_inputs)`` rows are copies of free rows ``spine_inputs``.
        spine_inputs: ``(n_in,)`` free rows read by the spine (row 0 first); the last
            ``len(spine_class_leaves)`` are class leaves.
        spine_class_leaves: ``(n_cls,)`` categorical leaf index of each class-leaf input.
    """

    def __init__(
        self,
        num_vars: int,
        categorical: CategoricalLeafLayer,
        gaussian: GaussianLeafLayer,
        layers: List[nn.Module],
        num_categories: Tensor,
        class_var: int = -1,
        spine_layers: Optional[List[nn.Module]] = None,
        spine_inputs: Optional[Tensor] = None,
        spine_class_leaves: Optional[Tensor] = None,
    ) -> None:
        super().__init__()
        spine_layers = list(spine_layers or [])
        self.num_vars: int = int(num_vars)
        self.categorical = categorical
        self.gaussian = gaussian
        self.fused: bool = bool(categorical.has_blocks)
        if self.fused:
            assert layers[0].kind == "product" and layers[0].num_nodes == categorical.num_blocks, (
                "fused leaf blocks must be the first free layer"
            )
        self.layers = nn.ModuleList(list(layers) + spine_layers)
        self.free_layers = nn.ModuleList(layers)
        self.free_rest = nn.ModuleList(layers[1:] if self.fused else layers)
        self.spine_layers = nn.ModuleList(spine_layers)
        self.free_top_down = nn.ModuleList(list(reversed(layers)))
        self.spine_top_down = nn.ModuleList(list(reversed(spine_layers)))
        self.num_leaves: int = categorical.num_leaves + gaussian.num_leaves
        self.gauss_offset: int = 1 + categorical.num_leaves
        self.first_offset: int = int(layers[0].offset) if layers else self.gauss_offset + gaussian.num_leaves
        self.num_free: int = self.gauss_offset + gaussian.num_leaves + sum(int(m.num_nodes) for m in layers)
        self.num_spine_nodes: int = sum(int(m.num_nodes) for m in spine_layers)
        self.has_spine: bool = self.num_spine_nodes > 0
        if spine_inputs is None:
            spine_inputs = torch.zeros(1, dtype=torch.long)
        if spine_class_leaves is None:
            spine_class_leaves = torch.zeros(0, dtype=torch.long)
        self.num_spine_inputs: int = int(spine_inputs.shape[0])
        self.num_columns: int = self.num_free + self.num_spine_nodes
        self.register_buffer("num_categories", num_categories.long())
        self.class_var: int = int(class_var)
        self.register_buffer("spine_inputs", spine_inputs.long())
        n_cls = int(spine_class_leaves.shape[0])
        self.register_buffer("spine_free_inputs", spine_inputs[: self.num_spine_inputs - n_cls].long())
        self.register_buffer("spine_class_leaves", spine_class_leaves.long())
        cat_vars = torch.unique(categorical.var)
        self.register_buffer("check_vars", cat_vars)
        self.all_categorical: bool = int(cat_vars.numel()) == self.num_vars
        self._check_layout(layers, spine_layers)

    def _check_layout(self, layers: List[nn.Module], spine_layers: List[nn.Module]) -> None:
        row = self.gauss_offset + self.gaussian.num_leaves
        for m in layers:
            assert m.offset == row, f"free layer at row {m.offset}, expected {row}"
            row += m.num_nodes
        row = self.num_spine_inputs
        for m in spine_layers:
            assert m.offset == row, f"spine layer at row {m.offset}, expected {row}"
            row += m.num_nodes

    # ------------------------------------------------------------------ helpers
    def default_missing(self, x: Tensor) -> Tensor:
        """Missing-value mask implied by ``x``: negative values and NaN are unobserved."""
        if x.is_floating_point():
            return (x < 0) | torch.isnan(x)
        return x < 0

    def _inputs(self, x: Tensor, missing: Optional[Tensor]) -> Tensor:
        """The missing mask ``(batch, num_vars)`` of ``x`` (given or implied), after shape checks."""
        torch._assert(x.dim() == 2, "SPN input must be (batch, num_vars)")
        torch._assert(x.shape[1] == self.num_vars, "SPN input has the wrong number of variables")
        if missing is None:
            return self.default_missing(x)
        torch._assert(missing.shape == x.shape, "missing mask must have the input's shape (batch, num_vars)")
        return missing

    def _codes(self, x: Tensor, missing: Tensor, semiring: Semiring) -> Tensor:
        """Leaf-table codes ``(batch, num_vars)`` int64: the value, or ``K`` / ``K + 1`` where missing.

        Raises when an observed categorical value is ``max_categories`` or more.
        """
        k = self.categorical.max_categories
        if x.dtype != torch.long:
            x = x.long()
        if self.categorical.num_leaves > 0 and x.numel() > 0:
            if torch.jit.is_scripting():
                top = int(self._categorical_max(x).max())
                if top >= k:  # rare: look again without the masked entries, which may hold anything
                    top = int(self._categorical_max(torch.where(missing, torch.zeros_like(x), x)).max())
                torch._assert(top < k, "categorical value outside the leaf tables (max_categories)")
            else:
                self._check_codes(x, missing, k)
        return x.masked_fill(missing, k + 1 if semiring == Semiring.MAX_PRODUCT else k)

    def _categorical_max(self, x: Tensor) -> Tensor:
        return x if self.all_categorical else x.index_select(1, self.check_vars)

    @torch.jit.unused
    def _check_codes(self, x: Tensor, missing: Tensor, k: int) -> None:
        """Eager / ``torch.export`` version of the range check (no data-dependent branch while exporting)."""
        if torch.compiler.is_compiling():
            top = self._categorical_max(torch.where(missing, torch.zeros_like(x), x)).max()
        else:
            top = self._categorical_max(x).max()
            if bool(top >= k):
                top = self._categorical_max(torch.where(missing, torch.zeros_like(x), x)).max()
        torch._assert_async(top < k, "categorical value outside the leaf tables (max_categories)")

    def _free(self, x: Tensor, missing: Tensor, semiring: Semiring, fast: bool, skip_class: bool) -> Tensor:
        """The free-stage buffer ``(num_free, batch)``.

        ``fast`` reads fused leaf blocks from the codes and writes only the leaves other nodes
        read (not when the leaf tables need gradients); ``skip_class`` also leaves out the
        class variable's leaves (the class posterior supplies them per class).
        """
        cat = self.categorical
        if not torch.jit.is_scripting():
            cat.refresh_if_stale()
        fast = fast and not (cat.log_probs.requires_grad and torch.is_grad_enabled())
        codes = self._codes(x, missing, semiring)
        buf = torch.empty([self.num_free, x.shape[0]], dtype=cat.log_probs.dtype, device=x.device)
        buf.narrow(0, 0, 1).fill_(0.0)
        count = cat.num_leaves
        if fast:
            count = cat.num_needed_nonclass if skip_class else cat.num_needed
        if count > 0:
            cat.write(buf, 1, codes.t().contiguous(), count, semiring)
        if self.gaussian.num_leaves > 0:
            values = self.gaussian(x.t().contiguous(), missing.t().contiguous(), semiring)
            buf.narrow(0, self.gauss_offset, self.gaussian.num_leaves).copy_(values)
        if fast:
            if self.fused:
                cat.write_blocks(buf, codes)
            for layer in self.free_rest:
                layer.write(buf, semiring)
        else:
            for layer in self.free_layers:
                layer.write(buf, semiring)
        return buf

    def _spine(self, free: Tensor, semiring: Semiring, class_values: Optional[Tensor], copies: int) -> Tensor:
        """The spine buffer ``(num_spine_inputs + num_spine_nodes, copies * batch)``.

        Without ``class_values`` the spine reads the class leaves from ``free``; with them
        (``(n_cls, copies * batch)``, column ``c * batch + b`` = class value ``c`` for frame
        ``b``) every free input is repeated for each of the ``copies`` class values.
        """
        if class_values is None:
            inputs = gather_rows(free, self.spine_inputs)
        else:
            shared = gather_rows(free, self.spine_free_inputs)
            n, batch = shared.shape[0], shared.shape[1]
            if batch == 1:
                shared = shared.expand(n, copies)
            else:
                shared = shared.unsqueeze(1).expand(n, copies, batch).reshape(n, copies * batch)
            inputs = torch.cat([shared, class_values], 0)
        buf = torch.cat([inputs, inputs.new_empty(self.num_spine_nodes, inputs.shape[1])], 0)
        for layer in self.spine_layers:
            layer.write(buf, semiring)
        return buf

    def _stages(self, x: Tensor, missing: Optional[Tensor], semiring: Semiring, fast: bool) -> Tuple[Tensor, Tensor, Tensor]:
        """``(missing, free buffer, spine buffer)``; the spine buffer is empty without a spine."""
        missing = self._inputs(x, missing)
        free = self._free(x, missing, semiring, fast, False)
        if self.has_spine:
            return missing, free, self._spine(free, semiring, None, 1)
        return missing, free, free.new_empty(0, free.shape[1])

    def _root(self, free: Tensor, spine: Tensor) -> Tensor:
        return spine[-1] if self.has_spine else free[-1]

    def _columns(self, free: Tensor, spine: Tensor) -> Tensor:
        """Node-major ``(num_columns, batch)`` values of every node from the two stage buffers."""
        if self.has_spine:
            return torch.cat([free, spine.narrow(0, self.num_spine_inputs, self.num_spine_nodes)], 0)
        return free

    # ------------------------------------------------------------------ values
    @torch.jit.export
    def values(self, x: Tensor, missing: Optional[Tensor] = None, semiring: Semiring = Semiring.SUM_PRODUCT) -> Tensor:
        """Log-values of every node, ``(batch, num_columns)``, in the given semiring."""
        _, free, spine = self._stages(x, missing, semiring, False)
        return self._columns(free, spine).t()

    @torch.jit.export
    def leaf_values(self, x: Tensor, missing: Optional[Tensor] = None, semiring: Semiring = Semiring.SUM_PRODUCT) -> Tensor:
        """``(batch, num_leaves)`` log-values of the categorical then the Gaussian leaves."""
        missing = self._inputs(x, missing)
        cat = self.categorical
        if not torch.jit.is_scripting():
            cat.refresh_if_stale()
        buf = torch.empty([self.gauss_offset + self.gaussian.num_leaves, x.shape[0]], dtype=cat.log_probs.dtype, device=x.device)
        if cat.num_leaves > 0:
            cat.write(buf, 1, self._codes(x, missing, semiring).t().contiguous(), cat.num_leaves, semiring)
        if self.gaussian.num_leaves > 0:
            values = self.gaussian(x.t().contiguous(), missing.t().contiguous(), semiring)
            buf.narrow(0, self.gauss_offset, self.gaussian.num_leaves).copy_(values)
        return buf.narrow(0, 1, self.num_leaves).t()

    @torch.jit.export
    def propagate(self, leaves: Tensor, semiring: Semiring = Semiring.SUM_PRODUCT) -> Tensor:
        """Run the internal layers over leaf log-values ``(batch, num_leaves)``: ``(batch, num_columns)``.

        Differentiable in ``leaves``. The buffers are allocated once per stage and each layer
        writes its own rows; a layer only reads rows written before it, and ``index_select``'s
        backward needs no saved values, so autograd stays exact through the in-place writes.
        """
        torch._assert(leaves.dim() == 2 and leaves.shape[1] == self.num_leaves, "leaves must be (batch, num_leaves)")
        buf = torch.empty([self.num_free, leaves.shape[0]], dtype=leaves.dtype, device=leaves.device)
        buf.narrow(0, 0, 1).fill_(0.0)
        buf.narrow(0, 1, self.num_leaves).copy_(leaves.t())
        for layer in self.free_layers:
            layer.write(buf, semiring)
        spine = self._spine(buf, semiring, None, 1) if self.has_spine else buf.new_empty(0, buf.shape[1])
        return self._columns(buf, spine).t()

    # ------------------------------------------------------------------ queries
    def forward(self, x: Tensor, missing: Optional[Tensor] = None) -> Tensor:
        """log S(x), ``(batch, num_vars) -> (batch,)``; missing variables are summed out."""
        _, free, spine = self._stages(x, missing, Semiring.SUM_PRODUCT, True)
        return self._root(free, spine)

    @torch.jit.export
    def log_max(self, x: Tensor, missing: Optional[Tensor] = None) -> Tensor:
        """log of the max-product value, ``(batch,)``: the MPE probability of the missing variables."""
        _, free, spine = self._stages(x, missing, Semiring.MAX_PRODUCT, True)
        return self._root(free, spine)

    @torch.jit.export
    def class_log_joint(self, x: Tensor, class_var: int, num_classes: int, missing: Optional[Tensor] = None) -> Tensor:
        """log S(x, Y = y) for every class y in one batched pass: ``(batch, num_vars) -> (batch, num_classes)``.

        The class column of ``x`` is ignored; other missing variables (mask or negative) are
        marginalized. ``logsumexp`` over the classes gives log S(x) with the class summed out.
        With ``class_var`` the compiled class variable, the nodes without the class variable in
        their scope are evaluated once per frame and only the spine once per class.
        """
        batch = x.shape[0]
        if class_var == self.class_var and self.has_spine:
            missing = self._inputs(x, missing)
            free = self._free(x, missing, Semiring.SUM_PRODUCT, True, True)
            class_values = self.categorical.class_values(self.spine_class_leaves, num_classes)  # (n_cls, C)
            if batch != 1:
                n_cls = class_values.shape[0]
                class_values = class_values.unsqueeze(2).expand(n_cls, num_classes, batch).reshape(n_cls, num_classes * batch)
            spine = self._spine(free, Semiring.SUM_PRODUCT, class_values, num_classes)
            return spine[-1].view(num_classes, batch).t()
        torch._assert(0 <= class_var < self.num_vars, "class_var is not a variable of the network")
        if missing is None:
            missing = self.default_missing(x)
        labels = torch.arange(num_classes, device=x.device).to(x.dtype).repeat(batch)
        rows = x.repeat_interleave(num_classes, 0)
        rows[:, class_var] = labels
        miss = missing.repeat_interleave(num_classes, 0)
        miss[:, class_var] = False
        return self.forward(rows, miss).view(batch, num_classes)

    @torch.jit.export
    def class_log_posterior(self, x: Tensor, class_var: int, num_classes: int, missing: Optional[Tensor] = None) -> Tensor:
        """log P(Y = y | x) for every class y, ``(batch, num_classes)`` (see :meth:`class_log_joint`)."""
        return torch.log_softmax(self.class_log_joint(x, class_var, num_classes, missing), dim=1)

    # ------------------------------------------------------------------ top-down
    def _backtrack(self, free: Tensor, spine: Tensor, noise: bool) -> Tuple[Tensor, Tensor, List[Tensor]]:
        """Induced-tree membership of the free and spine rows, and the sum-layer edge counts."""
        batch = free.shape[1]
        counts: List[Tensor] = []
        free_active = torch.zeros_like(free)
        spine_active = free.new_zeros(0, batch)
        if self.has_spine:
            spine_active = torch.zeros_like(spine)
            spine_active[-1] = 1.0
            for layer in self.spine_top_down:
                spine_active, c = layer.backtrack(spine, spine_active, noise)
                if c.numel() > 0:
                    counts.append(c)
            add_rows_(free_active, self.spine_inputs, spine_active.narrow(0, 0, self.num_spine_inputs))
        else:
            free_active[-1] = 1.0
        for layer in self.free_top_down:
            free_active, c = layer.backtrack(free, free_active, noise)
            if c.numel() > 0:
                counts.append(c)
        counts.reverse()
        return free_active, spine_active, counts

    @torch.jit.export
    def top_down(self, values: Tensor, noise: bool) -> Tuple[Tensor, List[Tensor]]:
        """Backtrack from the root through the layers.

        Args:
            values: ``(batch, num_columns)`` upward log-values (from :meth:`values` or :meth:`propagate`).
            noise: False picks the best child of each sum (MPE); True draws it (sampling).
        Returns:
            ``active`` ``(batch, num_columns)`` 0/1 membership in each sample's induced tree, and
            the edge counts of every sum layer in evaluation order, each ``(num_nodes, max_children)``.
        """
        torch._assert(values.dim() == 2 and values.shape[1] == self.num_columns, "values must be (batch, num_columns)")
        v = values.t().contiguous()
        free = v.narrow(0, 0, self.num_free)
        spine = v.new_empty(0, v.shape[1])
        if self.has_spine:
            tail = v.narrow(0, self.num_free, self.num_spine_nodes)
            spine = torch.cat([gather_rows(free, self.spine_inputs), tail], 0)
        free_active, spine_active, counts = self._backtrack(free, spine, noise)
        return self._columns(free_active, spine_active).t(), counts

    def _assignment(self, x: Tensor, missing: Tensor, free_active: Tensor, noise: bool) -> Tensor:
        """Fill the missing entries of ``x`` from the active leaves: ``(batch, num_vars)`` float."""
        dtype = free_active.dtype
        batch = x.shape[0]
        cat = self.categorical
        chosen = cat.choose(batch, noise).to(dtype) * free_active.narrow(0, 1, cat.num_leaves)
        var = cat.var
        if self.gaussian.num_leaves > 0:
            g_active = free_active.narrow(0, self.gauss_offset, self.gaussian.num_leaves)
            chosen = torch.cat([chosen, self.gaussian.choose(batch, noise).to(dtype) * g_active], 0)
            var = torch.cat([var, self.gaussian.var])
        filled = torch.zeros([self.num_vars, batch], dtype=dtype, device=x.device).index_add_(0, var, chosen)
        xf = torch.where(missing, torch.zeros_like(x), x).to(dtype)
        return torch.where(missing, filled.t(), xf)

    @torch.jit.export
    def mpe(self, x: Tensor, missing: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """Most probable completion by max-product and backtracking.

        Args:
            x: ``(batch, num_vars)`` evidence; missing entries (mask, negative or NaN) are filled.
        Returns:
            the completed rows ``(batch, num_vars)`` (float) and log max-product value ``(batch,)``.
        """
        missing, free, spine = self._stages(x, missing, Semiring.MAX_PRODUCT, True)
        free_active, _, _ = self._backtrack(free, spine, False)
        return self._assignment(x, missing, free_active, False), self._root(free, spine)

    @torch.jit.export
    def mpe_counts(self, x: Tensor, missing: Optional[Tensor] = None) -> List[Tensor]:
        """Edge counts of the MPE trees of a batch, one ``(num_nodes, max_children)`` per sum layer."""
        _, free, spine = self._stages(x, missing, Semiring.MAX_PRODUCT, True)
        return self._backtrack(free, spine, False)[2]

    @torch.jit.export
    def discriminative_mpe_counts(self, x: Tensor, class_var: int) -> List[Tensor]:
        """MPE edge counts with the class observed minus those with the class unobserved.

        ``x`` holds labels in column ``class_var`` (other negative entries are missing). Equal
        to ``mpe_counts(x)`` minus ``mpe_counts(x with the class column at -1)``; with the
        compiled class variable the free stage is shared by both trees and backtracked once
        with signed memberships (backtracking is linear in them).
        """
        if class_var != self.class_var or not self.has_spine:
            hidden = x.clone()
            hidden[:, class_var] = -1
            return [a - b for a, b in zip(self.mpe_counts(x, None), self.mpe_counts(hidden, None))]
        missing, free, spine = self._stages(x, None, Semiring.MAX_PRODUCT, True)
        best = self.categorical.extended.index_select(0, self.spine_class_leaves).narrow(1, self.categorical.max_categories + 1, 1)
        hidden = self._spine(free, Semiring.MAX_PRODUCT, best.expand(best.shape[0], x.shape[0]), 1)
        seen_obs, counts_obs = self._spine_backtrack(spine, 1.0)
        seen_hid, counts_hid = self._spine_backtrack(hidden, -1.0)
        free_active = torch.zeros_like(free)
        add_rows_(free_active, self.spine_inputs, seen_obs + seen_hid)
        out: List[Tensor] = []
        for layer in self.free_top_down:
            free_active, c = layer.backtrack(free, free_active, False)
            if c.numel() > 0:
                out.append(c)
        out.reverse()
        return out + [a + b for a, b in zip(counts_obs, counts_hid)]

    def _spine_backtrack(self, spine: Tensor, sign: float) -> Tuple[Tensor, List[Tensor]]:
        """MPE backtrack of a spine buffer from root membership ``sign``: (input memberships, counts in order)."""
        active = torch.zeros_like(spine)
        active[-1] = sign
        counts: List[Tensor] = []
        for layer in self.spine_top_down:
            active, c = layer.backtrack(spine, active, False)
            if c.numel() > 0:
                counts.append(c)
        counts.reverse()
        return active.narrow(0, 0, self.num_spine_inputs), counts

    @torch.jit.export
    def sample(self, x: Tensor, missing: Optional[Tensor] = None) -> Tensor:
        """Ancestral sampling of the missing variables given the observed ones.

        Each sum picks a child with probability proportional to w_j S_j(evidence) and each
        active leaf draws its variable, so the rows are exact draws from P(missing | observed).
        Pass a row of -1 for an unconditional sample. Returns ``(batch, num_vars)`` float.
        """
        missing, free, spine = self._stages(x, missing, Semiring.SUM_PRODUCT, True)
        free_active, _, _ = self._backtrack(free, spine, True)
        return self._assignment(x, missing, free_active, True)

    # ----------------------------------------------------------------- weights
    def sum_layers(self) -> List[nn.Module]:
        """The sum layers in evaluation order (the order of :meth:`mpe_counts`)."""
        return [m for m in self.layers if m.kind == "sum"]

    @torch.no_grad()
    def normalize_weights(self) -> None:
        """Make every sum node's weights sum to one (log-space, padding kept at ``LOG_PAD``)."""
        for layer in self.sum_layers():
            lw = layer.masked_log_weights()
            norm = lw - torch.logsumexp(lw, dim=1, keepdim=True)
            layer.log_weights.copy_(torch.where(layer.mask, norm, torch.full_like(norm, LOG_PAD)))

    def num_edges(self) -> int:
        """Edges of the network (product edges + real sum edges)."""
        return sum(int(m.mask.sum()) if m.kind == "sum" else int(m.num_edges) for m in self.layers)
