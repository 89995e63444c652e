"""Closed-loop lane-following simulator (see docs/simulator.md).

=====================  ==================================================================
:mod:`.kinematics`     :class:`RobotConfig` (differential drive), exact arc motion
:mod:`.latency`        :class:`Latency` models and the :class:`DecisionClock`
:mod:`.tracker`        :class:`LaneTracker` (arc length, offset) and :class:`Odometer`
:mod:`.metrics`        :class:`LaneStats` and the :class:`DecisionLog`
:mod:`.policies`       the expert, policy files (``.pt`` / ``.npz``) and slowed drivers
:mod:`.worker`         the policy in its own thread; latency calibration
:mod:`.simulation`     :class:`Simulation` with its ``step()`` loop, :func:`simulate`
=====================  ==================================================================

Everything a caller needs is importable from here: ``from spn_torch.lane.sim import simulate``.
"""

from deploy.decision import Command, DecisionConfig, DecisionState, decide
from deploy.spec import ACTIONS as ACTION_NAMES
from spn_torch.lane.sim.kinematics import Kinematics, RobotConfig, integrate
from spn_torch.lane.sim.latency import DEVICE_FACTORS, DecisionClock, Latency
from spn_torch.lane.sim.metrics import DecisionLog, LaneStats
from spn_torch.lane.sim.policies import ExpertPolicy, PolicyError, RuntimePolicy, SimPolicy, SlowPolicy, load_sim_policy
from spn_torch.lane.sim.simulation import (DecisionFn, SimConfig, SimResult, Simulation, failed_result, run_safe,
                                           simulate)
from spn_torch.lane.sim.tracker import LaneTracker, Odometer
from spn_torch.lane.sim.worker import PolicyWorker, calibrate

__all__ = [
    "ACTION_NAMES", "Command", "DEVICE_FACTORS", "DecisionClock", "DecisionConfig", "DecisionFn", "DecisionLog",
    "DecisionState", "ExpertPolicy", "Kinematics", "LaneStats", "LaneTracker", "Latency", "Odometer", "PolicyError",
    "PolicyWorker", "RobotConfig", "RuntimePolicy", "SimConfig", "SimPolicy", "SimResult", "Simulation", "SlowPolicy",
    "calibrate", "decide", "failed_result", "integrate", "load_sim_policy", "run_safe", "simulate",
]
