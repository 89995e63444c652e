"""Driving the NXT brick: two motors directly, or one command byte per action to a brick program.

Actions are ``0 = UP`` (both motors at the forward power), ``1 = LEFT`` and ``2 = RIGHT`` (a
differential turn: the inner wheel at ``inner_ratio`` and the outer wheel at ``outer_ratio``
of the turn power). Every drive is thread-safe (the safety watchdog may call ``stop`` from its
own thread) and ``close`` always turns the motors off before releasing the brick.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

from deploy.spec import LEFT, RIGHT, UP

PORT_NAMES = ("A", "B", "C")


def port_name(name: str) -> str:
    """``name`` as an NXT output port letter (``A``/``B``/``C``, any case), else ``ValueError``."""
    letter = str(name).strip().upper()
    if letter not in PORT_NAMES:
        raise ValueError(f"motor port must be A, B or C, got {name!r}")
    return letter


@dataclass(frozen=True)
class MotorConfig:
    """Motor wiring and powers (NXT power units, -100..100); validated on construction."""

    left_port: str = "B"
    right_port: str = "C"
    forward_power: int = 60
    turn_power: int = 60
    inner_ratio: float = 2.0 / 3.0
    outer_ratio: float = 1.0
    reverse: bool = False  # motors mounted so that positive power drives backwards
    brake_on_stop: bool = False  # False: coast (motor idle, as nxt's Motor.idle); True: brake

    def __post_init__(self) -> None:
        object.__setattr__(self, "left_port", port_name(self.left_port))
        object.__setattr__(self, "right_port", port_name(self.right_port))
        if self.left_port == self.right_port:
            raise ValueError(f"left and right motor ports are both {self.left_port!r}")
        for name in ("forward_power", "turn_power"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not -100 <= v <= 100:
                raise ValueError(f"{name} must be an integer power in -100..100, got {v!r}")
        for name in ("inner_ratio", "outer_ratio"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not -1.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a share of the turn power in [-1, 1], got {v!r}")

    def powers(self, action: int, scale: float = 1.0) -> tuple[int, int]:
        """``(left, right)`` integer powers for ``action`` scaled by ``scale`` (0 = stopped)."""
        if action == UP:
            left = right = float(self.forward_power)
        elif action == LEFT:
            left, right = self.turn_power * self.inner_ratio, self.turn_power * self.outer_ratio
        elif action == RIGHT:
            left, right = self.turn_power * self.outer_ratio, self.turn_power * self.inner_ratio
        else:
            raise ValueError(f"action must be 0 (UP), 1 (LEFT) or 2 (RIGHT), got {action!r}")
        sign = -1.0 if self.reverse else 1.0
        clip = lambda v: int(max(-100, min(100, round(sign * v * scale))))  # noqa: E731
        return clip(left), clip(right)


class Drive:
    """Base drive: ``send(action, scale)``, ``stop()``, ``close()``; keeps a command history."""

    #: an unchanged command is sent again after this many seconds (keeps the link checked)
    resend_s: float = 1.0

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.history: list[tuple] = []
        self.moving = False
        self.last: tuple | None = None
        self.last_sent = 0.0

    def send(self, action: int, scale: float = 1.0) -> None:
        """Drive with ``action`` at ``scale`` x the configured powers; repeats are not resent
        unless ``resend_s`` passed."""
        with self.lock:
            cmd = self._command(action, scale)
            now = time.monotonic()
            if cmd != self.last or now - self.last_sent > self.resend_s:
                self._apply(cmd)
                self.last, self.last_sent = cmd, now
            self.moving = scale > 0

    def stop(self) -> None:
        """Motors off now (always sent, even if already stopped)."""
        with self.lock:
            self._stop()
            self.last = None
            self.moving = False

    def close(self) -> None:
        """Motors off, then release the brick; a failing stop is re-raised after the release."""
        try:
            self.stop()
        finally:
            self._release()

    def _command(self, action: int, scale: float) -> tuple:
        raise NotImplementedError

    def _apply(self, cmd: tuple) -> None:
        self.history.append(cmd)

    def _stop(self) -> None:
        self.history.append(("stop",))

    def _release(self) -> None:
        pass


class NullDrive(Drive):
    """``--dry-run``: computes the motor powers, sends nothing."""

    def __init__(self, config: MotorConfig | None = None) -> None:
        super().__init__()
        self.config = config or MotorConfig()

    def _command(self, action: int, scale: float) -> tuple:
        return ("powers", *self.config.powers(action, scale))


def _port(name: str):
    import nxt.motor

    try:
        return nxt.motor.Port[name.upper()]
    except KeyError:
        raise ValueError(f"motor port must be A, B or C, got {name!r}") from None  # nxt without this port


class MotorDrive(Drive):
    """Direct motor control with NXT ``SETOUTPUTSTATE`` commands (no reply, low latency)."""

    def __init__(self, brick: Any, config: MotorConfig | None = None) -> None:
        super().__init__()
        import nxt.motor as m

        self.m = m
        self.brick = brick
        self.config = config or MotorConfig()
        self.ports = (_port(self.config.left_port), _port(self.config.right_port))
        if self.ports[0] == self.ports[1]:
            raise ValueError(f"left and right motor ports are both {self.config.left_port!r}")

    def _command(self, action: int, scale: float) -> tuple:
        return ("powers", *self.config.powers(action, scale))

    def _run(self, port, power: int) -> None:
        m = self.m
        if power == 0:
            self._off(port)
            return
        self.brick.set_output_state(
            port, power, m.Mode.ON, m.RegulationMode.IDLE, 0, m.RunState.RUNNING, m.LIMIT_RUN_FOREVER
        )

    def _off(self, port) -> None:
        m = self.m
        if self.config.brake_on_stop:
            self.brick.set_output_state(
                port, 0, m.Mode.ON | m.Mode.BRAKE | m.Mode.REGULATED, m.RegulationMode.SPEED, 0,
                m.RunState.RUNNING, m.LIMIT_RUN_FOREVER,
            )
        else:
            self.brick.set_output_state(port, 0, m.Mode.IDLE, m.RegulationMode.IDLE, 0, m.RunState.IDLE, 0)

    def _apply(self, cmd: tuple) -> None:
        super()._apply(cmd)
        self._run(self.ports[0], cmd[1])
        self._run(self.ports[1], cmd[2])

    def _stop(self) -> None:
        super()._stop()
        first_error: BaseException | None = None
        for port in self.ports:  # try every port whatever the one before raised (KeyboardInterrupt too)
            try:
                self._off(port)
            except BaseException as exc:  # noqa: BLE001 - re-raised once every port was tried
                first_error = first_error or exc
        if first_error is not None:
            raise first_error

    def _release(self) -> None:
        self.brick.close()


class MailboxDrive(MotorDrive):
    """The original program's protocol: one byte per action written to a brick mailbox.

    ``codes`` holds the bytes for UP, LEFT, RIGHT and STOP. A scale below 1 cannot be
    expressed in this protocol: scale 0 sends STOP, anything else the action byte. ``stop``
    sends STOP and also turns the motors off directly, in case the brick program is gone.
    """

    def __init__(self, brick: Any, config: MotorConfig | None = None, inbox: int = 1,
                 codes: bytes = b"\x00\x01\x02\x03") -> None:
        super().__init__(brick, config)
        if len(codes) != 4:
            raise ValueError(f"mailbox codes need 4 bytes (UP, LEFT, RIGHT, STOP), got {codes!r}")
        if not 0 <= inbox <= 19:
            raise ValueError(f"mailbox inbox must be 0..19, got {inbox}")
        self.inbox = inbox
        self.codes = codes

    def _command(self, action: int, scale: float) -> tuple:
        if action not in (UP, LEFT, RIGHT):
            raise ValueError(f"action must be 0, 1 or 2, got {action!r}")
        return ("byte", self.codes[3] if scale <= 0 else self.codes[action])

    def _apply(self, cmd: tuple) -> None:
        self.history.append(cmd)
        self.brick.message_write(self.inbox, bytes([cmd[1]]))

    def _stop(self) -> None:
        self.history.append(("stop",))
        try:
            self.brick.message_write(self.inbox, bytes([self.codes[3]]))
        finally:
            MotorDrive._stop(self)


def find_brick(backends: list | None = None, name: str | None = None, host: str | None = None, **filters):
    """The first brick found by ``nxt.locator.find`` (USB and Bluetooth by default)."""
    import nxt.locator

    return nxt.locator.find(backends=backends, name=name, host=host, **filters)
