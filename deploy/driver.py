"""The decision loop: latest frame -> policy -> :func:`deploy.decision.decide` -> command.

Per decision: take the newest camera frame, run the policy on it (with log P(frame) when an
OOD threshold is known), let :func:`~deploy.decision.decide` turn the probabilities into an
action and a power scale (argmax, confidence floor, OOD gate with patience -- the same rule the
simulator uses), send the command (it holds until the next one) and log the row.

Stops (motors off, brick released, :class:`~deploy.spec.ExitCode` returned) on: quit key,
SIGINT/SIGTERM (checked between decisions; a command is never sent after the signal; a second
one interrupts a hung policy at once), any exception, a policy answer that is not 3
probabilities, the camera giving no fresh frame for ``camera_timeout`` s, the end of a replay.
A watchdog thread turns the motors off when no fresh decision came for ``decision_timeout`` s
(a slow or hung policy); the next decision drives again.

Hooks for a front end that runs this loop (the web view, :mod:`deploy.web`): ``command_source``
may replace the decided command before it is sent (manual driving; the row logs what was sent),
``on_decision(row, frame)`` sees every decision, and :meth:`Driver.request_stop` ends the loop
from another thread like the quit key does. The shutdown itself runs with
signals deferred (:mod:`deploy.shutdown`) and tries every motor port whatever raises.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from deploy.decision import Command, DecisionConfig, DecisionState, InvalidPolicyOutput, decide
from deploy.decision_log import DecisionLog
from deploy.shutdown import signals_deferred
from deploy.spec import ACTIONS, ExitCode


@dataclass(frozen=True)
class SafetyConfig:
    """The loop's limits (seconds) and the decision rule's settings (:class:`DecisionConfig`).

    ``decision.ood_threshold`` None: the policy metadata's ``ood_threshold`` is used.
    """

    camera_timeout: float = 1.0  # no fresh frame for this long: stop and exit CAMERA_STALLED
    decision_timeout: float = 0.5  # no fresh decision for this long: motors off until the next (0 = off)
    max_decisions: int = 0  # 0 = unlimited
    decision: DecisionConfig = field(default_factory=DecisionConfig)

    def __post_init__(self) -> None:
        for name in ("camera_timeout", "decision_timeout"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (name == "camera_timeout" and v == 0):
                raise ValueError(f"{name} must be a {'positive' if name == 'camera_timeout' else 'non-negative'} "
                                 f"number of seconds, got {v!r}")
        if isinstance(self.max_decisions, bool) or not isinstance(self.max_decisions, int) or self.max_decisions < 0:
            raise ValueError(f"max_decisions must be an integer >= 0, got {self.max_decisions!r}")
        if not isinstance(self.decision, DecisionConfig):
            raise ValueError(f"decision must be a DecisionConfig, got {type(self.decision).__name__}")


class Watchdog:
    """Calls ``on_timeout`` once when ``feed`` was not called for ``timeout`` seconds."""

    def __init__(self, timeout: float, on_timeout: Callable[[], None], period: float = 0.01) -> None:
        self.timeout = timeout
        self.on_timeout = on_timeout
        self.period = period
        self.last = time.monotonic()
        self.fired = 0
        self.armed = False
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="watchdog", daemon=True)

    def start(self) -> "Watchdog":
        if self.timeout > 0:
            self._thread.start()
        return self

    def feed(self) -> None:
        self.last = time.monotonic()
        self.armed = True

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            if self.armed and time.monotonic() - self.last > self.timeout:
                self.armed = False
                self.fired += 1
                try:
                    self.on_timeout()
                except BaseException as exc:  # the main loop reports it
                    self.error = exc

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)


class Driver:
    """Runs the loop over ``camera`` (:class:`deploy.camera.Camera`), ``policy`` (``predict``),
    ``drive`` (:mod:`deploy.brick`); ``overlay`` (optional :class:`OverlaySink`) and ``keys``
    (optional callable returning key names) may ask to quit. ``command_source`` (optional callable
    ``Command -> Command``) gets each decided command and returns the one to send; ``on_decision``
    (optional callable ``(row, frame)``) is called after each decision was sent and logged.
    """

    def __init__(self, camera, policy, drive, log: DecisionLog | None = None, safety: SafetyConfig | None = None,
                 overlay=None, keys: Callable[[], list[str]] | None = None, on_decision=None,
                 command_source: Callable[[Command], Command] | None = None) -> None:
        self.camera = camera
        self.policy = policy
        self.drive = drive
        self.log = log or DecisionLog(None)
        self.safety = safety or SafetyConfig()
        self.overlay = overlay
        self.keys = keys
        self.on_decision = on_decision
        self.command_source = command_source
        self.stop_request: str | None = None
        self.stop_code = ExitCode.OK
        self.signal_code: ExitCode | None = None
        self.reason = ""
        self.decisions = 0
        self.agree = 0
        self.labelled = 0
        self.flagged = 0
        self.config = self.safety.decision.with_metadata(getattr(policy, "metadata", {}) or {})
        self.state = DecisionState()
        self.use_evidence = self.config.ood_threshold is not None and hasattr(policy, "predict_with_evidence")
        self._stopping = False
        self._raised = False

    def request_stop(self, reason: str = "stop requested", code: ExitCode = ExitCode.OK) -> None:
        """Ask the loop to end from any thread (checked between decisions, like the quit key); the
        run returns ``code`` with the motors off. The first request wins."""
        if self.stop_request is None:
            self.stop_code, self.stop_request = code, reason

    @property
    def ood_threshold(self) -> float | None:
        return self.config.ood_threshold

    # ---------------------------------------------------------------- signals
    def _on_signal(self, signum, _frame) -> None:
        if self.signal_code is None:
            self.signal_code = ExitCode.SIGINT if signum == signal.SIGINT else ExitCode.SIGTERM
        elif not (self._stopping or self._raised):  # second signal: leave a hung decision now (once)
            self._raised = True
            raise KeyboardInterrupt

    def _install_signals(self) -> dict:
        saved = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                saved[sig] = signal.signal(sig, self._on_signal)
        return saved

    # ---------------------------------------------------------------- loop
    def _predict(self, frame) -> tuple[np.ndarray, float | None]:
        log_px = None
        try:
            if self.use_evidence:  # one pass gives the posterior and log P(frame)
                probs, evidence = self.policy.predict_with_evidence(frame.image[None])
                log_px = None if evidence is None else float(np.asarray(evidence, dtype=np.float64).reshape(-1)[0])
            else:
                probs = self.policy.predict(frame.image[None])
        except Exception as exc:
            raise PolicyError(f"policy raised {type(exc).__name__}: {exc}") from exc
        return probs, log_px

    def decide(self, frame) -> dict:
        """One decision on ``frame``; returns the log row (the command is sent unless a signal came)."""
        t0 = time.perf_counter()
        probs, log_px = self._predict(frame)
        t1 = time.perf_counter()
        try:
            command, self.state = decide(probs, log_px, self.state, self.config)
        except InvalidPolicyOutput as exc:
            raise PolicyError(str(exc)) from exc
        self.flagged += command.unfamiliar
        if self.command_source is not None:
            command = self.command_source(command)
        if self.signal_code is not None:
            raise _Interrupted
        try:
            self.drive.send(command.action, command.scale)
        except Exception as exc:
            raise BrickError(f"{type(exc).__name__}: {exc}") from exc
        t2 = time.perf_counter()
        p = np.asarray(probs, dtype=np.float64).reshape(-1)
        return {
            "t": time.time(), "frame": frame.seq,
            "p_up": float(p[0]), "p_left": float(p[1]), "p_right": float(p[2]),
            "action": command.name, "scale": command.scale, "reason": command.reason,
            "log_px": log_px, "unfamiliar": command.unfamiliar,
            "latency_ms": (t2 - t0) * 1e3, "policy_ms": (t1 - t0) * 1e3,
            "frame_age_ms": max(0.0, (time.monotonic() - frame.t) * 1e3 - (t2 - t0) * 1e3),
            "label": ACTIONS[frame.label] if frame.label is not None else "",
        }

    def _loop(self, watchdog: Watchdog) -> ExitCode:
        last_frame = time.monotonic()
        while True:
            if self.signal_code is not None:
                self.reason = f"signal ({self.signal_code.name})"
                return self.signal_code
            if self.stop_request is not None:
                self.reason = self.stop_request
                return self.stop_code
            if watchdog.error is not None:
                self.reason = f"watchdog could not stop the motors: {watchdog.error!r}"
                return ExitCode.BRICK_LOST
            frame = self.camera.latest(timeout=0.02)
            now = time.monotonic()
            if frame is None:
                if self.camera.finished.is_set():
                    if self.camera.error is not None:
                        self.reason = f"camera failed: {self.camera.error!r}"
                        return ExitCode.CAMERA_STALLED
                    if getattr(self.camera.source, "finite", False):
                        self.reason = "end of replay"
                        return ExitCode.OK
                if now - last_frame > self.safety.camera_timeout:
                    self.reason = f"no fresh camera frame for {now - last_frame:.2f} s"
                    return ExitCode.CAMERA_STALLED
                continue
            last_frame = now
            try:
                row = self.decide(frame)
            except _Interrupted:
                continue
            watchdog.feed()
            self.decisions += 1
            if row["label"]:
                self.labelled += 1
                self.agree += row["label"] == row["action"]
            self.log.write(row)
            if self.on_decision is not None:
                self.on_decision(row, frame)
            if self._quit_requested(row, frame):
                self.reason = "quit key"
                return ExitCode.OK
            if self.safety.max_decisions and self.decisions >= self.safety.max_decisions:
                self.reason = "max decisions reached"
                return ExitCode.OK

    def _quit_requested(self, row: dict, frame) -> bool:
        names: list[str] = []
        if self.overlay is not None:
            from deploy.keys import decode_cv2
            from deploy.overlay import draw_overlay

            probs = (row["p_up"], row["p_left"], row["p_right"])
            code = self.overlay.show(draw_overlay(frame.raw, probs, ACTIONS.index(row["action"])))
            names.append(decode_cv2(code) or "")
        if self.keys is not None:
            names += self.keys()
        return any(n in ("q", "esc") for n in names)

    def run(self) -> ExitCode:
        """Run until a stop condition; motors are off and the brick released on every path."""
        code = ExitCode.ERROR
        saved: dict = {}
        watchdog = Watchdog(self.safety.decision_timeout, self.drive.stop)
        try:
            saved = self._install_signals()
            watchdog.start()
            code = self._loop_guarded(watchdog)
        except KeyboardInterrupt:
            code, self.reason = ExitCode.SIGINT, "interrupted"
        finally:
            self._stopping = True  # from here on a signal is recorded, never raised
            code = self._shutdown(code, watchdog)
            for sig, handler in saved.items():
                signal.signal(sig, handler)
        return code

    def _loop_guarded(self, watchdog: Watchdog) -> ExitCode:
        try:
            return self._loop(watchdog)
        except BrickError as exc:
            self.reason = f"brick command failed: {exc}"
            return ExitCode.BRICK_LOST
        except PolicyError as exc:
            self.reason = str(exc)
            return ExitCode.POLICY_FAILED
        except Exception as exc:
            self.reason = f"{type(exc).__name__}: {exc}"
            return ExitCode.ERROR

    def _shutdown(self, code: ExitCode, watchdog: Watchdog) -> ExitCode:
        """Motors off first (every port, signals deferred), then the watchdog, camera, log, overlay."""
        with signals_deferred():
            try:
                self.drive.close()
            except BaseException as exc:  # noqa: BLE001 - every path must reach the exit code
                self.reason += f"; motors-off failed: {exc!r}"
                if code in (ExitCode.OK, ExitCode.ERROR, ExitCode.POLICY_FAILED):
                    code = ExitCode.BRICK_LOST
            for closer in (watchdog.stop, self.camera.stop, self.log.close, getattr(self.overlay, "close", None)):
                if closer is not None:
                    try:
                        closer()
                    except BaseException:  # noqa: BLE001 - the motors are off; nothing else may stop the exit
                        pass
        return code


class _Interrupted(Exception):
    """A signal arrived during the decision: the command is not sent."""


class PolicyError(RuntimeError):
    """The policy raised or returned something that is not 3 probabilities."""


class BrickError(RuntimeError):
    """A drive command failed (brick disconnected, link error)."""
