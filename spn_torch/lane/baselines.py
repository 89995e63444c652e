"""The neural baselines of Moraes & Salvatore: a DFN and a CNN over the preprocessed frame.

DFN: one hidden layer of 722 ReLU units. CNN: conv 32 5x5 + max-pool 2, conv 64 5x5 +
max-pool 2, dense 722, dense 3. Both read ``(batch, 1, 45, 80)`` levels scaled to [0, 1] and
return logits ``(batch, 3)``; :func:`train_net` fits them with Adam on cross-entropy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from tqdm import tqdm

from deploy.spec import NUM_PIXELS


class DFN(nn.Module):
    """Dense feed-forward network: 3600 -> 722 ReLU -> 3."""

    def __init__(self, hidden: int = 722) -> None:
        super().__init__()
        self.hidden = nn.Linear(NUM_PIXELS, hidden)
        self.out = nn.Linear(hidden, 3)

    def forward(self, x: Tensor) -> Tensor:
        """``(batch, 1, 45, 80) -> (batch, 3)`` logits."""
        return self.out(torch.relu(self.hidden(x.flatten(1))))


class CNN(nn.Module):
    """conv(32, 5x5) + pool 2, conv(64, 5x5) + pool 2, dense 722, dense 3 (ReLU between)."""

    def __init__(self, hidden: int = 722) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(1, 32, 5, padding=2)
        self.conv2 = nn.Conv2d(32, 64, 5, padding=2)
        self.pool = nn.MaxPool2d(2)
        self.dense = nn.Linear(64 * 11 * 20, hidden)
        self.out = nn.Linear(hidden, 3)

    def forward(self, x: Tensor) -> Tensor:
        """``(batch, 1, 45, 80) -> (batch, 3)`` logits."""
        h = self.pool(torch.relu(self.conv1(x)))
        h = self.pool(torch.relu(self.conv2(h)))
        return self.out(torch.relu(self.dense(h.flatten(1))))


NETS = {"dfn": DFN, "cnn": CNN}


@dataclass(frozen=True)
class NetTrainConfig:
    """Options of :func:`train_net`; ``patience`` > 0 stops after that many epochs without a lower
    validation loss and restores the best epoch's weights (needs validation data)."""

    epochs: int = 30
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 0.0
    seed: int = 0
    patience: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0 or self.weight_decay < 0 or self.patience < 0:
            raise ValueError(f"invalid network training options: {self}")


@torch.no_grad()
def _val_loss(net: nn.Module, x: Tensor, y: Tensor, batch: int = 500) -> tuple[float, float]:
    net.eval()
    loss, correct = 0.0, 0
    for i in range(0, len(x), batch):
        logits = net(x[i : i + batch])
        loss += float(nn.functional.cross_entropy(logits, y[i : i + batch], reduction="sum"))
        correct += int((logits.argmax(1) == y[i : i + batch]).sum())
    net.train()
    return loss / max(len(x), 1), correct / max(len(x), 1)


def train_net(net: nn.Module, x: Tensor, y: Tensor, config: NetTrainConfig, progress: bool = False,
              x_val: Tensor | None = None, y_val: Tensor | None = None) -> dict:
    """Fit ``net`` on inputs ``x`` ``(n, 1, 45, 80)`` and labels ``y`` ``(n,)``; returns a history dict.

    With validation inputs/labels the history also holds ``val_loss`` / ``val_acc`` per epoch,
    and ``patience`` enables early stopping on the validation loss.
    """
    gen = torch.Generator().manual_seed(config.seed)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    history: dict = {"epoch": [], "loss": [], "train_acc": [], "val_loss": [], "val_acc": [], "seconds": [],
                     "best_epoch": None, "stopped": "epochs"}
    has_val = x_val is not None and y_val is not None and len(x_val) > 0
    best, best_state, bad = float("inf"), None, 0
    start = time.perf_counter()
    bar = tqdm(range(config.epochs), desc="net", disable=not progress)
    for epoch in bar:
        net.train()
        order = torch.randperm(len(x), generator=gen)
        total, correct = 0.0, 0
        for b in range(0, len(x), config.batch_size):
            idx = order[b : b + config.batch_size]
            logits = net(x[idx])
            loss = nn.functional.cross_entropy(logits, y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
            correct += int((logits.argmax(1) == y[idx]).sum())
        history["epoch"].append(epoch)
        history["loss"].append(total / len(x))
        history["train_acc"].append(correct / len(x))
        history["seconds"].append(time.perf_counter() - start)
        post = {"loss": f"{total / len(x):.3f}", "acc": f"{correct / len(x):.3f}"}
        if has_val:
            vl, va = _val_loss(net, x_val, y_val)
            history["val_loss"].append(vl)
            history["val_acc"].append(va)
            post["val_acc"] = f"{va:.3f}"
            if vl < best:
                best, bad, history["best_epoch"] = vl, 0, epoch
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            elif config.patience > 0:
                bad += 1
                if bad >= config.patience:
                    history["stopped"] = "early_stopping"
                    break
        bar.set_postfix(post)
    if best_state is not None and config.patience > 0:
        net.load_state_dict(best_state)
    net.eval()
    return history
