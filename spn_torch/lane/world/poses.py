"""Robot poses around a track for training frames."""

from __future__ import annotations

import numpy as np

from spn_torch.lane.world.track import Track


def sample_poses(
    track: Track,
    n: int,
    rng: np.random.Generator,
    lateral_frac: float = 0.6,
    heading_std: float = 0.25,
    reverse_prob: float = 0.5,
) -> np.ndarray:
    """Poses ``(n, 3)`` near the lane: uniform arc length, lateral offset uniform within
    ``lateral_frac`` of the half lane, Gaussian heading offset, driving direction reversed
    with probability ``reverse_prob``."""
    s = rng.uniform(0, track.length, n)
    d = rng.uniform(-1, 1, n) * lateral_frac * track.lane_width / 2
    h = rng.normal(0, heading_std, n) + np.where(rng.random(n) < reverse_prob, np.pi, 0.0)
    return track.pose_at(s, d, h)
