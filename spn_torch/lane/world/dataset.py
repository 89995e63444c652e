"""Labelled synthetic data sets: procedural tracks, poses near the lane, expert labels, frames."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

import numpy as np

from spn_torch.lane.world.camera import Camera
from spn_torch.lane.world.config import WorldConfig
from spn_torch.lane.world.constants import IMAGE_HEIGHT, IMAGE_WIDTH
from spn_torch.lane.world.expert import expert_actions
from spn_torch.lane.world.renderer import Renderer
from spn_torch.lane.world.sampling import sample_appearance, split_tracks, world_poses
from spn_torch.lane.world.track import Track


def make_dataset(
    n: int,
    seed: int,
    track: Track | Sequence[Track] | None = None,
    n_tracks: int = 8,
    camera: Camera | None = None,
    overrides: Mapping[str, Any] | None = None,
    lookahead: float | None = None,
    deadband: float = 0.2,
    heading_std: float | None = None,
    return_info: bool = False,
    world: WorldConfig | Mapping[str, Any] | None = None,
):
    """Synthetic labelled frames: ``(frames uint8 (n, 45, 80, 3) BGR, labels int64 (n,))``.

    ``world`` (a :class:`WorldConfig` or its mapping, e.g. the ``data.world`` config group;
    default ``WorldConfig()``) is the distribution: frames are spread over ``track`` (one or
    several) or ``n_tracks`` procedural tracks drawn from it (the first ``world.crossing_tracks`` of
    them crossing tracks), poses (normal and recovery) from
    :func:`world_poses`, labels from :func:`expert_actions`, one appearance per frame from
    :func:`sample_appearance` (with ``overrides`` replacing fields). ``heading_std`` (rad)
    overrides ``world.heading_std_deg``; ``lookahead`` (m; None: ``world.expert_lookahead_m``) and
    ``deadband`` (rad) are the labelling expert's. Deterministic for the seed. ``return_info=True`` adds
    a dict with ``poses`` (n, 3), ``track_index`` (n,), ``recovery`` (n,) bool and ``tracks``.
    """
    w = WorldConfig.from_mapping(world, where="world") if not isinstance(world, WorldConfig) else world
    if heading_std is not None:
        w = dataclasses.replace(w, heading_std_deg=math.degrees(heading_std))
    camera = camera or Camera()
    rng = np.random.default_rng(seed)
    if track is None:
        tracks = split_tracks(rng, n_tracks, w)  # crossing_tracks figure eights first, then track_kinds
    elif isinstance(track, Track):
        tracks = [track]
    else:
        tracks = list(track)
    which = rng.integers(0, len(tracks), n)
    frames = np.empty((n, IMAGE_HEIGHT, IMAGE_WIDTH, 3), np.uint8)
    labels = np.empty(n, np.int64)
    poses = np.empty((n, 3))
    recovery = np.zeros(n, bool)
    for i, tr in enumerate(tracks):  # one renderer per track; frames of a track in one batch
        idx = np.flatnonzero(which == i)
        if len(idx) == 0:
            continue
        p, rec, s = world_poses(tr, len(idx), rng, w, return_s=True)
        poses[idx], recovery[idx] = p, rec
        frames[idx], labels[idx] = label_and_render(tr, p, rng, w, camera, overrides, lookahead, deadband, s_near=s)
    if return_info:
        return frames, labels, {"poses": poses, "track_index": which, "recovery": recovery, "tracks": tracks}
    return frames, labels


def label_and_render(
    track: Track,
    poses: np.ndarray,
    rng: np.random.Generator,
    world: WorldConfig | None = None,
    camera: Camera | None = None,
    overrides: Mapping[str, Any] | None = None,
    lookahead: float | None = None,
    deadband: float = 0.2,
    s_near: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Frames uint8 ``(n, 45, 80, 3)`` and expert labels int64 ``(n,)`` of ``poses`` ``(n, 3)`` on
    ``track``: one appearance per frame drawn from ``world`` (default ``WorldConfig()``), as
    :func:`make_dataset` renders its frames (DAgger relabels the states a policy visited with it).
    ``s_near`` ``(n,)``: arc lengths the poses are known to be near (see :func:`expert_actions`)."""
    w = world or WorldConfig()
    camera = camera or Camera()
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    lookahead = w.expert_lookahead_m if lookahead is None else lookahead
    labels = expert_actions(track, poses, lookahead=lookahead, deadband=deadband, s_near=s_near)
    apps = [sample_appearance(rng, w, camera) for _ in range(len(poses))]
    if overrides:
        apps = [dataclasses.replace(a, **overrides) for a in apps]
    return Renderer(track, camera).render_batch(poses, rng, apps), labels
