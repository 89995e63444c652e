"""The validation split the pipeline draws from the training frames (stratified, seeded).

Every model of a run (SPN, DFN, CNN) gets the same split: it is drawn before augmentation, from
the labels only, so ``data.validation_fraction`` and the seed fix it. Validation frames serve
early stopping, the calibration temperature, hyperparameter choice and the out-of-distribution
threshold; the test split is never used for any of them.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from spn_torch.lane.datasets import LaneData


def stratified_indices(labels: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Boolean mask ``(n,)`` of the validation rows: ``round(fraction * n_c)`` of each class ``c``
    (at least one when the class has two or more rows), drawn with ``seed``."""
    labels = np.asarray(labels, dtype=np.int64)
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"data.validation_fraction must be in [0, 1), got {fraction}")
    mask = np.zeros(len(labels), dtype=bool)
    if fraction == 0.0:
        return mask
    rng = np.random.default_rng(seed)
    for c in np.unique(labels):
        idx = np.flatnonzero(labels == c)
        rng.shuffle(idx)
        k = int(round(fraction * len(idx)))
        if len(idx) >= 2:
            k = min(max(k, 1), len(idx) - 1)
        else:
            k = 0
        mask[idx[:k]] = True
    return mask


def with_validation(data: LaneData, fraction: float, seed: int) -> LaneData:
    """``data`` with ``fraction`` of its training frames moved to the validation split.

    Raises:
        ValueError: when the source already has validation frames (``data.n_valid``) and a
            fraction is asked for too (one or the other), or the training split would be empty.
    """
    if fraction <= 0:
        return data
    if len(data.valid_labels):
        raise ValueError("data: both n_valid (a separate validation source) and validation_fraction are set; "
                         "use one (set data.validation_fraction=0 or data.n_valid=0)")
    mask = stratified_indices(data.train_labels, fraction, seed)
    if mask.all() or not mask.any():
        raise ValueError(f"data.validation_fraction={fraction} leaves no training or no validation frames "
                         f"out of {len(mask)}")
    return dataclasses.replace(
        data,
        train_frames=data.train_frames[~mask], train_labels=data.train_labels[~mask],
        valid_frames=data.train_frames[mask], valid_labels=data.train_labels[mask],
    )
