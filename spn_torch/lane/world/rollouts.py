"""Poses the robot meets while driving: perturbed expert rollouts at the decision rate.

Poses sampled around the centreline (:func:`~.sampling.world_poses`) never reach the states a
robot passes through a sharp corner: turned part-way along the turn, or past the corner's
outer edge where no centreline normal reaches (the *overshoot wedge*). A rollout drives the
robot's own kinematics (:class:`~spn_torch.lane.sim.kinematics.RobotConfig`) at the camera's
decision rate: each decision is the expert's action, except that a *perturbation* -- a random
action held for a drawn time -- starts with a small probability per decision (the noise
injection of DART, Laskey et al. 2017). The visited states are then labelled by the expert,
so the data holds the corrective action of every state a slightly wrong policy reaches.
"""

from __future__ import annotations

import math

import numpy as np

from spn_torch.lane.world.expert import projected_actions
from spn_torch.lane.world.track import Track


def rollout_poses(
    track: Track,
    n: int,
    rng: np.random.Generator,
    starts: np.ndarray,
    length_m: float = 2.0,
    perturb_prob: float = 0.05,
    perturb_s: tuple[float, float] = (0.2, 1.0),
    lookahead: float = 0.35,
    deadband: float = 0.2,
    frame_period: float = 1 / 30,
    start_s: np.ndarray | None = None,
    return_s: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """``n`` poses ``(n, 3)`` drawn uniformly from the states of perturbed expert rollouts.

    ``starts`` ``(r, 3)``: start poses of ``r`` rollouts run side by side (vectorized over
    rollouts), each ``length_m`` metres of the robot's forward speed long. A rollout whose robot
    leaves the marked track (offset beyond half lane + band) stops there; its states up to then
    count. Each robot's arc length is tracked from ``start_s`` ``(r,)`` (default: the heading-
    weighted nearest point of its start) through the stretch of centreline near the previous
    one, as the simulator's lane tracker does, so the expert follows the robot's own branch
    where the track crosses itself. ``return_s=True`` also returns the poses' arc lengths ``(n,)``."""
    from spn_torch.lane.sim.kinematics import RobotConfig  # lazy: the simulator package imports world

    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
    if n <= 0 or len(starts) == 0:
        return (np.zeros((0, 3)), np.zeros(0)) if return_s else np.zeros((0, 3))
    twists = RobotConfig().twists()  # (3, 2): forward speed, yaw rate per action
    steps = max(1, int(math.ceil(length_m / twists[0, 0] / frame_period)))
    reach = track.lane_width / 2 + (track.band_width if track.marking == "edges" else 0.0)
    r = len(starts)
    pose = starts.copy()
    alive = np.ones(r, bool)
    hold = np.zeros(r)  # seconds left of the running perturbation
    forced = np.zeros(r, np.int64)
    if start_s is None:
        s_cur = track.project(starts[:, :2], heading=starts[:, 2])[0]
    else:
        s_cur = np.asarray(start_s, dtype=np.float64).reshape(r)
    # the expert's projection of the current poses: the lane tracker's projection at the end of
    # each step serves the next decision (the same stretch of centreline, projected once)
    s_proj, _, tangent = track.project_near(pose[:, :2], s_cur, heading=pose[:, 2])
    states = np.empty((steps, r, 3))
    arc = np.empty((steps, r))
    valid = np.zeros((steps, r), bool)
    for k in range(steps):  # time steps of a sequential rollout; rollouts run vectorized
        states[k], valid[k], arc[k] = pose, alive, s_cur
        action = projected_actions(track, pose, s_proj, tangent, lookahead=lookahead, deadband=deadband)
        start = (hold <= 0) & (rng.random(r) < perturb_prob)
        forced = np.where(start, rng.integers(0, 3, r), forced)
        hold = np.where(start, rng.uniform(perturb_s[0], perturb_s[1], r), hold)
        action = np.where(hold > 0, forced, action)
        hold = hold - frame_period
        v, w = twists[action, 0], twists[action, 1]
        h2 = pose[:, 2] + w * frame_period
        turning = np.abs(w) > 1e-9
        rad = np.where(turning, v / np.where(turning, w, 1.0), 0.0)
        dx = np.where(turning, rad * (np.sin(h2) - np.sin(pose[:, 2])), v * frame_period * np.cos(pose[:, 2]))
        dy = np.where(turning, -rad * (np.cos(h2) - np.cos(pose[:, 2])), v * frame_period * np.sin(pose[:, 2]))
        pose = np.stack([pose[:, 0] + dx, pose[:, 1] + dy, (h2 + math.pi) % (2 * math.pi) - math.pi], 1)
        s_cur, d, tangent = track.project_near(pose[:, :2], s_cur, heading=pose[:, 2])
        s_proj = s_cur
        alive &= np.abs(d) <= reach
    pick = rng.integers(0, int(valid.sum()), n)
    flat = states[valid][pick]
    return (flat, arc[valid][pick]) if return_s else flat
