"""All categorical (and indicator) leaves of a network, looked up with one flat gather.

Leaf ``l`` models variable ``var[l]`` with log-probabilities ``log_probs[l, :]`` (padded with
``LOG_ZERO`` past its own category count); an indicator is a one-hot table. ``log_probs``
``(num_leaves, max_categories)`` is the parameter learners see and update.

Evaluation reads a derived ``extended`` table ``(num_leaves, K + 2)``: the ``K`` values, then
the log-value of a missing variable under sum-product (0) and under max-product (the leaf's
best log-probability). The network turns its input into *codes* (the value, or ``K`` /
``K + 1`` where missing), so missing values and the semiring cost nothing at the leaves.
Products whose children are all categorical leaves can also be read straight from the codes
by the owned :class:`~spn_torch.layers.leaf_blocks.LeafBlocks` tables (``blocks``, one per
width class).

Leaf order (chosen by the compiler): leaves that fast passes must write (``num_needed``: they
have a parent other than a fused block) come first, the class variable's leaves last among
them (``num_needed_nonclass`` excludes them); leaves read only by fused blocks follow.

The derived tables are caches of ``log_probs``, rebuilt by :meth:`refresh`: on construction,
before scripting (``__prepare_scriptable__``) and, in eager mode, whenever ``log_probs`` was
modified in place since the last build. After editing the leaves of an already scripted
module call its ``refresh()``. When ``log_probs`` requires grad the layer reads it directly.
"""

from __future__ import annotations

from typing import List, Optional

import numpy as np
import torch
from torch import Tensor, nn

from spn_torch.layers.leaf_blocks import LeafBlocks, RowBlocks, width_classes
from spn_torch.semiring import Semiring, missing_fill

WIDE: int = 4  # blocks sharing a scope from which LeafBlocks' group tables pay off


class CategoricalLeafLayer(nn.Module):
    """``num_leaves`` categorical leaves over at most ``max_categories`` values each.

    Args:
        var: ``(num_leaves,)`` variable index of each leaf.
        log_probs: ``(num_leaves, max_categories)`` log-probability table.
        num_needed: leaves written by fast passes (default: all).
        num_class: how many of those (the last ones) are class-variable leaves.
        block_leaves: leaves of each fused block (see :class:`LeafBlocks`), or None.
        block_rows: buffer row of each fused block.
    """

    def __init__(self, var: Tensor, log_probs: Tensor, num_needed: int = -1, num_class: int = 0,
                 block_leaves: Optional[List[List[int]]] = None, block_rows: Optional[List[int]] = None) -> None:
        super().__init__()
        assert var.dim() == 1 and log_probs.dim() == 2 and log_probs.shape[0] == var.shape[0], (
            f"var {tuple(var.shape)} and log_probs {tuple(log_probs.shape)} disagree"
        )
        self.kind: str = "categorical"
        self.num_leaves: int = int(var.shape[0])
        self.max_categories: int = int(log_probs.shape[1])
        self.num_needed: int = self.num_leaves if num_needed < 0 else int(num_needed)
        self.num_needed_nonclass: int = self.num_needed - int(num_class)
        self.register_buffer("var", var.long())
        self.register_buffer("leaf_base", torch.arange(self.num_leaves, dtype=torch.long) * (self.max_categories + 2))
        self.log_probs = nn.Parameter(log_probs.clone(), requires_grad=False)
        self.register_buffer("extended", torch.zeros(self.num_leaves, self.max_categories + 2, dtype=log_probs.dtype))
        self.has_blocks: bool = bool(block_leaves)
        block_leaves = block_leaves or []
        rows = np.asarray(block_rows if block_rows is not None else range(len(block_leaves)), dtype=np.int64)
        self.num_blocks: int = len(block_leaves)
        self.block_first: int = int(rows.min()) if len(rows) else 0
        self.blocks_contiguous: bool = bool(len(rows)) and bool((np.sort(rows) == self.block_first + np.arange(len(rows))).all())
        # wide groups (many blocks per scope): one table row per (scope variable, value) and group;
        # narrow ones: one row per variable, then fixed bags (see leaf_blocks)
        self.blocks = nn.ModuleList([
            (LeafBlocks if max(len(g) for g in groups) >= WIDE else RowBlocks)(
                groups, block_leaves, rows, var.numpy(), self.max_categories, log_probs.dtype)
            for groups in width_classes(block_leaves, var.numpy())
        ])
        self._table_version: int = -1
        self.refresh()

    @torch.jit.export
    def refresh(self) -> None:
        """Rebuild the derived tables from ``log_probs`` (see the module docstring)."""
        with torch.no_grad():
            lp = self.log_probs.detach()
            self.extended.copy_(torch.cat([lp, torch.zeros_like(lp[:, :1]), lp.amax(dim=1, keepdim=True)], 1))
            for blocks in self.blocks:
                blocks.refresh(self.extended)
        if not torch.jit.is_scripting():
            self._table_version = self._current_version()

    @torch.jit.unused
    def _current_version(self) -> int:
        return int(self.log_probs._version)

    @torch.jit.unused
    def refresh_if_stale(self) -> None:
        """Eager mode: rebuild the tables when ``log_probs`` changed in place or changed dtype."""
        if torch.compiler.is_compiling():
            return
        if self._table_version != self._current_version() or self.extended.dtype != self.log_probs.dtype:
            self.refresh()

    def __prepare_scriptable__(self) -> "CategoricalLeafLayer":
        self.refresh()
        return self

    def write_blocks(self, buf: Tensor, codes: Tensor) -> None:
        """Write every fused block's value into its row of ``buf`` from codes ``(batch, num_vars)``.

        A single frame first sets all block rows to 0 with one fill (they are one contiguous
        range), so tables that add into their rows need not clear them one by one.
        """
        zeroed = codes.shape[0] == 1 and buf.shape[1] == 1 and self.blocks_contiguous
        if zeroed:
            buf.narrow(0, self.block_first, self.num_blocks).zero_()
        for blocks in self.blocks:
            blocks.write(buf, codes, zeroed)

    def write(self, buf: Tensor, offset: int, codes_t: Tensor, count: int, semiring: Semiring) -> None:
        """Write the log-values of the first ``count`` leaves into ``buf[offset : offset + count]``.

        Args:
            buf: node-major ``(num_columns, batch)`` buffer.
            codes_t: ``(num_vars, batch)`` codes (node-major): the value, or ``K`` / ``K + 1``
                where the variable is missing under sum- / max-product.
        """
        if count == 0:
            return
        var = self.var.narrow(0, 0, count)
        if codes_t.shape[1] == 1:
            codes = codes_t.view(-1).index_select(0, var).unsqueeze(1)
        else:
            codes = codes_t.index_select(0, var)
        region = buf.narrow(0, offset, count)
        if self.log_probs.requires_grad and torch.is_grad_enabled():
            region.copy_(self._differentiable(codes, semiring))
            return
        idx = codes + self.leaf_base.narrow(0, 0, count).unsqueeze(1)
        torch.index_select(self.extended.view(-1), 0, idx.view(-1), out=region.view(-1))

    def _differentiable(self, codes: Tensor, semiring: Semiring) -> Tensor:
        """``(count, batch)`` leaf values read from ``log_probs`` itself, so autograd reaches it."""
        k = self.max_categories
        count = codes.shape[0]
        observed = codes < k
        idx = torch.arange(count, device=codes.device).unsqueeze(1) * k + torch.where(observed, codes, torch.zeros_like(codes))
        vals = self.log_probs.view(-1).index_select(0, idx.view(-1)).view(idx.shape)
        fill = missing_fill(self.log_probs.narrow(0, 0, count), semiring).unsqueeze(1)
        return torch.where(observed, vals, fill.expand_as(vals))

    def class_values(self, leaves: Tensor, num_classes: int) -> Tensor:
        """``(len(leaves), num_classes)`` log-probabilities of ``leaves`` at every class value."""
        torch._assert(num_classes <= self.max_categories, "more classes than the class leaves' categories")
        return self.log_probs.index_select(0, leaves).narrow(1, 0, num_classes)

    def choose(self, batch: int, noise: bool) -> Tensor:
        """Value of every leaf's variable in an MPE (mode) or a sample (``noise``): ``(num_leaves, batch)``."""
        scores = self.log_probs.detach().unsqueeze(1).expand(self.num_leaves, batch, self.max_categories)
        if noise:
            u = torch.rand_like(scores).clamp_(1e-12, 1.0 - 1e-7)
            scores = scores - torch.log(-torch.log(u))
        return scores.argmax(dim=2)
