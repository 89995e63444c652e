"""The expert driver that labels synthetic frames (and drives in the simulator)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from spn_torch.lane.world.constants import LEFT, RIGHT, UP
from spn_torch.lane.world.geometry import wrap_angle
from spn_torch.lane.world.track import Track


def expert_actions(
    track: Track, poses: np.ndarray, lookahead: float = 0.25, deadband: float = 0.2,
    s_near: np.ndarray | None = None,
) -> np.ndarray:
    """Expert labels for poses ``(n, 3)`` -> int64 ``(n,)``.

    Pure-pursuit style: project the robot onto the centreline (choosing the driving
    direction the robot faces), take the centreline point ``lookahead`` metres further
    along, and compute the bearing ``alpha`` of that point relative to the heading (this
    mixes heading error and lateral error). ``alpha > deadband`` -> LEFT,
    ``alpha < -deadband`` -> RIGHT, else UP.

    ``s_near`` ``(n,)``: arc lengths the poses are known to be near (where they were drawn, or
    where a tracked robot was): the projection then searches only that stretch of the
    centreline (:meth:`Track.project_near`, heading-weighted too), so at a crossing the expert follows the branch the
    pose is on; without it the nearest segment is taken, weighted by heading (:meth:`Track.project`).
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if s_near is None:
        s, _, tangent = track.project(poses[:, :2], heading=poses[:, 2])
    else:
        s, _, tangent = track.project_near(poses[:, :2], s_near, heading=poses[:, 2])
    return projected_actions(track, poses, s, tangent, lookahead, deadband)


def projected_actions(track: Track, poses: np.ndarray, s: np.ndarray, tangent: np.ndarray,
                      lookahead: float = 0.25, deadband: float = 0.2) -> np.ndarray:
    """:func:`expert_actions` of poses ``(n, 3)`` already projected onto the centreline: arc
    lengths ``s`` ``(n,)`` and the tangent headings ``tangent`` ``(n,)`` there (what
    :meth:`Track.project_near` returns), for a caller that has just projected them."""
    assert poses.shape == (len(s), 3) and tangent.shape == s.shape, (poses.shape, s.shape, tangent.shape)
    direction = np.where(np.cos(poses[:, 2] - tangent) >= 0, 1.0, -1.0)
    target, _ = track.point_at(s + direction * lookahead)
    delta = target - poses[:, :2]
    alpha = wrap_angle(np.arctan2(delta[:, 1], delta[:, 0]) - poses[:, 2])
    return np.where(alpha > deadband, LEFT, np.where(alpha < -deadband, RIGHT, UP)).astype(np.int64)


def expert_action(track: Track, pose: Sequence[float], **kw: float) -> int:
    """Expert label (0 UP, 1 LEFT, 2 RIGHT) of a single pose ``[x, y, heading]``."""
    return int(expert_actions(track, np.asarray(pose, float)[None], **kw)[0])
