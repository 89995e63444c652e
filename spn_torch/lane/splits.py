"""The validation split the pipeline draws from the training frames (stratified, seeded).

Every model of a run (SPN, DFN, CNN) gets the same split: it is drawn before augmentation, from
the labels (and track ids) only, so ``data.validation_split``, ``data.validation_fraction`` and
the seed fix it. Validation frames serve early stopping, hyperparameter choice, the
out-of-distribution threshold and, with ``data.calibration_fit=validation``, the calibration
temperature (the synthetic default fits it on a calibration set of held-out worlds instead,
:func:`spn_torch.lane.datasets.calibration_set`); the test split is never used for any of them.

Two kinds (``data.validation_split``):

* ``frames``: a stratified ``fraction`` of the training frames, drawn frame by frame. The
  validation frames then come from the training tracks, so validation accuracy overstates test
  accuracy (test frames come from other tracks) and a temperature fitted on it is too sharp.
* ``tracks``: whole training tracks held out, ``round(fraction * n_tracks)`` of them (at least
  one, at most all but one), the set whose label mix is closest to that of all training frames
  (stratified as far as whole tracks allow). Validation frames then differ from the training
  frames the way test frames do. Needs a source whose frames carry track ids (``synthetic``).
"""

from __future__ import annotations

import dataclasses
import itertools
from math import comb

import numpy as np

from spn_torch.lane.datasets import LaneData

SPLITS = ("frames", "tracks")
#: candidate track sets scored when all combinations would be more (random draws beyond that)
MAX_CANDIDATES = 2000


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


def _candidate_sets(n_groups: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """``(m, k)`` int sets of ``k`` group positions: all combinations, or ``MAX_CANDIDATES`` random ones."""
    if comb(n_groups, k) <= MAX_CANDIDATES:
        return np.array(list(itertools.combinations(range(n_groups), k)), dtype=np.int64).reshape(-1, k)
    return np.sort(np.argsort(rng.random((MAX_CANDIDATES, n_groups)), axis=1)[:, :k], axis=1)


def track_indices(labels: np.ndarray, tracks: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Boolean mask ``(n,)`` of the frames of the held-out tracks.

    ``round(fraction * n_tracks)`` tracks (clipped to ``[1, n_tracks - 1]``) are held out: among
    the candidate sets (all combinations, or ``MAX_CANDIDATES`` seeded random ones), the one
    with the smallest sum of the L1 gap between its label proportions and those of all frames
    and of the gap between its share of the frames and ``fraction``; ties are broken by a
    seeded random order.

    Raises:
        ValueError: naming ``data.validation_fraction`` when out of [0, 1), or
            ``data.validation_split`` when fewer than two tracks are present.
    """
    labels = np.asarray(labels, dtype=np.int64)
    tracks = np.asarray(tracks, dtype=np.int64)
    assert labels.shape == tracks.shape and labels.ndim == 1, (labels.shape, tracks.shape)
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"data.validation_fraction must be in [0, 1), got {fraction}")
    mask = np.zeros(len(labels), dtype=bool)
    if fraction == 0.0:
        return mask
    groups, group_of = np.unique(tracks, return_inverse=True)
    if len(groups) < 2:
        raise ValueError(f"data.validation_split=tracks needs at least two training tracks, got {len(groups)} "
                         "(raise data.tracks or use data.validation_split=frames)")
    k = min(max(int(round(fraction * len(groups))), 1), len(groups) - 1)
    num_classes = int(labels.max()) + 1
    counts = np.zeros((len(groups), num_classes))  # (n_groups, classes) frames per track and label
    np.add.at(counts, (group_of, labels), 1.0)
    rng = np.random.default_rng(seed)
    sets = _candidate_sets(len(groups), k, rng)  # (m, k)
    held = counts[sets].sum(axis=1)  # (m, classes)
    overall = counts.sum(axis=0) / counts.sum()
    share_gap = np.abs(held / np.maximum(held.sum(axis=1, keepdims=True), 1.0) - overall).sum(axis=1)  # (m,)
    size_gap = np.abs(held.sum(axis=1) - fraction * len(labels)) / len(labels)  # (m,)
    order = np.lexsort((rng.random(len(sets)), np.round(share_gap + size_gap, 9)))
    mask[np.isin(group_of, sets[order[0]])] = True
    return mask


def with_validation(data: LaneData, fraction: float, seed: int, split: str = "frames") -> LaneData:
    """``data`` with ``fraction`` of its training frames (``split="frames"``) or of its training
    tracks (``split="tracks"``) moved to the validation split.

    Raises:
        ValueError: naming the field: an unknown ``data.validation_split``; ``tracks`` on a source
            without track ids; a source that already has validation frames (``data.n_valid``)
            and a fraction asked for too (one or the other); an empty training split.
    """
    if split not in SPLITS:
        raise ValueError(f"data.validation_split must be one of {', '.join(SPLITS)}, got {split!r}")
    if fraction <= 0:
        return data
    if len(data.valid_labels):
        raise ValueError("data: both n_valid (a separate validation source) and validation_fraction are set; "
                         "use one (set data.validation_fraction=0 or data.n_valid=0)")
    if split == "tracks":
        if data.train_tracks is None:
            raise ValueError(f"data.validation_split=tracks: the frames of data.source={data.source} carry no track "
                             "ids; use data.validation_split=frames")
        mask = track_indices(data.train_labels, data.train_tracks, fraction, seed)
    else:
        mask = stratified_indices(data.train_labels, fraction, seed)
    if mask.all() or not mask.any():
        raise ValueError(f"data.validation_fraction={fraction} leaves no training or no validation frames "
                         f"out of {len(mask)}")
    tracks = None if data.train_tracks is None else data.train_tracks[~mask]
    return dataclasses.replace(
        data,
        train_frames=data.train_frames[~mask], train_labels=data.train_labels[~mask], train_tracks=tracks,
        valid_frames=data.train_frames[mask], valid_labels=data.train_labels[mask],
    )
