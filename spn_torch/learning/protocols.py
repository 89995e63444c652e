"""The two typed roles of weight learning: what is trained (:class:`TrainableModel`) and what
updates it (:class:`WeightLearner`).

:func:`spn_torch.learning.train_weights` runs one loop over these protocols for every network
family: the compiled node-graph SPN (:class:`~spn_torch.learning.model.FullModel`,
:class:`~spn_torch.learning.model.ReducedModel`) and the tensorized SPN
(:class:`~spn_torch.learning.tensorized.TensorizedModel`). A model makes the learner of a
method; the loop never asks which kind of learner it holds.
"""

from __future__ import annotations

from typing import Any, Dict, Iterator, Optional, Protocol

import torch

from spn_torch.learning.config import WeightLearningConfig


class WeightLearner(Protocol):
    """Updates a model's parameters from mini-batches."""

    def step(self, batch: Any) -> Optional[float]:
        """One update from a batch of the model's data; returns the batch objective (summed over
        rows) when it comes for free, else None."""
        ...

    def end_epoch(self) -> None:
        """Called after the last batch of every epoch (the M-step of EM; a no-op for gradient methods)."""
        ...

    def close(self) -> None:
        """Restore whatever the learner changed on the network for training (flags)."""
        ...


class TrainableModel(Protocol):
    """A network and its objectives on prepared data.

    Attributes:
        net: the ``torch.nn.Module`` whose parameters are learned (snapshots and restores of
            early stopping read ``net.named_parameters()``).
        device: where the data batches go.
    """

    net: torch.nn.Module
    device: torch.device

    def prepare(self, rows: Any) -> Any:
        """Turn ``(n, num_vars)`` rows (or a DataLoader of them) into the model's data set."""
        ...

    def batches(self, data: Any, batch_size: int, gen: torch.Generator) -> Iterator[Any]:
        """Shuffled mini-batches of a prepared data set."""
        ...

    def evaluate(self, data: Any) -> Dict[str, float]:
        """``{"ll", "cll", "acc", "n"}`` on a prepared data set (no gradient)."""
        ...

    def make_learner(self, config: WeightLearningConfig) -> WeightLearner:
        """The learner of ``config.method`` for this model (never called for method "s")."""
        ...

    def finish(self) -> None:
        """Put the learned parameters into the caller's network."""
        ...
