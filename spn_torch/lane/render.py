"""The synthetic-world API in one import (kept for existing code; the parts live in
:mod:`spn_torch.lane.world`).

A track is a closed centreline polyline on a brown floor; two white paper bands mark the
lane edges. A low, forward-looking camera (the robot's webcam) sees the floor in perspective.
Labels: ``0 = UP``, ``1 = LEFT`` (turn counterclockwise), ``2 = RIGHT``.
"""

from spn_torch.lane.world.appearance import Appearance
from spn_torch.lane.world.camera import Camera
from spn_torch.lane.world.constants import IMAGE_HEIGHT, IMAGE_WIDTH, LEFT, RIGHT, UP
from spn_torch.lane.world.dataset import make_dataset
from spn_torch.lane.world.expert import expert_action, expert_actions
from spn_torch.lane.world.poses import sample_poses
from spn_torch.lane.world.renderer import Renderer
from spn_torch.lane.world.shapes import NAMED_TRACKS, figure_eight_track, mountain_track, random_track, square_track
from spn_torch.lane.world.track import Track

__all__ = [
    "Appearance", "Camera", "IMAGE_HEIGHT", "IMAGE_WIDTH", "LEFT", "NAMED_TRACKS", "RIGHT", "Renderer", "Track", "UP",
    "expert_action", "expert_actions", "figure_eight_track", "make_dataset", "mountain_track", "random_track",
    "sample_poses", "square_track",
]
