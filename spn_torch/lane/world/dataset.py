"""Labelled synthetic data sets: procedural tracks, poses near the lane, expert labels, frames."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from spn_torch.lane.world.camera import Camera
from spn_torch.lane.world.constants import IMAGE_HEIGHT, IMAGE_WIDTH
from spn_torch.lane.world.expert import expert_actions
from spn_torch.lane.world.poses import sample_poses
from spn_torch.lane.world.renderer import Renderer
from spn_torch.lane.world.shapes import random_track
from spn_torch.lane.world.track import Track


def make_dataset(
    n: int,
    seed: int,
    track: Track | Sequence[Track] | None = None,
    n_tracks: int = 8,
    camera: Camera | None = None,
    overrides: Mapping[str, Any] | None = None,
    lookahead: float = 0.25,
    deadband: float = 0.2,
    heading_std: float = 0.25,
    return_info: bool = False,
):
    """Synthetic labelled frames: ``(frames uint8 (n, 45, 80, 3) BGR, labels int64 (n,))``.

    Frames are spread over ``track`` (one or several) or, by default, ``n_tracks``
    procedural tracks drawn from ``seed``. Poses come from :func:`sample_poses`, labels from
    :func:`expert_actions`, appearance from :meth:`Appearance.sample` (with ``overrides``).
    Deterministic for the seed. With the defaults the label proportions are roughly
    UP 40 %, LEFT 30 %, RIGHT 30 % (measured: 0.41 / 0.28 / 0.30 on 3000 frames, seed 0).
    ``return_info=True`` adds a dict with ``poses`` (n, 3) and ``track_index`` (n,).
    """
    rng = np.random.default_rng(seed)
    if track is None:
        tracks = [random_track(rng) for _ in range(n_tracks)]
    elif isinstance(track, Track):
        tracks = [track]
    else:
        tracks = list(track)
    which = rng.integers(0, len(tracks), n)
    frames = np.empty((n, IMAGE_HEIGHT, IMAGE_WIDTH, 3), np.uint8)
    labels = np.empty(n, np.int64)
    poses = np.empty((n, 3))
    for i, tr in enumerate(tracks):
        idx = np.flatnonzero(which == i)
        if len(idx) == 0:
            continue
        p = sample_poses(tr, len(idx), rng, heading_std=heading_std)
        poses[idx] = p
        labels[idx] = expert_actions(tr, p, lookahead=lookahead, deadband=deadband)
        frames[idx] = Renderer(tr, camera).render_batch(p, rng, overrides=overrides)
    if return_info:
        return frames, labels, {"poses": poses, "track_index": which}
    return frames, labels
