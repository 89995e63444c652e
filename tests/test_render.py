"""Synthetic renderer, track geometry, expert and dataset generation."""


import numpy as np
import pytest

from spn_torch.lane.render import (
    LEFT,
    RIGHT,
    UP,
    Appearance,
    Renderer,
    Track,
    expert_action,
    expert_actions,
    figure_eight_track,
    make_dataset,
    mountain_track,
    random_track,
    square_track,
)


@pytest.fixture(scope="module")
def square():
    return square_track()


def test_render_shape_and_determinism(square):
    r = Renderer(square)
    pose = square.pose_at(0.5)
    a = r.render(pose, 7)
    assert a.shape == (45, 80, 3) and a.dtype == np.uint8
    assert np.array_equal(a, r.render(pose, 7))
    assert not np.array_equal(a, r.render(pose, 8))
    assert np.array_equal(r.render_batch(pose[None], 7)[0], a)
    poses = np.stack([pose, square.pose_at(1.0)])
    batch = r.render_batch(poses, 7)
    assert batch.shape == (2, 45, 80, 3) and batch.dtype == np.uint8
    assert np.array_equal(batch, r.render_batch(poses, 7))


def test_render_shows_white_bands(square):
    """Centred on a straight: bright paper low on the left and right, floor in the middle."""
    r = Renderer(square)
    app = Appearance(glare_count=0, noise_sigma=0.0)
    img = r.render(square.pose_at(0.3), 0, app).astype(int).sum(-1)
    low = img[30:34]
    assert low[:, :6].mean() > low[:, 35:45].mean() + 150
    assert low[:, -6:].mean() > low[:, 35:45].mean() + 150
    dark = r.render(square.pose_at(0.3), 0, app.shifted(light=0.3))
    assert dark.mean() < img.mean() / 3 * 0.5


def test_project_and_pose_at(square):
    s = np.array([0.3, 1.0, 3.0])
    poses = square.pose_at(s, np.array([0.1, -0.05, 0.0]), 0.2)
    ps, pd, tangent = square.project(poses[:, :2])
    assert np.allclose(ps, s) and np.allclose(pd, [0.1, -0.05, 0.0])
    assert np.allclose(np.cos(poses[:, 2] - tangent), np.cos(0.2))
    assert square.length == pytest.approx(4 * 2.4)


def test_expert_directions(square):
    straight = 0.6  # on the bottom edge, heading +x
    assert expert_action(square, square.pose_at(straight)) == UP
    assert expert_action(square, square.pose_at(straight, 0.0, 0.5)) == RIGHT  # heading too far left
    assert expert_action(square, square.pose_at(straight, 0.0, -0.5)) == LEFT
    assert expert_action(square, square.pose_at(straight, 0.15)) == RIGHT  # left of the centreline
    assert expert_action(square, square.pose_at(straight, -0.15)) == LEFT
    # driving the other way round is symmetric
    assert expert_action(square, square.pose_at(straight, 0.15, np.pi)) == LEFT
    # approaching a counterclockwise corner
    assert expert_action(square, square.pose_at(2.4 * 2 - 0.1)) == LEFT
    poses = np.stack([square.pose_at(straight), square.pose_at(straight, 0.0, 0.5)])
    assert expert_actions(square, poses).tolist() == [UP, RIGHT]


def test_figure_eight_crossing_follows_branch():
    tr = figure_eight_track()
    s, _, tangent = tr.project(np.zeros((1, 2)), heading=np.array([np.pi / 4]))
    assert np.cos(tangent[0] - np.pi / 4) > 0.9
    s, _, tangent = tr.project(np.zeros((1, 2)), heading=np.array([-np.pi / 4]))
    assert abs(np.cos(tangent[0] + np.pi / 4)) > 0.9


def test_named_tracks_render():
    for tr in (square_track(), figure_eight_track(), mountain_track(), random_track(1)):
        img = Renderer(tr).render(tr.pose_at(0.2), 0)
        assert img.shape == (45, 80, 3)


def test_make_dataset_labels_and_determinism():
    frames, labels = make_dataset(300, seed=0, n_tracks=3)
    assert frames.shape == (300, 45, 80, 3) and frames.dtype == np.uint8
    assert labels.dtype == np.int64 and labels.shape == (300,)
    props = np.bincount(labels, minlength=3) / 300
    assert (props > 0.15).all(), props
    f2, l2 = make_dataset(300, seed=0, n_tracks=3)
    assert np.array_equal(frames, f2) and np.array_equal(labels, l2)
    f3, _ = make_dataset(20, seed=0, track=square_track(), overrides={"light": 0.3})
    assert f3.mean() < frames.mean()


def test_track_json_round_trip(tmp_path):
    tr = mountain_track()
    path = tmp_path / "m.json"
    tr.to_json(path)
    back = Track.from_json(path)
    assert back.name == "mountain" and back.lane_width == tr.lane_width
    assert np.allclose(back.centerline, tr.centerline, atol=1e-6)


@pytest.mark.parametrize(
    "content, match",
    [
        ("{not json", "invalid JSON"),
        ("[1, 2]", "must be an object"),
        ('{"lane_width": 0.3}', "missing required field 'centerline'"),
        ('{"centerline": [[0, 0], [1, 0]]}', "field 'centerline'"),
        ('{"centerline": [[0, 0], [1, 0], ["a", 1]]}', "field 'centerline'"),
        ('{"centerline": [[0, 0], [1, 0], [1, 1]], "lane_width": -1}', "field 'lane_width'"),
        ('{"centerline": [[0, 0], [1, 0], [1, 1]], "colour": 1}', "unknown field"),
    ],
)
def test_track_json_errors(tmp_path, content, match):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=match) as info:
        Track.from_json(path)
    assert "bad.json" in str(info.value)


def test_track_json_missing_file(tmp_path):
    with pytest.raises(ValueError, match="nope.json"):
        Track.from_json(tmp_path / "nope.json")


@pytest.mark.parametrize(
    "content, match",
    [
        ('{"centerline": [[0, 0], [2, 2], [2, 0], [0, 2]]}', r"field 'centerline' crosses itself 1 time"),
        ('{"centerline": [[0, 0], [3, 0], [0, 0]]}', r"field 'centerline' has fewer than 3 distinct points"),
        ('{"centerline": [[0, 0], [3, 0], [3, 3], [0, 3]], "lane_width": 0.1}',
         r"field 'lane_width' 0.1 m is narrower than the robot \(0.16 m\)"),
        ('{"centerline": [[0, 0], [4, 0], [4, 0.3], [0, 0.3]]}', r"field 'centerline' brings two parts .* overlap"),
        ('{"centerline": [[0, 0], [3, 0], [3, 3], [0, 3]], "crossings": 1}', r"field 'crossings' declares 1"),
        ('{"centerline": [[0, 0], [3, 0], [3, 3], [0, 3]], "marking": "dots"}', r"field 'marking'"),
    ],
)
def test_undrivable_track_files_get_named_errors(tmp_path, content, match):
    from spn_torch.lane.world.track_checks import TrackError

    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(TrackError, match=match) as info:
        Track.from_json(path)
    assert str(path) in str(info.value)


def test_declared_crossing_round_trips(tmp_path):
    tr = figure_eight_track()
    tr.to_json(tmp_path / "eight.json")
    assert '"crossings": 1' in (tmp_path / "eight.json").read_text()
    back = Track.from_json(tmp_path / "eight.json")
    assert np.allclose(back.centerline, tr.centerline, atol=1e-6)


def test_centre_line_marking_draws_one_line(square):
    """A centre line: bright in the middle of the lower image, floor at the sides."""
    tr = Track(square.centerline, 0.35, 0.05, marking="centre_line")
    img = Renderer(tr).render(tr.pose_at(0.3), 0, Appearance(glare_count=0, noise_sigma=0.0)).astype(int).sum(-1)
    low = img[38:45]
    assert low[:, 36:44].mean() > low[:, :10].mean() + 150 and low[:, 36:44].mean() > low[:, -10:].mean() + 150
