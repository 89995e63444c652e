"""The validation split by track (data.validation_split=tracks) and its errors."""

import numpy as np
import pytest

from spn_torch.lane.datasets import EMPTY_FRAMES, EMPTY_LABELS, LaneData, load_lane_data
from spn_torch.lane.pipeline import ConfigError, check_config
from spn_torch.lane.splits import track_indices, with_validation


def _data(labels, tracks, source="synthetic"):
    frames = np.arange(len(labels), dtype=np.uint8)[:, None, None, None] * np.ones((1, 45, 80, 3), np.uint8)
    return LaneData(source, frames, np.asarray(labels), EMPTY_FRAMES, EMPTY_LABELS,
                    train_tracks=None if tracks is None else np.asarray(tracks))


def test_track_split_holds_out_whole_tracks_and_matches_the_label_mix():
    rng = np.random.default_rng(0)
    tracks = np.repeat(np.arange(10), 30)
    # tracks 0-4 are almost all UP, 5-9 balanced: a set of balanced-looking tracks is the stratified choice
    labels = np.where(tracks < 5, rng.choice(3, 300, p=[0.9, 0.05, 0.05]), rng.integers(0, 3, 300))
    mask = track_indices(labels, tracks, 0.2, seed=1)
    held = np.unique(tracks[mask])
    assert len(held) == 2  # round(0.2 * 10) tracks
    assert not np.isin(tracks[~mask], held).any()  # disjoint from the training tracks
    assert mask.sum() == 60
    overall = np.bincount(labels, minlength=3) / len(labels)
    chosen_gap = np.abs(np.bincount(labels[mask], minlength=3) / mask.sum() - overall).sum()
    for a in range(10):  # no other pair of tracks has a closer label mix
        for b in range(a + 1, 10):
            other = np.isin(tracks, [a, b])
            gap = np.abs(np.bincount(labels[other], minlength=3) / other.sum() - overall).sum()
            assert chosen_gap <= gap + 1e-9
    assert np.array_equal(mask, track_indices(labels, tracks, 0.2, seed=1))  # deterministic for the seed


def test_track_split_of_the_synthetic_source_is_disjoint_from_training():
    cfg = {"source": "synthetic", "n_train": 60, "n_test": 6, "tracks": 5, "seed": 3}
    data = load_lane_data(cfg)
    assert data.train_tracks.shape == (60,)
    split = with_validation(data, 0.2, seed=3, split="tracks")
    assert len(split.valid_labels) + len(split.train_labels) == 60
    assert len(split.valid_labels) > 0
    kept = set(split.train_tracks.tolist())
    assert len(kept) == 4 and len(set(data.train_tracks.tolist()) - kept) == 1
    # every validation frame is one of the rendered training frames of the held-out track
    held = (set(data.train_tracks.tolist()) - kept).pop()
    assert np.array_equal(split.valid_frames, data.train_frames[data.train_tracks == held])


@pytest.mark.parametrize("labels, tracks, source, split, match", [
    ([0, 1, 2, 0], None, "npy", "tracks", "data.validation_split=tracks.*no track ids"),
    ([0, 1, 2, 0], [0, 0, 0, 0], "synthetic", "tracks", "data.validation_split=tracks needs at least two"),
    ([0, 1, 2, 0], [0, 1, 0, 1], "synthetic", "by_session", "data.validation_split must be one of"),
])
def test_impossible_track_splits_name_the_field(labels, tracks, source, split, match):
    with pytest.raises(ValueError, match=match):
        with_validation(_data(labels, tracks, source), 0.2, 0, split)


def test_check_config_names_validation_split():
    cfg = {"model": {"name": "cnn"}, "data": {"validation_fraction": 0.2, "validation_split": "sessions"}}
    with pytest.raises(ConfigError, match="data.validation_split"):
        check_config(cfg)
