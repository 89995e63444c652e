"""One closed-loop run as an object with a readable :meth:`Simulation.step`.

The robot never stops. Each physics step of ``dt`` seconds:

1. a pending command whose latency has passed takes effect (:class:`DecisionClock`);
2. if a decision is due, the camera frame of the current pose is rendered, the policy answers
   probabilities (in its worker thread; with log P(frame) where the robot would ask for it),
   the robot's decision rule :func:`deploy.decision.decide` (``SimConfig.decision``) turns them
   into a :class:`~deploy.decision.Command` and the clock schedules its effect ``latency``
   seconds later (zero latency: this very step);
3. the lane statistics count where the robot is during this step (:class:`LaneStats`);
4. the robot moves by the command in force -- its action's wheel speeds times its ``scale``
   (:class:`Kinematics`) -- and the tracker finds its new arc length and offset
   (:class:`LaneTracker`, :class:`Odometer`);
5. the run ends when the robot is lost, has driven its laps (or ``distance``), or the time
   limit is reached.

Time is simulated, so a run is deterministic for its seed and independent of machine load:
the policy's real compute time becomes simulated latency only where the latency model says
so (``measured``: calibrated once before the run; ``live``: per decision, not deterministic).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from deploy.decision import Command, DecisionConfig, DecisionState, InvalidPolicyOutput, check_probs, decide
from spn_torch.lane.sim.kinematics import Kinematics, RobotConfig
from spn_torch.lane.sim.latency import DecisionClock, Latency
from spn_torch.lane.sim.metrics import DecisionLog, LaneStats
from spn_torch.lane.sim.policies import PolicyError, SimPolicy, load_sim_policy
from spn_torch.lane.sim.tracker import LaneTracker, Odometer
from spn_torch.lane.sim.worker import PolicyWorker, calibrate
from spn_torch.lane.world.appearance import Appearance
from spn_torch.lane.world.camera import Camera
from spn_torch.lane.world.constants import UP
from spn_torch.lane.world.renderer import Renderer
from spn_torch.lane.world.track import Track
from spn_torch.lane.world.track_checks import TrackError


@dataclass(frozen=True)
class SimConfig:
    """Run settings. ``max_time`` default: ``2 * laps * length / forward_speed``; ``lost_distance``
    default: outer edge of the markings + 0.15 m (the run ends there). ``appearance``:
    ``default`` (:class:`Appearance` defaults) or ``sample`` (one seeded draw per run from the
    training worlds, :class:`~spn_torch.lane.world.config.WorldConfig` defaults: colours, light,
    shadows, camera height / pitch / roll / field of view, blur); per-frame noise and glare
    always come from the seed. ``decision``: the robot's decision rule settings
    (:class:`~deploy.decision.DecisionConfig`; the default, no floor and no gate, is the most
    probable action at full speed); a ``None`` ``ood_threshold`` is taken from the policy's
    metadata, as the driver does. ``start_s``: arc length (m) of the start, on the centreline
    (plus ``start_offset`` / ``start_heading``), heading along the track. ``distance``: metres of progress to drive instead of
    ``laps`` track lengths (a short run; ``finished`` then means that distance without leaving
    the lane). ``policy_timeout``: real seconds one policy call may take."""

    dt: float = 0.01
    frame_period: float = 1 / 30
    laps: int = 1
    max_time: float | None = None
    lost_distance: float | None = None
    appearance: str = "default"
    seed: int = 0
    start_s: float = 0.0
    start_offset: float = 0.0
    start_heading: float = 0.0
    initial_action: int = UP
    record_frames: bool = False
    record_every: int = 1
    calibration_calls: int = 20
    decision: DecisionConfig = DecisionConfig()
    distance: float | None = None
    policy_timeout: float = 60.0

    def __post_init__(self) -> None:
        if not isinstance(self.decision, DecisionConfig):
            raise ValueError(f"SimConfig.decision must be a DecisionConfig, got {type(self.decision).__name__}")
        if self.distance is not None and not (isinstance(self.distance, (int, float)) and self.distance > 0):
            raise ValueError(f"SimConfig.distance must be a positive number of metres or None, got {self.distance!r}")
        if not (isinstance(self.start_s, (int, float)) and math.isfinite(self.start_s)):
            raise ValueError(f"SimConfig.start_s must be a finite arc length in metres, got {self.start_s!r}")
        if not (isinstance(self.policy_timeout, (int, float)) and self.policy_timeout > 0):
            raise ValueError(f"SimConfig.policy_timeout must be positive seconds, got {self.policy_timeout!r}")


@dataclass
class SimResult:
    """Metrics plus the per-step trace ``(steps, 5)`` [t, x, y, heading, d] and the decisions."""

    metrics: dict[str, Any]
    trace: np.ndarray
    decisions: dict[str, np.ndarray]
    frames: list[np.ndarray] = field(default_factory=list)
    frame_info: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.metrics.get("status") == "ok"


def failed_result(error: str, **info: Any) -> SimResult:
    """The record of a run that could not start or ended with a policy failure."""
    return SimResult({"status": "failed", "error": error, "finished": False, "in_lane_pct": 0.0, **info},
                     np.zeros((0, 5)), {})


#: ``decide(probs (3,), log_px or None, state, config) -> (Command, new state)``: turns a
#: policy's answer into a command; :func:`deploy.decision.decide` (the robot driver's rule) by
#: default. The command needs ``action``, ``scale`` and ``reason`` (``unfamiliar`` optional).
DecisionFn = Callable[[np.ndarray, "float | None", Any, Any], "tuple[Any, Any]"]


class Simulation:
    """Drives ``policy`` around ``track`` from arc length ``config.start_s`` (see the module
    docstring).

    ``decide`` (default :func:`deploy.decision.decide`, the robot's rule) with ``decide_config``
    (default ``config.decision``, its ``ood_threshold`` filled from the policy's metadata when
    None) turns each answer into a :class:`~deploy.decision.Command`, starting from
    ``decide_state`` (default a fresh :class:`~deploy.decision.DecisionState`). The policy is asked
    for log P(frame) when it has it and, for a :class:`DecisionConfig`, a threshold is known
    (the driver's rule); with another ``decide_config`` whenever it has it. An answer that is not
    3 probabilities is a :class:`PolicyError`. Use :meth:`run` (start, step until the end,
    close) or drive it yourself: ``start()``, ``while sim.step(): ...``, ``result()``,
    ``close()``.
    """

    def __init__(
        self,
        track: Track,
        policy: SimPolicy,
        latency: Latency | str | float = 0.0,
        config: SimConfig = SimConfig(),
        robot: RobotConfig = RobotConfig(),
        camera: Camera | None = None,
        renderer: Renderer | None = None,
        decide: DecisionFn = decide,
        decide_config: Any = None,
        decide_state: Any = None,
    ) -> None:
        cfg = config
        if cfg.appearance not in ("default", "sample"):
            raise ValueError(f"SimConfig.appearance must be 'default' or 'sample', got {cfg.appearance!r}")
        if track.lane_width < robot.width:
            raise TrackError(f"track {track.name!r}: field 'lane_width' {track.lane_width:g} m is narrower than the "
                             f"robot ({robot.width:g} m)")
        self.track, self.policy, self.config, self.robot = track, policy, cfg, robot
        self.latency = Latency.parse(latency)
        if decide_config is None:
            decide_config = cfg.decision.with_metadata(policy.metadata or {})
        self.decide, self.decide_config = decide, decide_config
        self.initial_state = DecisionState() if decide_state is None else decide_state
        if isinstance(decide_config, DecisionConfig):
            self.use_evidence = policy.has_evidence and decide_config.ood_threshold is not None
            self.prob_tolerance = decide_config.prob_tolerance
        else:
            self.use_evidence, self.prob_tolerance = policy.has_evidence, DecisionConfig().prob_tolerance
        self.render_frames = policy.needs_frame or cfg.record_frames
        self.renderer = renderer if renderer is not None or not self.render_frames else Renderer(track, camera)
        seeds = np.random.SeedSequence(cfg.seed).spawn(3)
        self.rng_frames, self.rng_latency, rng_appearance = (np.random.default_rng(s) for s in seeds)
        cam = self.renderer.camera if self.renderer is not None else camera
        self.appearance = Appearance.sample(rng_appearance, camera=cam) if cfg.appearance == "sample" else Appearance()
        self.info = {"track": track.name, "policy": policy.name, "latency_model": self.latency.describe(),
                     "seed": cfg.seed}
        self.pose = track.pose_at(cfg.start_s % track.length, cfg.start_offset, cfg.start_heading)
        # run limits
        self.dt = cfg.dt
        self.half = track.lane_width / 2
        self.outer = self.half + track.band_width
        self.lost_distance = self.outer + 0.15 if cfg.lost_distance is None else cfg.lost_distance
        self.target = cfg.laps * track.length if cfg.distance is None else float(cfg.distance)
        self.max_time = cfg.max_time or 2.0 * self.target / max(robot.forward_speed, 1e-6)
        self.n_steps = int(math.ceil(self.max_time / self.dt))
        self.worker: PolicyWorker | None = None

    # ----- lifecycle ------------------------------------------------------------------

    def start(self) -> None:
        """Start the policy worker, calibrate a ``measured`` latency, reset the run state."""
        self.worker = PolicyWorker(self.policy, self.config.policy_timeout)
        calibrated = self.latency.seconds
        if self.latency.kind == "measured":
            frame0 = self.renderer.render(self.pose, 0, self.appearance) if self.policy.needs_frame else None
            calibrated = self.latency.factor * calibrate(self.worker, frame0, self.pose, self.config.calibration_calls,
                                                         self.use_evidence)
        self.kinematics = Kinematics(self.robot)
        self.decide_state = self.initial_state
        initial = Command(int(self.config.initial_action), 1.0, "initial", 1.0, False)
        self.clock = DecisionClock(self.latency, calibrated, self.dt, self.config.frame_period, self.rng_latency, initial)
        self.tracker = LaneTracker(self.track, self.pose)
        s0, self.d = self.tracker.update(self.pose[:2])
        max_jump = 3 * self.kinematics.top_speed * self.dt + 0.05
        self.odometer = Odometer(self.track.length, s0, max_jump)
        self.stats = LaneStats(self.half, self.outer)
        self.log = DecisionLog()
        self.frames: list[np.ndarray] = []
        self.frame_info: list[dict[str, Any]] = []
        self.trace = np.zeros((self.n_steps + 1, 5))
        self.k = 0  # steps taken
        self.distance = 0.0
        self.ending: str | None = None  # "lost", "laps" or "time"
        self.lap_time: float | None = None

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()

    def run(self, wall_limit: float | None = None) -> SimResult:
        """The whole run; a policy failure ends it with a failed result naming the policy, and so
        does running longer than ``wall_limit`` real seconds (``metrics["timed_out"]``)."""
        deadline = None if wall_limit is None else time.perf_counter() + wall_limit
        try:
            self.start()
            while self.step():
                if deadline is not None and time.perf_counter() > deadline:
                    return failed_result(f"wall-clock limit of {wall_limit:g} s reached after {self.k * self.dt:.1f} "
                                         f"simulated s", timed_out=True, **self.info)
            return self.result()
        except PolicyError as exc:
            return failed_result(str(exc), **self.info)
        finally:
            self.close()

    # ----- one step -------------------------------------------------------------------

    def step(self) -> bool:
        """Advance one physics step; ``False`` once the run has ended."""
        k, t = self.k, self.k * self.dt
        self.trace[k] = (t, self.pose[0], self.pose[1], self.pose[2], self.d)
        self.clock.apply_due(k)
        if self.clock.decision_due(k):
            self._decide(k, t)
            self.clock.apply_due(k)  # zero latency takes effect in this very step
        self.stats.observe(self.d, self.odometer.progress)
        command = self.clock.command
        self.pose, driven = self.kinematics.move(self.pose, command.action, command.scale, self.dt)
        self.distance += driven
        s, self.d = self.tracker.update(self.pose[:2])
        progress = self.odometer.update(s)
        self.k = k + 1
        if abs(self.d) > self.lost_distance:
            self.ending = "lost"
        elif progress >= self.target:
            self.ending, self.lap_time = "laps", self.k * self.dt
        elif self.k >= self.n_steps:
            self.ending = "time"
        return self.ending is None

    def _decide(self, k: int, t: float) -> None:
        """Render the frame of the current pose, ask the policy, decide, schedule the command."""
        frame = self.renderer.render(self.pose, self.rng_frames, self.appearance) if (
            self.renderer is not None and self.render_frames) else None
        answer, log_px, seconds = self.worker.ask(frame if self.policy.needs_frame else None, self.pose,
                                                  self.use_evidence)
        try:
            probs = check_probs(answer, self.prob_tolerance)
            command, self.decide_state = self.decide(probs, log_px, self.decide_state, self.decide_config)
        except InvalidPolicyOutput as exc:
            raise PolicyError(f"policy {self.policy.name!r}: {exc}") from None
        effect = self.clock.schedule(k, command, seconds)
        self.log.add(t, effect * self.dt, probs, command, log_px, seconds)
        every = max(1, self.config.record_every)
        if self.config.record_frames and frame is not None and (len(self.log) - 1) % every == 0:
            self.frames.append(frame)
            self.frame_info.append({"t": t, "pose": self.pose.tolist(), "probs": probs.tolist(),
                                    "action": command.action, "applied": self.clock.command.action,
                                    "d": float(self.d)})

    # ----- the record -----------------------------------------------------------------

    def result(self) -> SimResult:
        """Metrics, trace and decisions of the steps taken so far."""
        steps, stats, progress = self.k, self.stats, self.odometer.progress
        elapsed = steps * self.dt
        self.trace[steps] = (elapsed, self.pose[0], self.pose[1], self.pose[2], self.d)
        reached = self.ending == "laps"
        denom_steps = steps if reached else self.n_steps  # lost / timed-out runs: the rest counts as out of the lane
        length = self.track.length
        metrics = {
            "status": "ok",
            **self.info,
            "finished": bool(reached and stats.off_events == 0),
            "in_lane_pct": 100.0 * stats.in_lane / denom_steps,
            "on_marking_pct": 100.0 * stats.on_mark / denom_steps,
            "laps": float(max(progress, 0.0) / length),
            "laps_completed": int(max(progress, 0.0) // length),
            "distance_m": self.distance,
            "progress_m": progress,
            "off_lane_events": stats.off_events,
            "first_off_lane_at_m": stats.first_off_at,
            "lost": self.ending == "lost",
            "lap_time_s": None if self.lap_time is None else round(self.lap_time, 6),
            "sim_time_s": elapsed,
            "time_limit_s": self.max_time,
            **self.log.summary(elapsed),
            "track_length_m": length,
            "config": asdict(self.config),
            "decision_rule": (asdict(self.decide_config) if isinstance(self.decide_config, DecisionConfig)
                              else getattr(self.decide, "__name__", str(self.decide))),
            "robot": asdict(self.robot),
        }
        return SimResult(metrics, self.trace[: steps + 1], self.log.arrays(), self.frames, self.frame_info)


def simulate(
    track: Track,
    policy: SimPolicy,
    latency: Latency | str | float = 0.0,
    config: SimConfig = SimConfig(),
    robot: RobotConfig = RobotConfig(),
    camera: Camera | None = None,
    renderer: Renderer | None = None,
) -> SimResult:
    """Drive ``policy`` around ``track`` from arc length ``config.start_s``; policy failures end the run with a
    failed result (``metrics["status"] == "failed"`` and ``metrics["error"]``)."""
    return Simulation(track, policy, latency, config, robot, camera, renderer).run()


def run_safe(track: Track, policy: str | SimPolicy, latency: Any = 0.0, **kw: Any) -> SimResult:
    """:func:`simulate` that never raises for a bad policy: load failures become failed results."""
    try:
        pol = load_sim_policy(policy, track)
    except PolicyError as exc:
        return failed_result(str(exc), track=track.name, policy=str(policy))
    return simulate(track, pol, latency, **kw)
