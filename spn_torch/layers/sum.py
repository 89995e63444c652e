"""A layer of sum nodes: gather the children, add log-weights, reduce with the semiring's sum.

Children are gathered width-major, ``(max_children, num_nodes, batch)``, so the reduction runs
over the outermost dimension (element-wise across child slots, which torch vectorizes well).
Padding slots read any column and carry the log-weight ``LOG_PAD``, so they never win a max and
get a zero gradient; ``log_weights`` stores ``LOG_PAD`` there and learners only write real
edges (``mask``).
"""

from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor, nn

from spn_torch.layers.columns import gather_blocks
from spn_torch.logspace import LOG_PAD
from spn_torch.semiring import Semiring, semiring_sum


class SumLayer(nn.Module):
    """``num_nodes`` sum nodes with at most ``max_children`` children each (padded).

    Args:
        child: ``(num_nodes, max_children)`` buffer row of each child slot (padding: any row).
        mask: ``(num_nodes, max_children)`` bool, True for real edges, False for padding.
        log_weights: ``(num_nodes, max_children)`` log of the (unnormalized) weights; padding
            entries are set to ``LOG_PAD``.
        offset: first buffer row of this layer's outputs.
    """

    def __init__(self, child: Tensor, mask: Tensor, log_weights: Tensor, offset: int) -> None:
        super().__init__()
        assert child.dim() == 2 and child.shape == mask.shape == log_weights.shape, (
            f"child {tuple(child.shape)}, mask {tuple(mask.shape)}, log_weights "
            f"{tuple(log_weights.shape)} must be one (num_nodes, max_children) shape"
        )
        assert bool(mask.any(dim=1).all()), "every sum node needs at least one child"
        assert int(child.max()) < offset, "a sum child must come before the layer"
        self.kind: str = "sum"
        self.num_nodes: int = int(child.shape[0])
        self.max_children: int = int(child.shape[1])
        self.offset: int = int(offset)
        self.log_pad: float = LOG_PAD
        self.register_buffer("child", child.long())
        self.register_buffer("flat_child", child.t().reshape(-1).long())  # width-major
        self.register_buffer("mask", mask.bool())
        self.log_weights = nn.Parameter(log_weights.masked_fill(~mask.bool(), LOG_PAD))

    def masked_log_weights(self) -> Tensor:
        """``(num_nodes, max_children)`` log-weights with padding at ``LOG_PAD``."""
        return self.log_weights.masked_fill(~self.mask, self.log_pad)

    def scores(self, values: Tensor) -> Tensor:
        """``(max_children, num_nodes, batch)``: log w_nj + log S_j per child slot."""
        gathered = gather_blocks(values, self.flat_child, self.max_children, self.num_nodes)
        return gathered.add_(self.log_weights.t().unsqueeze(2))  # the gather is a fresh tensor

    def forward(self, values: Tensor, semiring: Semiring) -> Tensor:
        """``(num_columns, batch) -> (num_nodes, batch)``: log sum_j w_nj S_j (or max_j)."""
        return semiring_sum(self.scores(values), 0, semiring)

    def write(self, buf: Tensor, semiring: Semiring) -> None:
        """Compute the layer from ``buf`` and store it in ``buf[offset : offset + num_nodes]``."""
        buf.narrow(0, self.offset, self.num_nodes).copy_(self.forward(buf, semiring))

    def choices(self, values: Tensor, noise: bool) -> Tensor:
        """Chosen child slot per node, ``(num_nodes, batch)`` int64.

        ``values`` from a max pass gives the MPE choice; from a sum pass with ``noise`` the
        Gumbel-max draw from P(child | evidence) proportional to w_nj S_j(evidence).
        """
        s = self.scores(values)
        if noise:
            u = torch.rand_like(s).clamp_(1e-12, 1.0 - 1e-7)
            s.sub_(torch.log(-torch.log(u)))
        # running first-maximum over the child slots: element-wise on (nodes, batch), no
        # (children, nodes, batch) temporaries (torch's argmax over the outer dimension is slow)
        best = s[0].clone()
        slot = torch.zeros(best.shape, dtype=torch.int32, device=best.device)
        for j in range(1, self.max_children):
            better = s[j] > best
            best = torch.maximum(best, s[j])
            slot.masked_fill_(better, j)
        return slot.long()

    def backtrack(self, values: Tensor, active: Tensor, noise: bool) -> Tuple[Tensor, Tensor]:
        """Top-down pass: the chosen child of every active sum node becomes active.

        Args:
            values: ``(num_columns, batch)`` upward log-values (a max pass for MPE, a sum pass
                with ``noise`` for sampling).
            active: ``(num_columns, batch)`` 0/1 membership in the induced trees so far; the
                rows of this layer are final because all parents come later.
        Returns:
            ``active`` updated in place, and the edge counts ``(num_nodes, max_children)``:
            how many trees of the batch chose each edge.
        """
        slot = self.choices(values, noise)  # (n, batch)
        node = torch.arange(self.num_nodes, device=slot.device).unsqueeze(1)
        flat_slot = (slot * self.num_nodes + node).reshape(-1)
        chosen = self.flat_child.index_select(0, flat_slot).view(slot.shape)
        mine = active.narrow(0, self.offset, self.num_nodes).clone()  # scatter_add_ refuses an aliased source
        counts = torch.zeros(self.max_children * self.num_nodes, dtype=active.dtype, device=active.device)
        counts = counts.index_add(0, flat_slot, mine.reshape(-1)).view(self.max_children, self.num_nodes)
        active.scatter_add_(0, chosen, mine)
        return active, counts.t().contiguous()
