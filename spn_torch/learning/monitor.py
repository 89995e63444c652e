"""Monitoring of weight learning: TensorBoard scalars and histograms, and a terminal progress bar.

Tags written (``writer`` is a ``torch.utils.tensorboard.SummaryWriter``):
``train/ll``, ``train/cll``, ``train/acc``, ``val/ll``, ``val/cll``, ``val/acc``,
``opt/lr``, ``time/epoch_seconds`` per epoch; ``step/objective`` (mean batch objective of the
soft methods) per update; histograms ``weights/all`` and ``weights/layer_<i>`` per epoch;
``network/edges``, ``network/sum_nodes``, ``network/sum_edges``, ``network/columns`` once, and
the config as text ``config``.
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Optional

import torch
from torch import Tensor
from tqdm.auto import tqdm

from spn_torch.learning.weights import layer_weights
from spn_torch.network import CompiledSPN

EPOCH_TAGS: Dict[str, str] = {
    "train_ll": "train/ll", "train_cll": "train/cll", "train_acc": "train/acc",
    "val_ll": "val/ll", "val_cll": "val/cll", "val_acc": "val/acc",
    "lr": "opt/lr", "seconds": "time/epoch_seconds",
}


def network_size(spn: torch.nn.Module) -> Dict[str, int]:
    """Edges, sum nodes, real sum edges and buffer columns of ``spn`` (tensorized networks:
    their :meth:`size_stats`)."""
    if hasattr(spn, "size_stats"):
        st = spn.size_stats()
        return {"edges": st["edges"], "sum_nodes": st["sum_nodes"], "sum_edges": st["sum_weights"]}
    layers = spn.sum_layers()
    return {
        "edges": spn.num_edges(),
        "sum_nodes": sum(int(m.num_nodes) for m in layers),
        "sum_edges": sum(int(m.mask.sum()) for m in layers),
        "columns": int(spn.num_columns),
    }


def weight_tensors(spn: torch.nn.Module) -> List[Tensor]:
    """The sum weights of every sum layer (compiled: real edges; tensorized: every stage and the prior), flat."""
    if hasattr(spn, "size_stats"):
        params = spn.log_params()
        return [torch.exp(p.detach()).reshape(-1).float().cpu() for p in params[1:]]
    return [layer_weights(layer)[layer.mask].float().cpu() for layer in spn.sum_layers()]


def log_start(writer: Any, spn: torch.nn.Module, config: Dict[str, Any]) -> None:
    """Network size scalars (step 0) and the config as text."""
    if writer is None:
        return
    for k, v in network_size(spn).items():
        writer.add_scalar(f"network/{k}", v, 0)
    writer.add_text("config", "  \n".join(f"{k}: {v}" for k, v in config.items()), 0)


def log_epoch(writer: Any, spn: torch.nn.Module, record: Dict[str, float]) -> None:
    """Per-epoch scalars (NaN validation values are skipped) and sum-weight histograms."""
    if writer is None:
        return
    epoch = int(record["epoch"])
    for key, tag in EPOCH_TAGS.items():
        v = record.get(key)
        if v is not None and not math.isnan(float(v)):
            writer.add_scalar(tag, float(v), epoch)
    ws = weight_tensors(spn)
    for i, w in enumerate(ws):
        writer.add_histogram(f"weights/layer_{i}", w, epoch)
    if ws:
        writer.add_histogram("weights/all", torch.cat(ws), epoch)
    writer.flush()


def log_step(writer: Any, step: int, objective: Optional[float], rows: int) -> None:
    """``step/objective``: the batch objective per row (when the method provides one)."""
    if writer is not None and objective is not None and rows > 0:
        writer.add_scalar("step/objective", objective / rows, step)


class ProgressBar:
    """tqdm bar over epochs showing train LL / CLL / accuracy (a no-op when ``enabled`` is False)."""

    def __init__(self, total: int, method: str, enabled: bool) -> None:
        self.bar = tqdm(total=total, desc=f"weights[{method}]", unit="epoch", leave=False) if enabled else None

    def update(self, record: Dict[str, float]) -> None:
        if self.bar is None:
            return
        post = {"ll": f"{record['train_ll']:.4g}", "cll": f"{record['train_cll']:.4g}", "acc": f"{record['train_acc']:.3f}"}
        if not math.isnan(record["val_acc"]):
            post["val_acc"] = f"{record['val_acc']:.3f}"
        self.bar.set_postfix(post)
        self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
