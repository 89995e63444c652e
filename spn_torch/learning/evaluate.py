"""Batched, gradient-free evaluation: log-likelihood, conditional log-likelihood and accuracy."""

from __future__ import annotations

from typing import Iterable, Union

import torch
from torch import Tensor

from spn_torch.network import CompiledSPN


def log_partition(spn: CompiledSPN, like: Tensor) -> Tensor:
    """log Z = log S(all variables missing), a scalar: 0 when all sum weights are normalized."""
    row = torch.full((1, spn.num_vars), -1, dtype=like.dtype, device=like.device)
    return spn(row)[0]


def labels_of(x: Tensor, class_var: int, num_classes: int) -> Tensor:
    """``(batch,)`` int64 labels from column ``class_var``; raises when one is outside 0..num_classes-1."""
    y = x[:, class_var].long()
    bad = (y < 0) | (y >= num_classes)
    if bool(bad.any()):
        row = int(bad.nonzero()[0, 0])
        raise ValueError(
            f"column class_var={class_var} holds label {int(y[row])} in row {row}; "
            f"labels must be in 0..{num_classes - 1}"
        )
    return y


def _batches(x: Union[Tensor, Iterable], batch_size: int) -> Iterable[Tensor]:
    if isinstance(x, Tensor):
        for start in range(0, x.shape[0], batch_size):
            yield x[start : start + batch_size]
    else:
        for item in x:
            yield item[0] if isinstance(item, (tuple, list)) else item


@torch.no_grad()
def evaluate(
    spn: CompiledSPN, x: Union[Tensor, Iterable], class_var: int, num_classes: int, batch_size: int = 256
) -> dict[str, float]:
    """Mean log-likelihood, mean conditional log-likelihood and accuracy of labelled rows.

    Args:
        x: ``(n, num_vars)`` rows with the label in column ``class_var`` (or a DataLoader of them).
        batch_size: rows per pass (the class posterior pass holds ``batch_size * num_classes`` rows).
    Returns:
        ``{"ll": mean log P(x, y), "cll": mean log P(y | x), "acc": fraction argmax_c P(c | x) == y,
        "n": rows}``. The LL is normalized by the partition function, so it is a true
        log-likelihood even when the weights are not normalized. One class-joint pass per
        batch gives all three (log P(x, y) is the joint at the row's own label).
    """
    ll = cll = 0.0
    correct = n = 0
    log_z = None
    device = next(spn.buffers()).device
    for xb in _batches(x, batch_size):
        xb = xb.to(device)
        if log_z is None:
            log_z = log_partition(spn, xb)
        y = labels_of(xb, class_var, num_classes)
        joint = spn.class_log_joint(xb, class_var, num_classes)  # (batch, classes): log S(x, y)
        picked = joint.gather(1, y.unsqueeze(1)).squeeze(1)  # log S(x, y) of the row's own label
        ll += float((picked - log_z).sum())
        cll += float((picked - torch.logsumexp(joint, dim=1)).sum())
        correct += int((joint.argmax(dim=1) == y).sum())
        n += int(xb.shape[0])
    if n == 0:
        raise ValueError("evaluate got no rows")
    return {"ll": ll / n, "cll": cll / n, "acc": correct / n, "n": n}
