"""Helpers for the web view tests: ``python -m deploy.web`` run in a thread over the fake NXT brick.

:func:`running_view` starts :func:`deploy.web.run` on 127.0.0.1 (a free port) with the
``../shared/data/robot_frames`` folder as the camera (replayed in a loop) and a real
``nxt.brick.Brick`` over :class:`deploy.fake_nxt.FakeSock`, waits until the server answers and
yields a :class:`Running`; on leaving it asks the driver to stop and checks the run ended.
"""

import json
import sys
import threading
import urllib.error
import urllib.request
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_deploy_brick import decode  # noqa: E402
from test_deploy_support import SHARED, policy_metadata, write_policies  # noqa: E402

from deploy import web  # noqa: E402
from deploy.fake_nxt import FakeBackend, FakeSock  # noqa: E402

FRAMES = SHARED / "data" / "robot_frames"
OOD_THRESHOLD = -8500.0  # for the q2 seed-1 policy: frame 2-left.png (log P = -8510.9) is unfamiliar
LEFT_POWERS = {1: 40, 2: 60}  # port B (left) at 60 x 2/3, port C (right) at 60


def web_policy(folder: Path) -> Path:
    """policy.npz of a random q2 SPN whose probabilities differ between the four robot frames."""
    _, npz = write_policies(folder, "q2", seed=1, meta=policy_metadata("q2", ood_threshold=OOD_THRESHOLD))
    return npz


@pytest.fixture(scope="session")
def npz_policy(tmp_path_factory) -> Path:
    """One policy per test session (the modules that import this fixture share the file)."""
    folder = tmp_path_factory.getbasetemp() / "web_policy"
    return folder / "policy.npz" if (folder / "policy.npz").exists() else web_policy(folder)


@pytest.fixture
def frames_dir() -> Path:
    if not FRAMES.is_dir():
        pytest.skip(f"shared data folder {FRAMES} is not present")
    return FRAMES


@dataclass
class Running:
    view: "web.WebView"
    sock: FakeSock
    base: str  # http://127.0.0.1:PORT
    token: str | None
    result: dict = field(default_factory=dict)

    def url(self, path: str = "/") -> str:
        return self.base + path + (f"?token={self.token}" if self.token else "")

    def request(self, path: str, body: dict | None = None, headers: dict | None = None,
                token: bool = True) -> tuple[int, dict]:
        """``(status, JSON answer)`` of a GET (``body`` None) or a JSON POST."""
        data = None if body is None else json.dumps(body).encode()
        hdrs = {"Content-Type": "application/json"} if body is not None else {}
        if token and self.token:
            hdrs["X-Token"] = self.token
        hdrs.update(headers or {})
        req = urllib.request.Request(self.base + path, data=data, headers=hdrs, method="GET" if body is None else "POST")
        try:
            with urllib.request.urlopen(req, timeout=10) as resp:
                return resp.status, json.loads(resp.read())
        except urllib.error.HTTPError as exc:
            return exc.code, json.loads(exc.read() or b"{}")

    def outputs(self) -> list[tuple[int, int]]:
        """``(port, power)`` of every SETOUTPUTSTATE the fake brick received so far."""
        return [(d["port"], d["power"]) for d in map(decode, list(self.sock.sent)) if d["op"] == "out"]

    def last_powers(self) -> dict[int, int]:
        last: dict[int, int] = {}
        for port, power in self.outputs():
            last[port] = power
        return last


@contextmanager
def running_view(policy: Path, camera: Path, tmp_path: Path, *extra: str, host: str = "127.0.0.1"):
    """Serve the web view in a thread; yields :class:`Running`; stops it (motors off) on exit."""
    sock = FakeSock()
    args = web.build_parser().parse_args(
        ["--policy", str(policy), "--camera", str(camera), "--host", host, "--port", "0", "--log", "",
         "--window", "off", "--keys", "none", "--record-out", str(tmp_path / "recordings"), "--replay-fps", "20",
         *extra])
    ready = threading.Event()
    box: dict = {}

    def on_ready(view) -> None:
        box["view"] = view
        ready.set()

    result: dict = {}
    thread = threading.Thread(target=lambda: result.setdefault("code", web.run(args, [FakeBackend(sock)], on_ready)),
                              name="web-view-under-test", daemon=True)
    thread.start()
    if not ready.wait(30):
        raise AssertionError(f"the web view did not start (result {result})")
    view = box["view"]
    running = Running(view, sock, f"http://127.0.0.1:{view.port}", view.token, result)
    try:
        yield running
    finally:
        view.driver.request_stop("test finished")
        thread.join(15)
        assert not thread.is_alive(), "the web view did not stop"
        assert sock.closed, "the brick was not released"


def test_support_runs_and_stops(npz_policy: Path, frames_dir: Path, tmp_path: Path) -> None:
    with running_view(npz_policy, frames_dir, tmp_path) as run:
        status, body = run.request("/status")
        assert status == 200 and body["mode"] == "stopped"
    assert run.result["code"] == 0
    assert run.last_powers() == {1: 0, 2: 0}
