"""Decision loop fault injection: every path ends with motors off and a meaningful exit code."""

import json
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import nxt.locator

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_deploy_brick import assert_motors_off, decode, outputs  # noqa: E402
from test_deploy_camera import FakeSource  # noqa: E402
from test_deploy_support import SHARED, write_policies  # noqa: E402

from deploy import drive as drive_cli  # noqa: E402
from deploy.brick import MotorConfig, MotorDrive  # noqa: E402
from deploy.camera import Camera  # noqa: E402
from deploy.decision import DecisionConfig  # noqa: E402
from deploy.decision_log import DecisionLog  # noqa: E402
from deploy.driver import Driver, SafetyConfig  # noqa: E402
from deploy.fake_nxt import FakeBackend, FakeSock  # noqa: E402
from deploy.spec import ExitCode  # noqa: E402


class FakePolicy:
    runtime = "fake"
    metadata: dict = {}

    def __init__(self, probs=(0.7, 0.2, 0.1), raise_at: int | None = None, sleep_at: dict | None = None,
                 on_call=None) -> None:
        self.probs = np.array(probs)
        self.calls = 0
        self.raise_at = raise_at
        self.sleep_at = sleep_at or {}
        self.on_call = on_call

    def predict(self, frames: np.ndarray) -> np.ndarray:
        assert frames.shape == (1, 45, 80, 3) and frames.dtype == np.uint8
        self.calls += 1
        if self.on_call:
            self.on_call(self.calls)
        if self.calls == self.raise_at:
            raise RuntimeError("policy exploded")
        time.sleep(self.sleep_at.get(self.calls, 0.0))
        return self.probs[None]


def make(policy, source=None, safety=None, log=None, sock=None):
    sock = sock or FakeSock()
    brick = nxt.locator.find(backends=[FakeBackend(sock)], config=None)
    camera = Camera(source or FakeSource(), lockstep=True).start()
    return Driver(camera, policy, MotorDrive(brick, MotorConfig()), DecisionLog(log), safety or SafetyConfig()), sock


def test_runs_and_stops_at_max_decisions(tmp_path: Path) -> None:
    d, sock = make(FakePolicy(), safety=SafetyConfig(max_decisions=5), log=tmp_path / "log.csv")
    assert d.run() == ExitCode.OK and d.decisions == 5
    assert outputs(sock)[:2] == [(1, 60), (2, 60)]
    assert_motors_off(sock)
    assert sock.closed
    lines = (tmp_path / "log.csv").read_text().splitlines()
    assert lines[0].startswith("t,frame,p_up,p_left,p_right,action") and len(lines) == 6


def test_brick_disconnects_mid_run() -> None:
    sock = FakeSock()
    sock.fail_after = 6  # info telegram, 2 ports x 2 decisions (LEFT, UP), then the link dies
    policy = FakePolicy(on_call=lambda n: setattr(policy, "probs", np.roll(policy.probs, 1)))
    d, sock = make(policy, sock=sock, safety=SafetyConfig())
    assert d.run() == ExitCode.BRICK_LOST
    assert "brick command failed" in d.reason and sock.closed


def test_policy_raises() -> None:
    d, sock = make(FakePolicy(raise_at=4))
    assert d.run() == ExitCode.POLICY_FAILED and "policy exploded" in d.reason
    assert_motors_off(sock)


def test_slow_policy_watchdog_stops_then_resumes() -> None:
    policy = FakePolicy(sleep_at={3: 0.4})
    d, sock = make(policy, safety=SafetyConfig(decision_timeout=0.1, max_decisions=5))
    assert d.run() == ExitCode.OK
    outs = outputs(sock)
    first_off = outs.index((1, 0))
    assert outs[:2] == [(1, 60), (2, 60)] and outs[first_off + 1] == (2, 0)
    assert outs[first_off + 2 : first_off + 4] == [(1, 60), (2, 60)]  # next decision drives again
    assert_motors_off(sock)


def test_sigint_during_decision_sends_nothing_after_it() -> None:
    policy = FakePolicy(on_call=lambda n: signal.raise_signal(signal.SIGINT) if n == 3 else None)
    d, sock = make(policy)
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN when the test run was started in the background
    assert d.run() == ExitCode.SIGINT
    assert d.decisions == 2
    assert_motors_off(sock)
    assert signal.getsignal(signal.SIGINT) == before  # the driver restores the previous handler


def test_sigterm_from_another_thread() -> None:
    d, sock = make(FakePolicy(sleep_at={i: 0.01 for i in range(1, 1000)}))
    threading.Timer(0.2, lambda: signal.raise_signal(signal.SIGTERM)).start()
    assert d.run() == ExitCode.SIGTERM
    assert_motors_off(sock)


def test_camera_stops_delivering() -> None:
    d, sock = make(FakePolicy(), source=FakeSource(stop_after=3), safety=SafetyConfig(camera_timeout=0.2))
    t0 = time.monotonic()
    assert d.run() == ExitCode.CAMERA_STALLED and d.decisions == 3
    assert time.monotonic() - t0 < 2.0
    assert_motors_off(sock)


def test_confidence_floor_slows_or_stops() -> None:
    d, sock = make(FakePolicy((0.4, 0.35, 0.25)), safety=SafetyConfig(
        max_decisions=2, decision=DecisionConfig(confidence_floor=0.5, slow_factor=0.5)))
    assert d.run() == ExitCode.OK
    assert outputs(sock)[:2] == [(1, 30), (2, 30)]
    d, sock = make(FakePolicy((0.4, 0.35, 0.25)), safety=SafetyConfig(
        max_decisions=2, decision=DecisionConfig(confidence_floor=0.5, slow_factor=0.0)))
    assert d.run() == ExitCode.OK
    assert all(p == 0 for _, p in outputs(sock))


def test_drive_cli_replays_recording_with_real_policy(tmp_path: Path) -> None:
    folder = SHARED / "data" / "pi_car_recording" / "toy_data"
    if not folder.is_dir():
        import pytest

        pytest.skip(f"shared data {folder} is not present")
    _, npz = write_policies(tmp_path, "q4")
    log = tmp_path / "d.jsonl"
    sock = FakeSock()
    args = drive_cli.build_parser().parse_args(
        ["--policy", str(npz), "--camera", str(folder), "--log", str(log), "--window", "off", "--keys", "none",
         "--overlay-video", str(tmp_path / "o.avi")])
    assert drive_cli.run(args, backends=[FakeBackend(sock)]) == 0
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(rows) == 25 and {r["label"] for r in rows} <= {"UP", "LEFT", "RIGHT"}
    assert all(abs(r["p_up"] + r["p_left"] + r["p_right"] - 1) < 1e-6 for r in rows)
    assert_motors_off(sock)
    assert sock.closed
    assert (tmp_path / "o.avi").stat().st_size > 0
    bad = drive_cli.build_parser().parse_args(["--policy", str(tmp_path / "nope.npz"), "--dry-run"])
    assert drive_cli.run(bad) == ExitCode.BAD_POLICY
    assert decode(sock.sent[-1])["power"] == 0

    class NoBricks:
        def find(self, **kwargs):
            return iter(())

    none = drive_cli.build_parser().parse_args(["--policy", str(npz), "--camera", str(folder), "--log", ""])
    assert drive_cli.run(none, backends=[NoBricks()]) == ExitCode.NO_BRICK


class EvidencePolicy(FakePolicy):
    """A fake SPN runtime that also reports log P(frame) (alternating familiar / unfamiliar)."""

    metadata = {"ood_threshold": -100.0}

    def predict_with_evidence(self, frames: np.ndarray):
        probs = self.predict(frames)
        return probs, np.array([-50.0 if self.calls % 2 else -500.0])


def test_unfamiliar_frames_slow_or_stop_the_robot(tmp_path: Path) -> None:
    d, sock = make(EvidencePolicy(), safety=SafetyConfig(max_decisions=4, decision=DecisionConfig(ood_action="stop")),
                   log=tmp_path / "l.csv")
    assert d.run() == ExitCode.OK and d.flagged == 2
    powers = [p for _, p in outputs(sock)]
    assert 60 in powers and 0 in powers
    rows = (tmp_path / "l.csv").read_text().splitlines()
    assert "log_px" in rows[0] and rows[2].count("True") == 1
    assert_motors_off(sock)
    d, sock = make(EvidencePolicy(), safety=SafetyConfig(max_decisions=4, decision=DecisionConfig(ood_action="ignore")))
    assert d.run() == ExitCode.OK and d.flagged == 2
    assert 0 not in [p for _, p in outputs(sock)[:-2]]


def test_numpy_runtime_reports_log_evidence_like_torchscript(tmp_path: Path) -> None:
    import torch

    from deploy.runtime import load_policy

    pt, npz = write_policies(tmp_path)
    frames = np.random.default_rng(0).integers(0, 256, (3, 45, 80, 3), dtype=np.uint8)
    probs, log_px = load_policy(npz).predict_with_evidence(frames)
    module = torch.jit.load(str(pt))
    rows = torch.cat([module.pre(torch.from_numpy(frames)), torch.zeros(3, 1, dtype=torch.long)], 1)
    missing = torch.zeros_like(rows, dtype=torch.bool)
    missing[:, 3600] = True
    with torch.no_grad():
        expected = module.spn(rows, missing).numpy()
        direct = module(torch.from_numpy(frames)).numpy()
    np.testing.assert_allclose(log_px, expected, rtol=1e-9)
    np.testing.assert_allclose(probs, direct, atol=1e-5)


def test_ood_patience_needs_consecutive_unfamiliar_frames() -> None:
    """EvidencePolicy alternates familiar / unfamiliar frames: with patience 2 the gate never acts."""
    d, sock = make(EvidencePolicy(), safety=SafetyConfig(
        max_decisions=6, decision=DecisionConfig(ood_action="stop", ood_patience=2)))
    assert d.run() == ExitCode.OK and d.flagged == 3
    assert 0 not in [p for _, p in outputs(sock)[:-2]]
    assert_motors_off(sock)
