"""The web view's HTTP interface against the fake brick: /status, /frame.jpg, controls, access rules,
recording, exit paths (in-process over a thread, and the real command line in a subprocess)."""

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_deploy_boundary import BLOCKER  # noqa: E402
from test_deploy_brick import assert_motors_off, outputs  # noqa: E402
from test_deploy_camera import FakeSource  # noqa: E402
from test_web_support import LEFT_POWERS, OOD_THRESHOLD, frames_dir, npz_policy, running_view  # noqa: E402,F401

import deploy.camera  # noqa: E402
import deploy.runtime  # noqa: E402
from deploy import drive as drive_cli  # noqa: E402
from deploy import web  # noqa: E402
from deploy.decision import DecisionConfig  # noqa: E402
from deploy.decision_log import DecisionLog  # noqa: E402
from deploy.driver import Driver, SafetyConfig  # noqa: E402
from deploy.fake_nxt import FakeBackend, FakeSock  # noqa: E402
from deploy.spec import ACTIONS, ExitCode  # noqa: E402
from spn_torch.lane.recordings import load_recordings  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
WEB_DOC = (REPO / "docs" / "web.md").read_text()


def wait_for(predicate, timeout: float = 5.0, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


# ---------------------------------------------------------------- driver hooks
class UpPolicy:
    runtime = "fake"
    metadata: dict = {}

    def predict(self, frames: np.ndarray) -> np.ndarray:
        return np.array([[0.7, 0.2, 0.1]])


def fake_driver(tmp_path: Path, **hooks):
    import nxt.locator

    from deploy.brick import MotorConfig, MotorDrive

    sock = FakeSock()
    brick = nxt.locator.find(backends=[FakeBackend(sock)], config=None)
    camera = deploy.camera.Camera(FakeSource(delay=0.002)).start()
    log = DecisionLog(tmp_path / "log.jsonl")
    driver = Driver(camera, UpPolicy(), MotorDrive(brick, MotorConfig()), log,
                    SafetyConfig(decision=DecisionConfig()), **hooks)
    return driver, sock


def test_command_source_overrides_what_is_sent_and_logged(tmp_path: Path) -> None:
    from dataclasses import replace

    seen = []

    def manual_left(command):
        seen.append(command)
        return replace(command, action=1, reason="manual")

    driver, sock = fake_driver(tmp_path, command_source=manual_left)
    driver.safety = SafetyConfig(max_decisions=3)
    assert driver.run() == ExitCode.OK
    assert [c.name for c in seen] == ["UP"] * 3  # the hook saw the policy's command
    assert outputs(sock)[:2] == [(1, 40), (2, 60)]  # LEFT went to the motors
    rows = (tmp_path / "log.jsonl").read_text().splitlines()
    assert len(rows) == 3 and all('"action": "LEFT"' in r and '"reason": "manual"' in r for r in rows)
    assert_motors_off(sock)


def test_request_stop_from_another_thread_ends_with_motors_off(tmp_path: Path) -> None:
    driver, sock = fake_driver(tmp_path)
    threading.Timer(0.3, driver.request_stop, args=("asked to stop",)).start()
    assert driver.run() == ExitCode.OK
    assert driver.reason == "asked to stop" and driver.decisions > 0
    assert_motors_off(sock)
    assert sock.closed


def test_extension_that_fails_to_start_stops_the_motors(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(deploy.camera, "open_source", lambda spec, width=None, height=None: FakeSource(delay=0.002))
    monkeypatch.setattr(deploy.runtime, "load_policy", lambda path, threads=None: UpPolicy())
    events = []

    class Broken:
        def wrap(self, source, drive):
            drive.send(0, 1.0)  # the motors are running when start fails
            return source, drive

        def driver_options(self):
            return {}

        def start(self, driver):
            raise RuntimeError("server could not start")

        def stop(self):
            events.append("stopped")

    sock = FakeSock()
    args = drive_cli.build_parser().parse_args(["--policy", "x.npz", "--camera", "0", "--log", "", "--window", "off",
                                                "--keys", "none"])
    assert drive_cli.run(args, backends=[FakeBackend(sock)], extension=Broken()) == ExitCode.ERROR
    assert "setup failed: RuntimeError: server could not start" in capsys.readouterr().err
    assert events == ["stopped"]
    assert_motors_off(sock)
    assert sock.closed


# ---------------------------------------------------------------- the HTTP interface
def test_status_and_frame(npz_policy: Path, frames_dir: Path, tmp_path: Path) -> None:
    with running_view(npz_policy, frames_dir, tmp_path) as run:
        first = wait_for(lambda: run.request("/status")[1]["frame_index"] is not None and run.request("/status")[1],
                         what="a first decision")
        later = wait_for(lambda: (s := run.request("/status")[1])["frame_index"] >= first["frame_index"] + 4 and s,
                         what="four more frames")
        for s in (first, later):
            assert isinstance(s["frame_index"], int) and s["action"] in ACTIONS
            assert len(s["probs"]) == 3 and abs(sum(s["probs"]) - 1) < 1e-6
            assert s["action"] == ACTIONS[int(np.argmax(s["probs"]))]
            assert isinstance(s["log_px"], float) and s["unfamiliar"] == (s["log_px"] < OOD_THRESHOLD)
            assert s["ood_threshold"] == OOD_THRESHOLD and s["runtime"] == "numpy"
            assert (s["mode"], s["command"], s["powers"]) == ("stopped", "STOP", [0, 0])
            assert (s["recording"], s["frames_recorded"]) == (False, 0)
            undocumented = [k for k in s if f"`{k}`" not in WEB_DOC]
            assert not undocumented, f"/status fields missing from docs/web.md: {undocumented}"
        with urllib.request.urlopen(run.base + "/frame.jpg", timeout=10) as resp:
            assert resp.headers["Content-Type"] == "image/jpeg" and int(resp.headers["X-Frame-Index"]) >= 0
            img = cv2.imdecode(np.frombuffer(resp.read(), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (45, 80, 3)  # the robot frames' own size
        with urllib.request.urlopen(run.base + "/", timeout=10) as resp:
            page = resp.read().decode()
        assert "<script>" in page and "/status" in page and "http" not in page.split("<script>")[1].split("</script>")[0]
        assert all(p == 0 for _, p in run.outputs())  # stopped: nothing moved


def test_controls_record_and_quit(npz_policy: Path, frames_dir: Path, tmp_path: Path) -> None:
    with running_view(npz_policy, frames_dir, tmp_path, "--record-fps", "50") as run:
        assert run.request("/drive", {"command": "left"})[0] == 409  # not in manual mode
        assert run.request("/mode", {"mode": "warp"}) == (400, {"error": "mode must be one of stopped, manual, auto, "
                                                                          "got 'warp'"})
        assert run.request("/mode", {})[0] == 400
        status, body = run.request("/record", {"action": "start", "session": "web1"})
        assert status == 200 and body["recording"] and body["record_session"].endswith("web1")
        assert run.request("/mode", {"mode": "manual"})[1]["mode"] == "manual"
        for command in ("left", "up"):
            assert run.request("/drive", {"command": command})[0] == 200
            for _ in range(8):  # 0.4 s of driving, heartbeats every 50 ms
                time.sleep(0.05)
                run.request("/heartbeat", {})
        assert run.request("/drive", {"command": "stop"})[1]["command"] == "STOP"
        body = run.request("/record", {"action": "stop"})[1]
        assert not body["recording"] and body["frames_recorded"] >= 4
        assert run.request("/mode", {"mode": "auto"})[1]["mode"] == "auto"
        assert run.request("/quit", {})[0] == 200
        wait_for(lambda: "code" in run.result, what="the run to end")
    assert run.result["code"] == ExitCode.OK
    assert (1, 40) in run.outputs() and (1, 60) in run.outputs()
    assert run.last_powers() == {1: 0, 2: 0}
    frames, labels, report = load_recordings(tmp_path / "recordings")
    assert len(frames) == body["frames_recorded"] and set(labels.tolist()) == {0, 1} and not report.skipped


def test_loopback_requests_from_other_sites_are_refused(npz_policy: Path, frames_dir: Path, tmp_path: Path) -> None:
    with running_view(npz_policy, frames_dir, tmp_path, "--start-mode", "manual") as run:
        host = f"127.0.0.1:{run.view.port}"
        assert run.request("/status", headers={"Host": f"evil.example:{run.view.port}"})[0] == 403
        assert run.request("/drive", {"command": "left"}, headers={"Origin": "http://evil.example"})[0] == 403
        req = urllib.request.Request(run.base + "/drive", data=b'{"command": "left"}', method="POST",
                                     headers={"Content-Type": "text/plain"})  # a cross-site form could send this
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(req, timeout=10)
        assert err.value.code == 415
        assert run.request("/drive", {"command": 3})[0] == 400
        assert all(p == 0 for _, p in run.outputs())  # nothing refused moved a motor
        assert run.request("/drive", {"command": "left"}, headers={"Origin": f"http://{host}"})[0] == 200
        assert run.last_powers() == LEFT_POWERS


def test_non_loopback_bind_needs_the_token(npz_policy: Path, frames_dir: Path, tmp_path: Path, capsys) -> None:
    with running_view(npz_policy, frames_dir, tmp_path, host="0.0.0.0") as run:
        assert run.token and len(run.token) >= 16
        assert run.token in capsys.readouterr().err  # printed at start
        for path, body in (("/", None), ("/status", None), ("/frame.jpg", None), ("/mode", {"mode": "manual"}),
                           ("/drive", {"command": "left"}), ("/heartbeat", {}), ("/record", {"action": "start"}),
                           ("/quit", {})):
            status, answer = run.request(path, body, token=False)
            assert status == 401 and "token" in answer["error"], path
            assert run.request(path, body, headers={"X-Token": run.token[:-1] + "x"}, token=False)[0] == 401
        assert run.request("/status")[1]["mode"] == "stopped" and all(p == 0 for _, p in run.outputs())
        assert not (tmp_path / "recordings").exists()
        assert run.request("/mode", {"mode": "manual"}, headers={"Authorization": f"Bearer {run.token}"},
                           token=False)[0] == 200
        status, _ = run.request(f"/drive?token={run.token}", {"command": "left"}, token=False)
        assert status == 200 and run.last_powers() == LEFT_POWERS


def test_bad_web_options_exit_8_before_anything_opens(npz_policy: Path, capsys) -> None:
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    try:
        port = busy.getsockname()[1]
        for extra, message in ((["--port", str(port)], "cannot listen there"),
                               (["--token", "short"], "--token must be 8-128 characters")):
            sock = FakeSock()
            args = web.build_parser().parse_args(["--policy", str(npz_policy), "--camera", "0", *extra])
            assert web.run(args, [FakeBackend(sock)]) == ExitCode.BAD_ARGUMENT
            assert message in capsys.readouterr().err and sock.sent == []
    finally:
        busy.close()
    with pytest.raises(SystemExit) as exc:
        web.build_parser().parse_args(["--policy", "p.npz", "--deadman", "0.8"])
    assert exc.value.code == ExitCode.BAD_ARGUMENT


def test_command_line_without_torch_and_sigint(npz_policy: Path, frames_dir: Path, tmp_path: Path) -> None:
    script = BLOCKER + f"""
from deploy import web
code = web.main(["--policy", {str(npz_policy)!r}, "--camera", {str(frames_dir)!r}, "--dry-run", "--port", "0",
                 "--log", {str(tmp_path / 'd.jsonl')!r}, "--window", "off", "--keys", "none"])
assert not any(m.split(".")[0] in ("torch", "spn_torch") for m in sys.modules)
raise SystemExit(code)
"""
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                            stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        while not any("web view:" in line for line in lines):
            line = proc.stderr.readline()
            assert line, "".join(lines)
            lines.append(line)
        url = re.search(r"http://\S+", lines[-1]).group(0)
        with urllib.request.urlopen(url + "status", timeout=10) as resp:
            assert resp.status == 200
        wait_for(lambda: (tmp_path / "d.jsonl").exists() and (tmp_path / "d.jsonl").read_text().count("\n") >= 2,
                 what="logged decisions")
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(20)
        err = "".join(lines) + proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == ExitCode.SIGINT, err
    assert "stopped: signal (SIGINT)" in err and "Traceback" not in err


def test_server_that_dies_ends_the_run_with_motors_off(npz_policy: Path, frames_dir: Path, tmp_path: Path) -> None:
    with running_view(npz_policy, frames_dir, tmp_path, "--start-mode", "auto") as run:
        wait_for(lambda: any(p > 0 for _, p in run.outputs()), what="the autopilot to drive")
        server = run.view.server
        server._loop.call_soon_threadsafe(server._stopped.set)  # the event loop ends without stop()
        wait_for(lambda: "code" in run.result, what="the run to end")
    assert run.result["code"] == ExitCode.ERROR and "web server failed" in run.view.driver.reason
    assert run.last_powers() == {1: 0, 2: 0}


def test_brick_lost_while_driving_by_hand(npz_policy: Path, frames_dir: Path, tmp_path: Path) -> None:
    with running_view(npz_policy, frames_dir, tmp_path, "--start-mode", "manual") as run:
        assert run.request("/drive", {"command": "up"})[0] == 200
        run.sock.disconnect()
        status, body = run.request("/drive", {"command": "left"})
        assert status in (503, 200)  # 503: the page's command hit the dead link first
        wait_for(lambda: "code" in run.result, what="the run to end")
    assert run.result["code"] == ExitCode.BRICK_LOST and run.sock.closed
