"""Who drives in the web view: the mode, the manual command, the deadman and the motor gate.

:class:`WebControl` is shared by three threads: the web server's (requests from the page), the
driver's (its ``command_source`` hook, :meth:`WebControl.command`) and a deadman watchdog's.

Modes (:data:`MODES`):

* ``stopped`` -- the motors are held off; the policy still runs and is shown. The start mode
  (unless ``--start-mode``), and what STOP does in autopilot.
* ``manual`` -- the page's command (``up``/``left``/``right``, or ``stop``) is sent, and held
  until the next one, as in ``deploy.record``. Deadman: when neither a heartbeat nor a command
  came for ``deadman_s`` seconds, the command falls back to ``stop`` and the watchdog thread
  turns the motors off itself (a stalled decision loop cannot keep them running); a new key
  press is needed to move again.
* ``auto`` -- the policy's command, as decided by :func:`deploy.decision.decide`.

:class:`GatedDrive` wraps the real drive: a command passes the control's lock and is cut to
scale 0 whenever the control says nothing may move, so a command the driver decided an instant
before a STOP (or a deadman trip) cannot start the motors again after it; once closed it sends
nothing.
"""

from __future__ import annotations

import threading
from dataclasses import replace

from deploy.decision import Command
from deploy.driver import Watchdog
from deploy.spec import LABEL_NAMES

MODES = ("stopped", "manual", "auto")
MANUAL_COMMANDS = (*LABEL_NAMES, "stop")  # up, left, right, stop


class ControlError(ValueError):
    """A request the control refuses: an unknown mode or command."""


class ModeConflict(ControlError):
    """A request that the current mode does not allow (driving by hand outside manual mode)."""


class GatedDrive:
    """The drive the driver gets: ``send``/``stop``/``close`` of ``inner`` behind ``control``'s lock.

    ``powers`` is ``(left, right)`` as last commanded (``(0, 0)`` when stopped); ``command`` the
    action name sent (``UP``/``LEFT``/``RIGHT``) or ``STOP``. Other attributes come from ``inner``.
    """

    def __init__(self, inner, control: "WebControl") -> None:
        self.inner = inner
        self.control = control
        self.closed = False
        self.powers: tuple[int, int] = (0, 0)
        self.command = "STOP"

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    @property
    def moving(self) -> bool:
        return self.inner.moving

    def send(self, action: int, scale: float = 1.0) -> None:
        with self.control.lock:
            if self.closed:
                return
            if not self.control.may_move():
                scale = 0.0
            self.inner.send(action, scale)
            config = getattr(self.inner, "config", None)
            self.powers = config.powers(action, scale) if config is not None else (0, 0)
            self.command = LABEL_NAMES[action].upper() if scale > 0 else "STOP"

    def stop(self) -> None:
        with self.control.lock:
            if self.closed:
                return
            self.powers, self.command = (0, 0), "STOP"
            self.inner.stop()

    def close(self) -> None:
        """Motors off and the brick released (the driver's shutdown calls this); nothing is sent after."""
        with self.control.lock:
            self.closed = True
            self.powers, self.command = (0, 0), "STOP"
            self.inner.close()


class WebControl:
    """Mode, manual command and deadman for the web view around ``drive`` (see the module doc)."""

    def __init__(self, drive, deadman_s: float = 0.4, start_mode: str = "stopped") -> None:
        if start_mode not in MODES:
            raise ControlError(f"mode must be one of {MODES}, got {start_mode!r}")
        if not deadman_s > 0:
            raise ControlError(f"deadman_s must be positive, got {deadman_s!r}")
        self.lock = threading.RLock()
        self.mode = start_mode
        self.manual = "stop"
        self.deadman_s = deadman_s
        self.deadman_trips = 0
        self.decided: Command | None = None  # the policy's last command, before any override
        self.drive = GatedDrive(drive, self)
        self.watchdog = Watchdog(deadman_s, self._on_deadman)

    def start(self) -> "WebControl":
        self.watchdog.start()
        return self

    def stop(self) -> None:
        self.watchdog.stop()

    def may_move(self) -> bool:
        """True when the current mode lets a command drive (call with the lock held)."""
        return self.mode == "auto" or (self.mode == "manual" and self.manual != "stop")

    # ------------------------------------------------------------ the driver's hook
    def command(self, decided: Command) -> Command:
        """The driver's ``command_source``: the policy's command in auto, else the manual one
        (reason ``manual``) or motors off (scale 0, reason ``manual`` or ``stopped``)."""
        with self.lock:
            self.decided = decided
            mode, manual = self.mode, self.manual
        if mode == "auto":
            return decided
        if mode == "manual" and manual != "stop":
            return replace(decided, action=LABEL_NAMES.index(manual), scale=1.0, reason="manual")
        return replace(decided, scale=0.0, reason="manual" if mode == "manual" else "stopped")

    # ------------------------------------------------------------ requests from the page
    def set_mode(self, mode: str) -> None:
        """Switch mode; leaving autopilot or entering manual starts from STOP (motors off now)."""
        if mode not in MODES:
            raise ControlError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        with self.lock:
            self.mode = mode
            self.manual = "stop"
            if mode != "auto":
                self.drive.stop()

    def drive_command(self, name: str) -> None:
        """``up``/``left``/``right`` (manual mode only) drive at once; ``stop`` stops in every
        mode (in autopilot it switches to ``stopped``). Refreshes the deadman."""
        if name not in MANUAL_COMMANDS:
            raise ControlError(f"command must be one of {', '.join(MANUAL_COMMANDS)}, got {name!r}")
        with self.lock:
            if name == "stop":
                if self.mode == "auto":
                    self.mode = "stopped"
                self.manual = "stop"
                self.drive.stop()
                return
            if self.mode != "manual":
                raise ModeConflict(f"driving by hand needs manual mode (the mode is {self.mode})")
            self.manual = name
            self.watchdog.feed()
            self.drive.send(LABEL_NAMES.index(name), 1.0)

    def heartbeat(self) -> None:
        """The page is alive: restart the deadman's count."""
        with self.lock:
            if self.mode == "manual":
                self.watchdog.feed()

    def _on_deadman(self) -> None:
        with self.lock:
            if self.mode != "manual" or self.manual == "stop":
                return
            self.manual = "stop"
            self.deadman_trips += 1
            self.drive.stop()
