"""DAgger in the main job: the training tracks, expert labels on visited states, aggregation, failures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from deploy.decision import DecisionConfig
from sim_policies import Brightness, save
from spn_torch.lane.dagger import DaggerConfig, dagger_metrics, relabelled_states, training_tracks, visited_poses
from spn_torch.lane.data import load_npy_split
from spn_torch.lane.datasets import load_lane_data
from spn_torch.lane.render import make_dataset
from spn_torch.lane.sim_tracks import load_track
from spn_torch.lane.world.config import WorldConfig
from spn_torch.lane.world.expert import expert_actions

DATA = {"source": "synthetic", "n_train": 12, "n_test": 9, "n_valid": 0, "tracks": 2, "seed": 4,
        "world": {"lane_width_m": [0.3, 0.4]}}


def test_training_tracks_are_the_runs_own():
    tracks = training_tracks(DATA)
    frames, _, info = make_dataset(12, seed=3 * 4 + 1, n_tracks=2, world=DATA["world"], return_info=True)
    assert len(tracks) == 2
    for a, b in zip(tracks, info["tracks"]):
        assert np.array_equal(a.centerline, b.centerline) and a.lane_width == b.lane_width
    assert np.array_equal(load_lane_data(DATA).train_frames, frames)  # the same seeding as the data loader
    # the main job's world: a crossing track first, stratified kinds -- DAgger re-draws the same tracks
    world = {"lane_width_m": [0.3, 0.4], "crossing_tracks": 1, "stratified_kinds": 1}
    tracks = training_tracks({**DATA, "tracks": 3, "world": world})
    *_, info = make_dataset(3, seed=3 * 4 + 1, n_tracks=3, world=world, return_info=True)
    assert [t.name for t in tracks][0] == "crossing"
    for a, b in zip(tracks, info["tracks"]):
        assert np.array_equal(a.centerline, b.centerline) and a.lane_width == b.lane_width
    with pytest.raises(ValueError, match="dagger.tracks=train needs data=synthetic"):
        training_tracks({"source": "npy", "dir": "/x"})


def test_visited_states_are_labelled_by_the_expert(tmp_path):
    track = load_track("mountain")
    policy = save(Brightness(), tmp_path / "b.pt")
    cfg = DaggerConfig(iterations=1, distance_m=1.0)
    (poses,) = visited_poses(policy, [track], 0.05, cfg, DecisionConfig(), 1 / 30)
    assert len(poses) > 20 and np.abs(track.project(poses[:, :2])[1]).max() < 0.5
    rng = np.random.default_rng(0)
    frames, labels = relabelled_states([track], [poses], 15, WorldConfig(), rng)
    assert frames.shape == (15, 45, 80, 3) and frames.dtype == np.uint8
    rng = np.random.default_rng(0)
    keep = np.sort(rng.permutation(len(poses))[:15])  # the same draw relabelled_states makes
    assert np.array_equal(labels, expert_actions(track, poses[keep], lookahead=WorldConfig().expert_lookahead_m))


def _fake_train(calls: list, policy: str):
    """A stand-in for pipeline.run: records what it was given, exports a fixed policy."""

    def train(cfg, folder):
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "policy.pt").write_bytes(Path(policy).read_bytes())
        calls.append((cfg, folder))
        n = len(load_npy_split(cfg["data"]["dir"], "train")[1])
        return {"status": "ok", "policy": str(folder / "policy.pt"), "ms_per_frame": 1.0, "accuracy": 0.5 + n / 1e4,
                "closed_loop": {"status": "ok", "score": 0.25}, "config": cfg, "data": {"n_train": n}}

    return train


def test_dagger_adds_expert_labelled_frames_and_retrains(tmp_path):
    policy = save(Brightness(), tmp_path / "b.pt")
    data = load_lane_data(DATA)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "policy.pt").write_bytes(b"first policy")
    cfg = {"seed": 0, "data": DATA, "device": {"name": "fixed", "latency_factor": None, "latency_s": 0.1},
           "dagger": {"iterations": 2, "max_tracks": 1, "distance_m": 0.8, "frames_per_iteration": 10}}
    first = {"policy": policy, "ms_per_frame": 1.0, "accuracy": 0.4, "closed_loop": {"status": "ok", "score": 0.1}}
    calls: list = []
    out = dagger_metrics(cfg, data, run_dir, first, None, _fake_train(calls, policy))
    record = out["dagger"]
    assert record["status"] == "ok", record
    assert [r["n_train"] for r in record["iterations"]] == [12, 22, 32] and record["iterations"][2]["n_added"] == 10
    assert [r["closed_loop_score"] for r in record["iterations"]] == [0.1, 0.25, 0.25]
    inner, folder = calls[-1]
    assert inner["dagger"]["iterations"] == 0 and inner["data"]["source"] == "npy" and inner["tensorboard"] is False
    x, y = load_npy_split(inner["data"]["dir"], "train")
    assert np.array_equal(x[:12].reshape(-1, 45, 80, 3), data.train_frames) and np.array_equal(y[:12], data.train_labels)
    test_x, _ = load_npy_split(inner["data"]["dir"], "test")
    assert np.array_equal(test_x.reshape(-1, 45, 80, 3), data.test_frames)  # the test split stays the run's
    assert out["accuracy"] == pytest.approx(0.5 + 32 / 1e4) and out["policy"] == str(run_dir / "policy.pt")
    assert (run_dir / "policy.pt").read_bytes() == Path(policy).read_bytes()  # the last iteration's policy
    assert (run_dir / "dagger" / "iter0" / "policy.pt").read_bytes() == b"first policy"
    json.dumps(out, default=str)


def test_off_by_default_and_failures_are_recorded(tmp_path):
    data = load_lane_data(DATA)
    assert dagger_metrics({"data": DATA}, data, tmp_path, {}, None, None) == {}
    bad = dagger_metrics({"data": DATA, "dagger": {"iterations": -1}}, data, tmp_path, {}, None, None)
    assert bad["dagger"]["status"] == "failed" and "dagger.iterations must be an integer >= 0" in bad["dagger"]["error"]

    def broken(cfg, folder):
        return {"status": "failed", "error": "out of memory"}

    policy = save(Brightness(), tmp_path / "b.pt")
    cfg = {"data": DATA, "device": {"name": "fixed", "latency_factor": None, "latency_s": 0.1},
           "dagger": {"iterations": 1, "max_tracks": 1, "distance_m": 0.5, "frames_per_iteration": 5}}
    out = dagger_metrics(cfg, data, tmp_path, {"policy": policy, "ms_per_frame": 1.0}, None, broken)
    assert out["dagger"]["status"] == "failed" and "out of memory" in out["dagger"]["error"]
    assert set(out) == {"dagger"}  # the run keeps its own policy and metrics
