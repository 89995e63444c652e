"""``python -m deploy.web --policy policy.pt``: the robot's web view (live frame, probabilities,
driving by hand, autopilot, recording), served by the robot itself (see docs/web.md).

The decision loop is ``deploy.drive``'s own (:class:`deploy.driver.Driver`, every option and
safety rule of ``deploy.drive`` holds); the web view joins it as an extension: its
:class:`~deploy.web_control.WebControl` is the driver's command source and gates the drive,
:meth:`WebView.on_decision` taps each decision (status, frame, recording), and the HTTP server
(:mod:`deploy.web_server`) runs on its own thread. The driver loop stays on the main thread, so
SIGINT/SIGTERM end the run with the motors off as in ``deploy.drive``.
"""

from __future__ import annotations

import argparse
import collections
import ipaddress
import math
import re
import secrets
import socket
import sys
import time
from importlib import resources

import cv2
import numpy as np
import tornado.netutil

from deploy import drive as drive_cli
from deploy.cli_common import fail, positive_rate, positive_seconds
from deploy.spec import ACTIONS, ExitCode
from deploy.web_control import MODES, WebControl
from deploy.web_recorder import WebRecorder
from deploy.web_server import Access, WebServer, make_app

TOKEN_PATTERN = re.compile(r"[A-Za-z0-9._~-]{8,128}")
MAX_DEADMAN_S = 0.5
RECENT_FRAMES = 8  # /frame.jpg?i=N serves frame N while it is this recent


def deadman_seconds(text: str) -> float:
    value = positive_seconds(text)
    if value > MAX_DEADMAN_S:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_DEADMAN_S} s, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """``deploy.drive``'s options plus the web view's."""
    p = drive_cli.build_parser()
    p.prog, p.description = "python -m deploy.web", __doc__
    w = p.add_argument_group("web view (docs/web.md)")
    w.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default: 127.0.0.1, this machine only; 0.0.0.0 = every network, "
                        "needs a token)")
    w.add_argument("--port", type=int, default=8080, help="TCP port (default: 8080; 0 = any free port)")
    w.add_argument("--token", default=None,
                   help="access token (8-128 of A-Z a-z 0-9 . _ ~ -); default: a random one when --host is not "
                        "loopback, none on loopback")
    w.add_argument("--start-mode", choices=MODES, default="stopped",
                   help="mode at start: stopped (motors off), manual or auto (default: stopped)")
    w.add_argument("--deadman", type=deadman_seconds, default=0.4,
                   help="manual mode: STOP when the page sent nothing for this long (s, at most 0.5; default: 0.4)")
    w.add_argument("--record-out", default="recordings", help="folder for recorded sessions (default: recordings)")
    w.add_argument("--record-fps", type=positive_rate, default=10.0, help="frames saved per second at most (default: 10)")
    w.add_argument("--no-fsync", action="store_true", help="recording: flush without fsync (faster, not power-loss safe)")
    w.add_argument("--replay-once", action="store_true",
                   help="a video file or folder ends the run at its end (default: replayed in a loop at --replay-fps, "
                        "10 per second when that is 0)")
    return p


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class LoopSource:
    """A finite source (video file, folder) replayed forever at ``fps``: reopened at its end."""

    finite = False
    labels = None

    def __init__(self, first, reopen, fps: float) -> None:
        self.source = first
        self.reopen = reopen
        self.period = 1.0 / fps
        self._next = time.monotonic()

    def read(self):
        time.sleep(max(0.0, self._next - time.monotonic()))
        self._next = max(self._next + self.period, time.monotonic())
        ok, img = self.source.read()
        if not ok or img is None:
            self.source.release()
            self.source = self.reopen()
            ok, img = self.source.read()
        return ok, img

    def release(self) -> None:
        self.source.release()


def _number(value) -> float | None:
    """``value`` as a JSON-safe float (None for None, NaN and infinities)."""
    return float(value) if value is not None and math.isfinite(float(value)) else None


class WebView:
    """The ``deploy.drive`` extension that serves the web view (see :func:`deploy.drive.run`)."""

    def __init__(self, args: argparse.Namespace, sockets: list, token: str | None, ready=None) -> None:
        self.args = args
        self.sockets = sockets
        self.token = token
        self.ready = ready
        self.port = sockets[0].getsockname()[1]
        self.recorder = WebRecorder(args.record_out, args.record_fps, durable=not args.no_fsync)
        self.control: WebControl | None = None
        self.driver = None
        self.server: WebServer | None = None
        self.last: tuple | None = None  # (row, frame, policy command) of the newest decision
        self.recent: collections.deque = collections.deque(maxlen=RECENT_FRAMES)  # frames of the last decisions
        self._jpeg: tuple[int, bytes] | None = None

    # ------------------------------------------------------------ extension protocol
    def wrap(self, source, drive):
        if getattr(source, "finite", False) and not self.args.replay_once:
            from deploy.camera import open_source

            args = self.args
            source = LoopSource(source, lambda: open_source(args.camera, args.camera_width, args.camera_height),
                                args.replay_fps or 10.0)
        self.control = WebControl(drive, self.args.deadman, self.args.start_mode)
        return source, self.control.drive

    def driver_options(self) -> dict:
        return {"command_source": self.control.command, "on_decision": self.on_decision}

    def start(self, driver) -> None:
        self.driver = driver
        self.control.start()
        self.server = WebServer(make_app(self, Access(self.token, self.port)), self.sockets,
                                on_failure=self._server_failed).start()
        print(f"web view: {self.url()}", file=sys.stderr)
        if not is_loopback(self.args.host):
            print(f"  from a phone or laptop on the same network: http://{socket.gethostname()}.local:{self.port}/"
                  f"?token={self.token} (or the robot's IP address instead of the name)", file=sys.stderr)
        if self.ready is not None:
            self.ready(self)

    def _server_failed(self, exc: BaseException) -> None:
        """The page is the operator's only view: without the server the run ends (motors off)."""
        self.driver.request_stop(f"the web server failed: {exc!r}", ExitCode.ERROR)

    def stop(self) -> None:
        for closer in (self.server and self.server.stop, self.control and self.control.stop, self.recorder.stop):
            if closer:
                closer()
        if self.recorder.session is not None:
            print(f"recorded {self.recorder.frames} frames into {self.recorder.session}", file=sys.stderr)

    def release(self) -> None:
        """Close the listening sockets (when the run ended before the server started)."""
        for sock in self.sockets:
            sock.close()

    def url(self) -> str:
        host = "127.0.0.1" if self.args.host in ("0.0.0.0", "::", "") else self.args.host
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    # ------------------------------------------------------------ the driver's tap
    def on_decision(self, row: dict, frame) -> None:
        """Called by the driver thread after each decision: keep it for /status and /frame.jpg, record."""
        self.last = (row, frame, self.control.decided)
        self.recent.append(frame)
        self.recorder.on_decision(row, frame)

    # ------------------------------------------------------------ what the handlers call
    def page(self) -> bytes:
        return resources.files("deploy").joinpath("web_static/index.html").read_bytes()

    def jpeg(self, index: int | None = None) -> tuple[int, bytes] | None:
        """``(frame index, JPEG bytes)`` of frame ``index`` while it is among the last few, else the newest."""
        recent = list(self.recent)
        if not recent:
            return None
        frame = next((f for f in recent if f.seq == index), recent[-1])
        cached = self._jpeg
        if cached is None or cached[0] != frame.seq:
            ok, data = cv2.imencode(".jpg", frame.raw, [cv2.IMWRITE_JPEG_QUALITY, 85])
            if not ok:
                return None
            cached = self._jpeg = (frame.seq, data.tobytes())
        return cached

    def fps(self) -> float | None:
        """Decisions per second over the last few frames (None before two)."""
        recent = list(self.recent)
        span = recent[-1].t - recent[0].t if len(recent) > 1 else 0.0
        return round((len(recent) - 1) / span, 2) if span > 0 else None

    def status(self) -> dict:
        control, driver, last = self.control, self.driver, self.last
        out = {"frame_index": None, "probs": None, "action": None, "confidence": None, "policy_scale": None,
               "policy_reason": None, "log_px": None, "unfamiliar": False, "label": None, "t": None,
               "latency_ms": None, "fps": self.fps()}
        if last is not None:
            row, frame, decided = last
            probs = [row["p_up"], row["p_left"], row["p_right"]]
            out.update(frame_index=frame.seq, probs=probs, action=ACTIONS[int(np.argmax(probs))],
                       log_px=_number(row["log_px"]), unfamiliar=bool(row["unfamiliar"]), label=row["label"] or None,
                       t=row["t"], latency_ms=round(row["latency_ms"], 3))
            if decided is not None:
                out.update(confidence=decided.confidence, policy_scale=decided.scale, policy_reason=decided.reason)
        with control.lock:
            out.update(mode=control.mode, manual=control.manual, command=control.drive.command,
                       powers=list(control.drive.powers), deadman_s=control.deadman_s,
                       deadman_trips=control.deadman_trips)
        out.update(self.recorder.status())
        out.update(decisions=driver.decisions, ood_threshold=_number(driver.ood_threshold),
                   running=driver.stop_request is None and not control.drive.closed,
                   runtime=getattr(driver.policy, "runtime", None), dry_run=bool(self.args.dry_run))
        return out

    def set_mode(self, mode: str) -> None:
        self.control.set_mode(mode)

    def drive(self, command: str) -> None:
        self.control.drive_command(command)

    def heartbeat(self) -> None:
        self.control.heartbeat()

    def record(self, body: dict) -> None:
        action = body["action"]
        if action == "start":
            name = body.get("session")
            if name is not None and not isinstance(name, str):
                raise ValueError("session must be a string (a folder name)")
            self.recorder.start(name or None)
        elif action == "stop":
            self.recorder.stop()
        elif action == "exclude":
            seconds = body.get("seconds", 2.0)
            if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not 0 < seconds < math.inf:
                raise ValueError(f"seconds must be a positive number, got {seconds!r}")
            self.recorder.exclude_recent(float(seconds))
        else:
            raise ValueError(f"action must be start, stop or exclude, got {action!r}")

    def quit(self) -> None:
        self.control.set_mode("stopped")
        self.driver.request_stop("quit from the web view")


def access_token(args: argparse.Namespace) -> tuple[str | None, str]:
    """``(token, problem)``: --token checked, or a random one for a non-loopback --host."""
    if args.token is not None:
        if not TOKEN_PATTERN.fullmatch(args.token):
            return None, f"--token must be 8-128 characters of A-Z a-z 0-9 . _ ~ - (got {len(args.token)} characters)"
        return args.token, ""
    return (None, "") if is_loopback(args.host) else (secrets.token_urlsafe(12), "")


def run(args: argparse.Namespace, backends: list | None = None, ready=None) -> int:
    """Serve the web view around ``deploy.drive``'s loop; returns the exit code (as deploy.drive).

    The port is bound before the policy, camera and brick are opened (a busy port is exit 8,
    BAD_ARGUMENT); ``ready(view)`` is called once the server answers (tests)."""
    token, problem = access_token(args)
    if problem:
        return fail(ExitCode.BAD_ARGUMENT, problem)
    if not 0 <= args.port <= 65535:
        return fail(ExitCode.BAD_ARGUMENT, f"--port must be 0..65535, got {args.port}")
    try:
        sockets = tornado.netutil.bind_sockets(args.port, args.host)
    except (OSError, ValueError) as exc:
        return fail(ExitCode.BAD_ARGUMENT, f"--host {args.host} --port {args.port}: cannot listen there "
                                           f"({getattr(exc, 'strerror', None) or exc})")
    view = WebView(args, sockets, token, ready)
    try:
        return drive_cli.run(args, backends, extension=view)
    finally:
        view.release()


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
