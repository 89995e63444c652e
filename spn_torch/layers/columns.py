"""Row gathers and scatters on a node-major value buffer ``(num_columns, batch)``.

A compiled network keeps the log-values of node ``c`` for the whole batch in row ``c`` (the
batch is the contiguous inner dimension), so a layer reads its children with one
``index_select`` of whole rows. With a batch of one the rows are single numbers; torch's 1-D
gather is several times faster than its 2-D row copy there, so both helpers flatten first.
"""

from __future__ import annotations

from torch import Tensor


def gather_rows(values: Tensor, index: Tensor) -> Tensor:
    """``values[index]`` for a contiguous ``(num_columns, batch)`` buffer: ``(len(index), batch)``."""
    if values.shape[1] == 1:
        return values.view(-1).index_select(0, index).view(-1, 1)
    return values.index_select(0, index)


def gather_blocks(values: Tensor, index: Tensor, width: int, nodes: int) -> Tensor:
    """``values[index]`` viewed as ``(width, nodes, batch)`` (``index`` is width-major)."""
    if values.shape[1] == 1:
        return values.view(-1).index_select(0, index).view(width, nodes, 1)
    return values.index_select(0, index).view(width, nodes, values.shape[1])


def add_rows_(target: Tensor, index: Tensor, source: Tensor) -> Tensor:
    """``target[index[i]] += source[i]`` in place for ``(num_columns, batch)`` / ``(len(index), batch)``."""
    if target.shape[1] == 1:
        target.view(-1).index_add_(0, index, source.reshape(-1))
        return target
    return target.index_add_(0, index, source)
