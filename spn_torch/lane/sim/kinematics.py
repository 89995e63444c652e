"""The robot's body: differential-drive wheel speeds per action and exact arc motion."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spn_torch.lane.world.constants import LEFT, RIGHT, ROBOT_WIDTH, UP


@dataclass(frozen=True)
class RobotConfig:
    """Differential drive (metres, seconds).

    UP drives both wheels at ``forward_speed``. LEFT drives the left (inner) wheel at
    ``inner_ratio * turn_speed`` and the right wheel at ``outer_ratio * turn_speed``; RIGHT
    mirrors it. The defaults are the brick program of ``deploy/brick.py`` (powers 60/60, inner
    2/3, outer 1, i.e. wheels at 2:3 and 3:2 of the turn speed), with power 60 taken as
    0.2 m/s. The original Moraes-Salvatore ``DiffCar`` instead turned in place (wheels at
    -20/+20 power): ``inner_ratio=-1, outer_ratio=1``. ``width`` is the robot's overall
    width: a lane narrower than it cannot be driven.
    """

    forward_speed: float = 0.20
    turn_speed: float = 0.20
    inner_ratio: float = 2.0 / 3.0
    outer_ratio: float = 1.0
    wheel_base: float = 0.12
    width: float = ROBOT_WIDTH

    def __post_init__(self) -> None:
        if not self.wheel_base > 0:
            raise ValueError(f"RobotConfig.wheel_base must be positive, got {self.wheel_base}")
        if not self.width > 0:
            raise ValueError(f"RobotConfig.width must be positive, got {self.width}")

    def wheel_speeds(self, action: int) -> tuple[float, float]:
        """``(left, right)`` wheel speeds in m/s for an action."""
        if action == UP:
            return self.forward_speed, self.forward_speed
        inner, outer = self.turn_speed * self.inner_ratio, self.turn_speed * self.outer_ratio
        return (inner, outer) if action == LEFT else (outer, inner)

    def twists(self) -> np.ndarray:
        """``(3, 2)``: forward speed (m/s) and yaw rate (rad/s) per action."""
        out = np.empty((3, 2))
        for a in (UP, LEFT, RIGHT):
            left, right = self.wheel_speeds(a)
            out[a] = ((left + right) / 2, (right - left) / self.wheel_base)
        return out


def integrate(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Exact constant-twist motion of pose ``(3,)`` over ``dt``."""
    x, y, h = pose
    if abs(w) < 1e-9:
        return np.array([x + v * dt * math.cos(h), y + v * dt * math.sin(h), h])
    h2 = h + w * dt
    r = v / w
    return np.array([x + r * (math.sin(h2) - math.sin(h)), y - r * (math.cos(h2) - math.cos(h)),
                     (h2 + math.pi) % (2 * math.pi) - math.pi])


class Kinematics:
    """Moves a pose by a command: the action's twist times the command's ``scale`` (in [0, 1]).

    Scaling both wheel speeds by one factor keeps every action's turning radius: a slowed
    robot drives the same arcs, only slower (0 stops it)."""

    def __init__(self, robot: RobotConfig) -> None:
        self.robot = robot
        self.twists = robot.twists()
        self.top_speed = float(np.abs(self.twists[:, 0]).max())  # m/s, fastest forward speed

    def move(self, pose: np.ndarray, action: int, scale: float, dt: float) -> tuple[np.ndarray, float]:
        """Pose ``(3,)`` after ``dt`` seconds and the path length driven (m)."""
        v, w = self.twists[action]
        if scale != 1.0:
            v, w = v * scale, w * scale
        return integrate(pose, v, w, dt), abs(v) * dt
