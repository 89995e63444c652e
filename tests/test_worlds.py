"""Training worlds: every world parameter is checked, documented and changes the frames; recovery
poses get the expert's corrective labels; procedural tracks are drivable."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from spn_torch.lane.datasets import load_lane_data
from spn_torch.lane.sim_tracks import track_from_pieces
from spn_torch.lane.world.config import WorldConfig, WorldConfigError, fields_markdown
from spn_torch.lane.world.constants import LEFT, RIGHT, UP
from spn_torch.lane.world.dataset import make_dataset
from spn_torch.lane.world.expert import expert_actions
from spn_torch.lane.world.procedural import CROSSING_KINDS, KINDS, procedural_track
from spn_torch.lane.world.sampling import corner_arc_lengths, sample_track, split_kinds, split_tracks, world_poses
from spn_torch.lane.world.shapes import square_track
from spn_torch.lane.world.track import Track
from spn_torch.lane.world.track_checks import TrackError, check_track, crossing_points

REPO = Path(__file__).resolve().parents[1]
FIELDS = {f.name: f.metadata["spec"] for f in dataclasses.fields(WorldConfig)}
DEFAULT = WorldConfig()

# What makes a field matter: a field that only acts in some worlds is tested in such a world.
CONTEXT = {
    "band_width_m": {"centre_line_prob": 0.0},
    "centre_line_m": {"centre_line_prob": 1.0},
    "sharp_corner_prob": {"track_kinds": {"blocks": 1}, "corner_radius_m": 0.6},
    "corner_radius_m": {"track_kinds": {"blocks": 1}, "sharp_corner_prob": 0.0},
    "paper_value": {"tape_prob": 0.0},
    "paper_blue": {"tape_prob": 0.0},
    "tape_saturation": {"tape_prob": 1.0},
    "tape_value": {"tape_prob": 1.0},
    "floor_hue_deg": {"other_floor_prob": 0.0},
    "floor_saturation": {"other_floor_prob": 0.0},
    "pattern_contrast": {"floor_patterns": {"plain": 0, "planks": 1}},
    "pattern_scale_m": {"floor_patterns": {"plain": 0, "tiles": 1}},
    "glare_strength": {"glare_count": 4},
    "shadow_strength": {"shadow_count": 2},
    "shadow_softness": {"shadow_count": 2, "shadow_strength": 0.6},
    "motion_blur_px": {"motion_blur_prob": 1.0},
    "lateral_frac": {"recovery_prob": 0.0, "rollout_prob": 0.0},
    "heading_std_deg": {"recovery_prob": 0.0, "rollout_prob": 0.0},
    "recovery_offset_frac": {"recovery_prob": 1.0, "rollout_prob": 0.0},
    "recovery_heading_deg": {"recovery_prob": 1.0, "rollout_prob": 0.0},
    "rollout_length_m": {"rollout_prob": 1.0},
    "rollout_perturb_prob": {"rollout_prob": 1.0},
    "rollout_perturb_s": {"rollout_prob": 1.0, "rollout_perturb_prob": 0.5},
    "crossing_angle_deg": {"track_kinds": {"crossing": 1}},
    "crossing_focus": {"track_kinds": {"crossing": 1}},
    "crossing_focus_m": {"track_kinds": {"crossing": 1}, "crossing_focus": 1.0},
    "corner_focus": {"track_kinds": {"blocks": 1}, "sharp_corner_prob": 1.0},
    "corner_focus_m": {"track_kinds": {"blocks": 1}, "sharp_corner_prob": 1.0, "corner_focus": 1.0},
    "expert_lookahead_m": {"rollout_prob": 1.0},  # moves the rollouts; its labels: test_rollout_poses...
}
TRACK_FIELDS = [k for k, s in FIELDS.items() if s.per == "track"]
# act on procedural (crossing) tracks only
DRAWN_TRACK_FIELDS = TRACK_FIELDS + ["crossing_focus", "crossing_focus_m", "crossing_tracks", "stratified_kinds"]


def _ends(name: str) -> tuple:
    """Two allowed values of a field, as far apart as its range allows."""
    spec = FIELDS[name]
    if spec.shape == "weights":
        return {spec.choices[0]: 1}, {spec.choices[-1]: 1}
    lo, hi = spec.bounds
    if name == "lane_width_m":
        hi = 0.6  # wider lanes need wider procedural tracks; this is far enough
    if name == "corner_radius_m":
        hi = 0.6
    if name == "band_width_m":
        hi = 0.25
    if name == "floor_hue_deg":
        hi = 180.0  # 360 is 0 again
    if name == "crossing_angle_deg":
        lo, hi = 60.0, 120.0  # narrower crossings bring the branches' lanes together for longer
    if name in ("crossing_tracks", "stratified_kinds"):
        hi = 1  # _frames draws one track (crossing_tracks) or a few
    return lo, hi


def _frames(world: dict, track: Track | None, n_tracks: int = 1) -> np.ndarray:
    if track is None:
        return make_dataset(3, seed=3, n_tracks=n_tracks, world=world)[0]
    return make_dataset(3, seed=3, track=track, world=world)[0]


@pytest.fixture(scope="module")
def small_track() -> Track:
    """A 2.4 m oval: its renderer is quick to build."""
    return track_from_pieces({"name": "oval", "lane_width": 0.35, "band_width": 0.1, "pieces": [
        {"straight": 0.3}, {"arc": 0.45, "angle": 180}, {"straight": 0.3}, {"arc": 0.45, "angle": 180}]})


# the main job's world differs from the library default (make_dataset's) only here: one crossing
# track per split (docs/data.md, "Crossings"; a single-track make_dataset call draws no figure eight)
# and the other tracks' kinds stratified (docs/data.md, stratified_kinds)
MAIN_JOB_WORLD = {"crossing_tracks": 1, "crossing_focus": 0.5, "stratified_kinds": 1}


def test_synthetic_config_holds_the_defaults():
    cfg = OmegaConf.load(REPO / "configs" / "data" / "synthetic.yaml")
    assert WorldConfig.from_mapping(cfg.world, where="data.world") == dataclasses.replace(DEFAULT, **MAIN_JOB_WORLD)
    assert set(cfg.world) == set(FIELDS)


def test_docs_list_every_world_parameter():
    text = (REPO / "docs" / "data.md").read_text()
    assert fields_markdown() in text, "regenerate the table in docs/data.md with fields_markdown()"


@pytest.mark.parametrize("name", sorted(FIELDS))
def test_each_world_parameter_changes_the_frames(name, small_track):
    base = dict(CONTEXT.get(name, {}))
    a, b = _ends(name)
    track = None if name in DRAWN_TRACK_FIELDS else small_track
    n_tracks = 4 if name == "stratified_kinds" else 1  # for one track it is the independent draw
    fa = _frames({**base, name: a}, track, n_tracks)
    fb = _frames({**base, name: b}, track, n_tracks)
    assert not np.array_equal(fa, fb), f"{name}: {a} and {b} render the same frames"


@pytest.mark.parametrize("name", sorted(FIELDS))
def test_values_outside_the_allowed_range_name_the_field(name):
    spec = FIELDS[name]
    if spec.shape == "weights":
        bad = [{spec.choices[0]: -1}, {"nonsense": 1}, {k: 0 for k in spec.choices}]
    else:
        lo, hi = spec.bounds
        bad = [hi + 1.0, lo - 1.0, "x"] + ([[hi, lo - 1]] if spec.shape == "range" else [])
    for value in bad:
        with pytest.raises(WorldConfigError, match=rf"data\.world\.{name}"):
            WorldConfig.from_mapping({name: value}, where="data.world")
    if spec.shape == "range":  # the ends of the allowed range are accepted
        lo, hi = spec.bounds
        assert getattr(WorldConfig.from_mapping({name: [lo, hi]}), name) == (lo, hi)


def test_unknown_world_field_and_bad_data_config_are_named():
    with pytest.raises(WorldConfigError, match=r"unknown field.*'camera_tilt'"):
        WorldConfig.from_mapping({"camera_tilt": 3}, where="data.world")
    with pytest.raises(WorldConfigError, match=r"data\.world\.camera_pitch_deg: 70 is outside"):
        load_lane_data({"source": "synthetic", "n_train": 3, "n_test": 3, "world": {"camera_pitch_deg": [5, 70]}})


def test_data_config_world_reaches_the_frames():
    cfg = {"source": "synthetic", "n_train": 6, "n_test": 3, "tracks": 1, "seed": 0}
    smooth = {"track_kinds": {"smooth": 1}}
    plain = load_lane_data({**cfg, "world": smooth})
    dark = load_lane_data({**cfg, "world": {**smooth, "light": 0.2}})
    assert dark.train_frames.mean() < 0.5 * plain.train_frames.mean()
    assert np.array_equal(plain.train_labels, dark.train_labels)


def test_recovery_poses_get_the_experts_corrective_label():
    track = square_track()  # 2.4 m sides; arc length 0.3-2.0 of each side is straight ahead
    world = WorldConfig.from_mapping({"recovery_prob": 1.0, "reverse_prob": 0.0, "rollout_prob": 0.0})
    poses, recovery = world_poses(track, 1500, np.random.default_rng(1), world)
    assert recovery.all()
    s, d, tangent = track.project(poses[:, :2])
    h = (poses[:, 2] - tangent + np.pi) % (2 * np.pi) - np.pi
    straight = (s % 2.4 > 0.4) & (s % 2.4 < 2.0)
    reach = track.lane_width / 2 + track.band_width
    assert np.abs(d[straight]).min() >= 0.5 * reach - 1e-9 and np.abs(d[straight]).max() <= reach + 1e-9
    assert np.abs(h[straight]).max() <= math.radians(50) + 1e-9
    labels = expert_actions(track, poses)
    drifting_left = straight & (d > 0) & (h > 0.05)  # left of the lane and heading further left
    drifting_right = straight & (d < 0) & (h < -0.05)
    assert drifting_left.sum() > 50 and drifting_right.sum() > 50
    assert (labels[drifting_left] == RIGHT).all() and (labels[drifting_right] == LEFT).all()
    # the data set labels its recovery frames with the same expert
    frames, y, info = make_dataset(30, seed=4, track=track, world={"recovery_prob": 0.5}, return_info=True)
    assert 0 < info["recovery"].sum() < 30
    assert np.array_equal(y, expert_actions(track, info["poses"], lookahead=DEFAULT.expert_lookahead_m))
    assert set(np.unique(y[info["recovery"]])) <= {UP, LEFT, RIGHT}


@pytest.mark.parametrize("kind", KINDS)
def test_procedural_tracks_are_drivable_shapes(kind):
    rng = np.random.default_rng(7)
    for _ in range(2):
        track = procedural_track(kind, rng, float(rng.uniform(0.26, 0.45)), float(rng.uniform(0.025, 0.2)))
        # no crossing (one for a crossing kind), no overlapping lanes, lane wider than the robot
        check_track(track, kind, crossings=int(kind in CROSSING_KINDS))
        assert track.name == kind and track.length > 4.0


def test_crossing_tracks_cross_once_at_the_drawn_angle_and_user_files_must_declare_it():
    for lo, hi in ((60.0, 62.0), (118.0, 120.0)):
        track = procedural_track("crossing", np.random.default_rng(5), 0.35, 0.1, crossing_angle=(lo, hi))
        (x, y), = crossing_points(track)
        s, _, _ = track.project(np.array([[x, y]]))
        # the branches' driving directions at the crossing: one near s, the other half a loop on
        b1, b2 = track.project_near(np.array([[x, y]] * 2), np.array([s[0], s[0] + track.length / 2]))[2]
        angle = math.degrees(abs((b1 - b2 + np.pi) % (2 * np.pi) - np.pi))
        assert abs(angle - (lo + hi) / 2) <= 15, (lo, hi, angle)  # the lobe asymmetry tilts them a little
    with pytest.raises(TrackError, match="crosses itself 1 time"):
        Track.from_dict(track.to_dict() | {"crossings": 0}, source="eight.json")


def test_expert_follows_the_poses_own_branch_at_a_crossing():
    """At the crossing, a pose turned 50 degrees towards the other branch is nearer that branch's
    heading; the expert told where the pose was drawn (``s_near``) still drives its own branch on."""
    track = procedural_track("crossing", np.random.default_rng(5), 0.35, 0.1, crossing_angle=(90.0, 90.0))
    (x, y), = crossing_points(track)
    s_a = float(track.project(np.array([[x, y]]))[0][0])
    _, tangent_a = track.point_at(np.array([s_a]))
    pose = np.array([[x, y, tangent_a[0] + math.radians(50)], [x, y, tangent_a[0] - math.radians(50)]])
    s_b = track.project(pose[:, :2], heading=pose[:, 2])[0]
    assert np.all(np.abs((s_b - s_a + track.length / 2) % track.length - track.length / 2) > 1.0)  # jumps branch
    labels = expert_actions(track, pose, lookahead=0.35, s_near=np.array([s_a, s_a]))
    assert labels.tolist() == [RIGHT, LEFT]  # turned left of its branch: back right, and vice versa
    # rollouts through crossings keep their own branch: every state is within reach of its tracked arc length
    world = WorldConfig.from_mapping({"rollout_prob": 1.0, "rollout_length_m": 6.0})
    poses, _, s = world_poses(track, 2000, np.random.default_rng(2), world, return_s=True)
    xy, _ = track.point_at(s)
    assert np.hypot(*(poses[:, :2] - xy).T).max() <= track.lane_width / 2 + track.band_width + 0.02
    assert (np.hypot(*(poses[:, :2] - (x, y)).T) < 0.1).sum() > 10  # and they do pass the crossing


def test_blocks_tracks_have_sharp_corners_both_ways():
    track = procedural_track("blocks", np.random.default_rng(3), 0.35, 0.1, sharp_prob=1.0)
    seg = np.diff(np.r_[track.centerline, track.centerline[:1]], axis=0)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    turn = (np.diff(np.r_[heading, heading[:1]]) + np.pi) % (2 * np.pi) - np.pi
    corners = turn[np.abs(turn) > 0.1]
    assert np.allclose(np.abs(corners), np.pi / 2, atol=1e-6)
    assert (corners > 0).sum() > (corners < 0).sum() > 0  # left turns (counterclockwise loop) and right turns


def test_rollout_poses_reach_the_corner_states_and_get_the_experts_label():
    """Rollouts through the square's sharp corners visit what centreline sampling never does:
    headings turned part-way along the corner (40-75 degrees off the nearest tangent) and the
    overshoot wedge beyond the corner's outer edge (nearest centreline point the vertex)."""
    track = square_track()  # corners at (+-1.2, +-1.2)
    on = WorldConfig.from_mapping({"rollout_prob": 1.0, "recovery_prob": 0.0})
    off = WorldConfig.from_mapping({"rollout_prob": 0.0, "recovery_prob": 0.0})

    def corner_states(world):
        poses, _ = world_poses(track, 3000, np.random.default_rng(7), world)
        s, d, tangent = track.project(poses[:, :2], heading=poses[:, 2])
        h = np.abs((poses[:, 2] - tangent + np.pi) % (2 * np.pi) - np.pi)
        h = np.minimum(h, np.pi - h)  # either driving direction
        turned = (h > math.radians(40)) & (h < math.radians(75))
        wedge = (np.abs(poses[:, 0]) > 1.22) & (np.abs(poses[:, 1]) > 1.22)  # beyond a vertex (+-1.2, +-1.2)
        return poses, turned.mean(), wedge.mean()

    poses, turned_on, wedge_on = corner_states(on)
    _, turned_off, wedge_off = corner_states(off)
    assert turned_on > 0.03 and turned_off < 0.01, (turned_on, turned_off)
    assert wedge_on > 0.005 and wedge_off == 0.0, (wedge_on, wedge_off)
    # every rollout state stays on the marked track and the data labels it with the world's expert
    _, d, _ = track.project(poses[:, :2], heading=poses[:, 2])
    assert np.abs(d).max() <= track.lane_width / 2 + track.band_width + 1e-9
    world = {"rollout_prob": 1.0, "expert_lookahead_m": 0.5}
    _, y, info = make_dataset(40, seed=4, track=track, world=world, return_info=True)
    assert np.array_equal(y, expert_actions(track, info["poses"], lookahead=0.5))
    assert not np.array_equal(y, expert_actions(track, info["poses"], lookahead=0.15))


def test_rollout_prob_zero_keeps_the_earlier_draws():
    """With rollouts off the pose draws are those of a world without rollout fields."""
    track = square_track()
    a, ra = world_poses(track, 200, np.random.default_rng(3), WorldConfig.from_mapping({"rollout_prob": 0.0}))
    b, rb = world_poses(track, 200, np.random.default_rng(3), WorldConfig.from_mapping(
        {"rollout_prob": 0.0, "rollout_length_m": 9.0, "rollout_perturb_prob": 1.0}))
    assert np.array_equal(a, b) and np.array_equal(ra, rb)


def test_crossing_tracks_fixes_how_many_tracks_cross():
    """``crossing_tracks: k`` makes exactly the first k of a split's tracks crossing tracks
    whatever track_kinds says; more than the split holds is an error naming the field."""
    for k in (0, 1, 2):
        *_, info = make_dataset(4, seed=7, n_tracks=3, world={"crossing_tracks": k}, return_info=True)
        names = [t.name for t in info["tracks"]]
        assert names[:k] == ["crossing"] * k and "crossing" not in names[k:], names
        for t in info["tracks"][:k]:
            assert len(crossing_points(t)) == 1
    with pytest.raises(WorldConfigError, match=r"crossing_tracks.*only 2 tracks"):
        make_dataset(2, seed=7, n_tracks=2, world={"crossing_tracks": 3})
    with pytest.raises(WorldConfigError, match=r"data\.world\.crossing_tracks: expected a whole number"):
        WorldConfig.from_mapping({"crossing_tracks": 0.5}, where="data.world")


def test_stratified_kinds_follow_the_weights_within_one_track():
    """``split_kinds`` draws each kind floor(n p) or ceil(n p) times, never a kind of weight 0,
    and is deterministic for the generator; ``stratified_kinds: 1`` makes a split's tracks so."""
    weights = (("smooth", 1.0), ("blocks", 2.0), ("polygon", 1.0), ("wavy", 1.0), ("crossing", 0.0))
    p = {k: w / 5.0 for k, w in weights}
    for n in (1, 3, 7, 8, 20):
        for seed in range(40):
            kinds = split_kinds(weights, n, np.random.default_rng(seed))
            assert len(kinds) == n and "crossing" not in kinds
            for k, pk in p.items():
                assert math.floor(n * pk) <= kinds.count(k) <= math.ceil(n * pk), (n, seed, kinds)
    assert split_kinds(weights, 7, np.random.default_rng(3)) == split_kinds(weights, 7, np.random.default_rng(3))
    assert split_kinds(weights, 0, np.random.default_rng(3)) == []
    world = WorldConfig.from_mapping({"crossing_tracks": 1, "stratified_kinds": 1})
    for seed in range(4):
        names = [t.name for t in split_tracks(np.random.default_rng(seed), 8, world)]
        assert names[0] == "crossing" and names.count("blocks") in (2, 3) and "smooth" in names, names
    # stratified_kinds: 0 keeps the independent draw (and so the library default's data)
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    a = split_tracks(rng_a, 4, DEFAULT)
    b = [sample_track(rng_b, DEFAULT) for _ in range(4)]
    assert all(np.array_equal(x.centerline, y.centerline) for x, y in zip(a, b))


def test_corner_focus_draws_poses_near_sharp_turns():
    """``corner_focus: 1`` puts every normal pose within ``corner_focus_m`` of a sharp turn (the
    square's four corners); a track without sharp turns keeps its draws bit for bit."""
    track = square_track()  # 2.4 m sides, corners at arc length 2.4 k
    corners = corner_arc_lengths(track)
    assert len(corners) and np.all(np.abs((corners + 1.2) % 2.4 - 1.2) < 0.2)  # all at the 4 corners
    world = WorldConfig.from_mapping({"corner_focus": 1.0, "corner_focus_m": 0.3, "recovery_prob": 0.0,
                                      "rollout_prob": 0.0})
    poses, _, s = world_poses(track, 400, np.random.default_rng(2), world, return_s=True)
    gap = np.abs((s + 1.2) % 2.4 - 1.2)  # distance (arc length) to the nearest corner
    assert gap.max() <= 0.3 + 0.2 and np.mean(gap < 0.5) == 1.0
    plain = WorldConfig.from_mapping({"recovery_prob": 0.0, "rollout_prob": 0.0})
    _, _, s_plain = world_poses(track, 400, np.random.default_rng(2), plain, return_s=True)
    assert np.mean(np.abs((s_plain + 1.2) % 2.4 - 1.2) > 0.5) > 0.4  # uniform: most poses far from a corner
    oval = track_from_pieces({"name": "oval", "lane_width": 0.35, "band_width": 0.1, "pieces": [
        {"straight": 0.3}, {"arc": 0.45, "angle": 180}, {"straight": 0.3}, {"arc": 0.45, "angle": 180}]})
    assert len(corner_arc_lengths(oval)) == 0
    a = world_poses(oval, 50, np.random.default_rng(3), dataclasses.replace(plain, corner_focus=1.0))
    b = world_poses(oval, 50, np.random.default_rng(3), plain)
    assert np.array_equal(a[0], b[0])
