"""Closed-loop lane-following simulator (see docs/simulator.md).

=====================  ==================================================================
:mod:`.kinematics`     :class:`RobotConfig` (differential drive), exact arc motion
:mod:`.latency`        :class:`Latency` models and the :class:`DecisionClock`
:mod:`.tracker`        :class:`LaneTracker` (arc length, offset) and :class:`Odometer`
:mod:`.metrics`        :class:`LaneStats` and the :class:`DecisionLog`
:mod:`.policies`       the expert, ``policy.pt`` and slowed drivers; :class:`PolicyError`
:mod:`.worker`         the policy in its own thread; latency calibration
:mod:`.simulation`     :class:`Simulation` with its ``step()`` loop, :func:`simulate`
=====================  ==================================================================

Everything a caller needs is importable from here: ``from spn_torch.lane.sim import simulate``.
"""

from deploy.spec import ACTIONS as ACTION_NAMES
from spn_torch.lane.sim.kinematics import Kinematics, RobotConfig, integrate
from spn_torch.lane.sim.latency import DEVICE_FACTORS, DecisionClock, Latency
from spn_torch.lane.sim.metrics import DecisionLog, LaneStats
from spn_torch.lane.sim.policies import (ExpertPolicy, PolicyError, SimPolicy, SlowPolicy, TorchPolicy, check_probs,
                                         load_sim_policy)
from spn_torch.lane.sim.simulation import (Command, DecisionFn, SimConfig, SimResult, Simulation, argmax_decision,
                                           failed_result, run_safe, simulate)
from spn_torch.lane.sim.tracker import LaneTracker, Odometer
from spn_torch.lane.sim.worker import PolicyWorker, calibrate

__all__ = [
    "ACTION_NAMES", "Command", "DEVICE_FACTORS", "DecisionClock", "DecisionFn", "DecisionLog", "ExpertPolicy",
    "Kinematics", "LaneStats", "LaneTracker", "Latency", "Odometer", "PolicyError", "PolicyWorker", "RobotConfig",
    "SimConfig", "SimPolicy", "SimResult", "Simulation", "SlowPolicy", "TorchPolicy", "argmax_decision", "calibrate",
    "check_probs", "failed_result", "integrate", "load_sim_policy", "run_safe", "simulate",
]
