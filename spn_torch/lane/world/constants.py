"""Action ids and frame size shared by the renderer, the expert and the simulator.

They come from the policy contract in :mod:`deploy.spec` (``ACTIONS``, ``INPUT_SHAPE``), so the
training data, the simulator and the robot driver cannot disagree on them.
"""

from __future__ import annotations

from deploy.spec import ACTIONS, INPUT_SHAPE

UP, LEFT, RIGHT = (ACTIONS.index(name) for name in ("UP", "LEFT", "RIGHT"))
IMAGE_HEIGHT, IMAGE_WIDTH = INPUT_SHAPE[0], INPUT_SHAPE[1]

#: Overall width of the robot (m): the NXT differential drive's 0.12 m wheel base plus its
#: tyres. A lane narrower than this cannot be driven.
ROBOT_WIDTH = 0.16
