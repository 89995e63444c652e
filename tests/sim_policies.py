"""TorchScript test policies for the simulator tests, saved with metadata the robot's loader accepts."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import Tensor, nn

from deploy.spec import ACTIONS, INPUT_SHAPE, SCHEMA


def meta(model: str, **extra) -> str:
    """Policy metadata the robot's loader accepts (deploy.spec.check_metadata)."""
    return json.dumps({"schema": SCHEMA, "actions": list(ACTIONS), "input_shape": list(INPUT_SHAPE), "model": model,
                       **extra})


class Constant(nn.Module):
    """Always the same probabilities (e.g. always UP)."""

    def __init__(self, probs: list[float]) -> None:
        super().__init__()
        self.register_buffer("probs", torch.tensor([probs], dtype=torch.float32))
        self.metadata: str = meta("constant")

    def forward(self, frames: Tensor) -> Tensor:
        return self.probs.expand(frames.shape[0], self.probs.shape[1])


class Brightness(nn.Module):
    """Steers toward the darker image half (depends on the frame, so on the rendering seed)."""

    def __init__(self) -> None:
        super().__init__()
        self.metadata: str = meta("brightness")

    def forward(self, frames: Tensor) -> Tensor:
        g = frames.to(torch.float32).mean(dim=3)[:, 25:, :]
        left, right = g[:, :, :40].mean(dim=(1, 2)), g[:, :, 40:].mean(dim=(1, 2))
        return torch.softmax(torch.stack([torch.zeros_like(left), (right - left) / 5, (left - right) / 5], 1), dim=1)


class Raises(nn.Module):
    """Answers UP, then raises from the ``after``-th call on."""

    def __init__(self, after: int) -> None:
        super().__init__()
        self.after = after
        self.calls = 0
        self.metadata: str = meta("raises")

    def forward(self, frames: Tensor) -> Tensor:
        self.calls += 1
        if self.calls >= self.after:
            raise RuntimeError("sensor exploded")
        return torch.tensor([[1.0, 0.0, 0.0]]).expand(frames.shape[0], 3)


class WrongShape(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.metadata: str = meta("wrong_shape")

    def forward(self, frames: Tensor) -> Tensor:
        return torch.ones(frames.shape[0], 2)


class WithEvidence(nn.Module):
    """``probs`` always, and an SPN policy's ``probs_and_evidence`` with log P(frame) = ``log_px``."""

    def __init__(self, probs: list[float], log_px: float, ood_threshold: float) -> None:
        super().__init__()
        self.register_buffer("probs", torch.tensor([probs], dtype=torch.float32))
        self.log_px = log_px
        self.metadata: str = meta("evidence", ood_threshold=ood_threshold)

    def forward(self, frames: Tensor) -> Tensor:
        return self.probs.expand(frames.shape[0], 3)

    @torch.jit.export
    def probs_and_evidence(self, frames: Tensor) -> tuple[Tensor, Tensor]:
        n = frames.shape[0]
        return self.probs.expand(n, 3), torch.full((n,), self.log_px)


def save(module: nn.Module, path: Path) -> str:
    scripted = torch.jit.script(module.eval())
    torch.jit.save(scripted, str(path), _extra_files={"metadata.json": module.metadata})
    return str(path)
