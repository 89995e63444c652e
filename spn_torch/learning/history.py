"""Per-epoch record of a weight-learning run."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional


@dataclass
class History:
    """Per-epoch lists, all of one length; entry 0 is the state before training (epoch 0).

    Attributes:
        epoch: epoch numbers 0, 1, 2, ...
        train_ll / train_cll / train_acc: mean log P(x, y), mean log P(y | x) and accuracy on the
            training rows after the epoch.
        val_ll / val_cll / val_acc: the same on the validation rows (NaN when there are none).
        seconds: wall time of the epoch's updates (evaluation excluded; 0 for epoch 0).
        lr: learning rate used in the epoch.
        rows: training rows the epoch's updates used (0 for epoch 0; fewer than an epoch's share
            when the time budget ended it early).
        stopped: why training ended ("epochs", "converged", "early_stopping", "time_budget",
            "no_optimization").
        best_epoch: epoch whose weights the network holds at the end.
        setup_seconds: one-time preparation before epoch 1 (block values of the fast path).
    """

    epoch: List[int] = field(default_factory=list)
    train_ll: List[float] = field(default_factory=list)
    train_cll: List[float] = field(default_factory=list)
    train_acc: List[float] = field(default_factory=list)
    val_ll: List[float] = field(default_factory=list)
    val_cll: List[float] = field(default_factory=list)
    val_acc: List[float] = field(default_factory=list)
    seconds: List[float] = field(default_factory=list)
    lr: List[float] = field(default_factory=list)
    rows: List[int] = field(default_factory=list)
    stopped: str = "epochs"
    best_epoch: int = 0
    setup_seconds: float = 0.0

    def append(self, epoch: int, train: Dict[str, float], val: Optional[Dict[str, float]], seconds: float, lr: float,
               rows: int = 0) -> Dict[str, float]:
        """Add one epoch from :func:`~spn_torch.learning.evaluate.evaluate` results; returns the flat record."""
        nan = math.nan
        rec = {
            "epoch": epoch, "train_ll": train["ll"], "train_cll": train["cll"], "train_acc": train["acc"],
            "val_ll": val["ll"] if val else nan, "val_cll": val["cll"] if val else nan,
            "val_acc": val["acc"] if val else nan, "seconds": seconds, "lr": lr, "rows": int(rows),
        }
        for k, v in rec.items():
            getattr(self, k).append(v)
        return rec

    def __len__(self) -> int:
        return len(self.epoch)

    def to_dict(self) -> Dict[str, Any]:
        """Plain lists and values, ready for JSON / YAML."""
        out: Dict[str, Any] = {k: list(getattr(self, k)) for k in (
            "epoch", "train_ll", "train_cll", "train_acc", "val_ll", "val_cll", "val_acc", "seconds", "lr", "rows")}
        out["stopped"] = self.stopped
        out["best_epoch"] = self.best_epoch
        out["setup_seconds"] = self.setup_seconds
        return out
