"""The web view's control (modes, manual commands, deadman, motor gate) and recorder, on the fake brick."""

import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_deploy_brick import connect, decode  # noqa: E402

from deploy.brick import MotorConfig, MotorDrive  # noqa: E402
from deploy.catalog import CatalogWriteError, read_catalog  # noqa: E402
from deploy.decision import Command  # noqa: E402
from deploy.web_control import ControlError, ModeConflict, WebControl  # noqa: E402
from deploy.web_recorder import WebRecorder  # noqa: E402

POLICY_RIGHT = Command(action=2, scale=1.0, reason="confident", confidence=0.8, unfamiliar=False)


def control(deadman: float = 0.4, mode: str = "stopped"):
    brick, sock = connect()
    return WebControl(MotorDrive(brick, MotorConfig()), deadman, mode), sock


def last(sock) -> dict[int, int]:
    out = {}
    for d in map(decode, sock.sent):
        if d["op"] == "out":
            out[d["port"]] = d["power"]
    return out


def test_modes_decide_what_the_driver_sends() -> None:
    c, sock = control()
    stopped = c.command(POLICY_RIGHT)
    assert (stopped.scale, stopped.reason, stopped.action) == (0.0, "stopped", 2)
    c.set_mode("auto")
    assert c.command(POLICY_RIGHT) == POLICY_RIGHT
    c.set_mode("manual")
    held = c.command(POLICY_RIGHT)
    assert (held.scale, held.reason) == (0.0, "manual")  # manual starts from STOP
    c.drive_command("left")
    assert last(sock) == {1: 40, 2: 60}  # sent at once, not at the next decision
    left = c.command(POLICY_RIGHT)
    assert (left.action, left.scale, left.reason, left.confidence) == (1, 1.0, "manual", 0.8)
    assert c.decided == POLICY_RIGHT  # the policy's own command stays visible


def test_stop_works_in_every_mode_and_driving_needs_manual() -> None:
    c, sock = control(mode="auto")
    with pytest.raises(ModeConflict, match="needs manual mode"):
        c.drive_command("left")
    assert last(sock) == {}  # refused: nothing sent
    c.drive.send(0, 1.0)
    assert last(sock) == {1: 60, 2: 60}
    c.drive_command("stop")
    assert c.mode == "stopped" and last(sock) == {1: 0, 2: 0}
    with pytest.raises(ControlError, match="command must be one of"):
        c.drive_command("fly")
    with pytest.raises(ControlError, match="mode must be one of"):
        c.set_mode("turbo")


def test_gate_keeps_a_stale_command_from_restarting_the_motors() -> None:
    c, sock = control(mode="manual")
    c.drive_command("up")
    decided = c.command(POLICY_RIGHT)  # the driver decided UP ...
    c.drive_command("stop")  # ... the person pressed STOP before it was sent
    c.drive.send(decided.action, decided.scale)
    assert last(sock) == {1: 0, 2: 0}
    assert c.drive.command == "STOP" and c.drive.powers == (0, 0)


def test_deadman_stops_the_motors_when_the_page_goes_quiet() -> None:
    c, sock = control(deadman=0.2, mode="manual")
    c.start()
    try:
        c.drive_command("right")
        for _ in range(6):  # heartbeats keep it driving
            time.sleep(0.05)
            c.heartbeat()
        assert last(sock) == {1: 60, 2: 40} and c.deadman_trips == 0
        quiet = time.monotonic()
        while last(sock) != {1: 0, 2: 0} and time.monotonic() - quiet < 2.0:
            time.sleep(0.005)
        waited = time.monotonic() - quiet
        assert last(sock) == {1: 0, 2: 0} and c.deadman_trips == 1
        assert 0.2 <= waited < 0.5, waited
        assert c.manual == "stop" and c.command(POLICY_RIGHT).scale == 0.0
        c.heartbeat()  # a heartbeat alone does not drive again: a key press is needed
        assert c.command(POLICY_RIGHT).scale == 0.0
    finally:
        c.stop()


def test_closed_drive_sends_nothing() -> None:
    c, sock = control(mode="manual")
    c.drive.close()
    assert sock.closed
    n = len(sock.sent)
    c.drive_command("left")
    c.drive.stop()
    assert len(sock.sent) == n


class Frame:
    def __init__(self, value: int) -> None:
        self.raw = np.full((90, 160, 3), value, np.uint8)


def row(action: str = "LEFT", scale: float = 1.0, reason: str = "manual") -> dict:
    return {"action": action, "scale": scale, "reason": reason, "t": time.time()}


def test_recorder_saves_manual_driving_only(tmp_path: Path) -> None:
    rec = WebRecorder(tmp_path, fps=1000.0, durable=False)
    rec.on_decision(row(), Frame(1))  # not recording yet
    session = rec.start("s1")
    assert session == tmp_path / "s1"
    rec.on_decision(row("RIGHT", 1.0, "confident"), Frame(2))  # autopilot: not saved
    rec.on_decision(row("UP", 0.0, "manual"), Frame(3))  # manual STOP: not saved
    assert not rec.saving
    rec.on_decision(row("LEFT"), Frame(4))
    time.sleep(0.002)
    rec.on_decision(row("UP"), Frame(5))
    assert rec.saving and rec.status()["frames_recorded"] == 2
    rec.stop()
    frames, labels, report = read_catalog(session)
    assert labels.tolist() == [1, 0] and frames.shape == (2, 45, 80, 3) and not report.skipped
    assert int(frames[0, 0, 0, 0]) == 4 and int(frames[1, 0, 0, 0]) == 5
    with pytest.raises(ValueError, match="plain folder name"):
        rec.start("../outside")


def test_recorder_rate_limit_and_exclusion(tmp_path: Path) -> None:
    rec = WebRecorder(tmp_path, fps=5.0, durable=False)
    rec.start("s")
    for i in range(10):  # 10 decisions in ~0.1 s at 5 fps: one frame
        rec.on_decision(row(), Frame(i))
        time.sleep(0.01)
    assert rec.frames == 1
    assert rec.exclude_recent(5.0) == (0, 0)
    rec.stop()
    frames, _, report = read_catalog(tmp_path / "s")
    assert len(frames) == 0 and report.excluded == 1


def test_recorder_write_failure_stops_recording_cleanly(tmp_path: Path, monkeypatch) -> None:
    rec = WebRecorder(tmp_path, fps=1000.0, durable=False)
    rec.start("s")
    rec.on_decision(row(), Frame(1))

    def full(*args, **kwargs):
        raise CatalogWriteError("disk full")

    monkeypatch.setattr(rec.writer, "append", full)
    time.sleep(0.002)
    rec.on_decision(row(), Frame(2))
    status = rec.status()
    assert not status["recording"] and "cannot write: disk full" in status["record_error"]
    frames, _, _ = read_catalog(tmp_path / "s")
    assert len(frames) == 1  # the frame flushed before stays
