"""The web view's HTTP server: tornado on its own thread and event loop (endpoints in docs/web.md).

``GET /`` the page, ``GET /status`` JSON, ``GET /frame.jpg`` the newest camera frame (``?i=N``:
frame N while it is among the last few, so the page shows the frame its numbers belong to);
``POST /mode``, ``/drive``, ``/heartbeat``, ``/record``, ``/quit`` with JSON bodies. The
handlers only call the ``view`` (:class:`deploy.web.WebView`): ``status()``, ``jpeg()``,
``page()``, ``set_mode(mode)``, ``drive(command)``, ``heartbeat()``, ``record(body)``,
``quit()``.

Access (:class:`Access`), checked before any handler runs, so a refused request moves no motor:

* with a token, every request must carry it (``X-Token`` header, ``Authorization: Bearer``,
  or ``?token=``) or gets 401;
* without one (loopback only), the ``Host`` header must name the loopback address (403
  otherwise: a page on another site cannot reach the robot by DNS rebinding);
* a ``POST`` must have a JSON body (415 otherwise) and, when the browser sends an ``Origin``,
  come from this server's own page (403), so another site's form cannot drive the robot.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import threading
from dataclasses import dataclass
from urllib.parse import urlsplit

import tornado.httpserver
import tornado.web

from deploy.web_control import ControlError, ModeConflict


@dataclass(frozen=True)
class Access:
    """Who may talk to the server: ``token`` (None = no token) and the port for the Host check."""

    token: str | None
    port: int

    def problem(self, request) -> tuple[int, str] | None:
        """``(status, message)`` when ``request`` is refused, else None."""
        if self.token is not None:
            supplied = (request.headers.get("X-Token") or _bearer(request.headers.get("Authorization", ""))
                        or _query(request, "token"))
            if not supplied or not hmac.compare_digest(supplied.encode(), self.token.encode()):
                return 401, "this robot needs its access token (?token=... in the URL printed at start)"
        else:
            host = request.headers.get("Host", "")
            allowed = {f"{name}:{self.port}" for name in ("127.0.0.1", "localhost", "[::1]")}
            if host not in allowed:
                return 403, f"Host {host!r} is not this robot's loopback address"
        if request.method == "POST":
            if not request.headers.get("Content-Type", "").split(";")[0].strip() == "application/json":
                return 415, "POST bodies must be JSON (Content-Type: application/json)"
            origin = request.headers.get("Origin")
            if origin is not None and urlsplit(origin).netloc != request.headers.get("Host"):
                return 403, f"requests from {origin!r} are refused (not this robot's page)"
        return None


def _bearer(value: str) -> str:
    return value[7:].strip() if value.lower().startswith("bearer ") else ""


def _query(request, name: str) -> str:
    values = request.query_arguments.get(name)
    return values[-1].decode("utf-8", "replace") if values else ""


class _Handler(tornado.web.RequestHandler):
    def initialize(self, view, access: Access) -> None:
        self.view = view
        self.access = access

    def set_default_headers(self) -> None:
        self.set_header("Cache-Control", "no-store")
        self.set_header("X-Frame-Options", "DENY")
        self.set_header("X-Content-Type-Options", "nosniff")
        self.set_header("Referrer-Policy", "no-referrer")  # the token may be in the URL

    def prepare(self) -> None:
        problem = self.access.problem(self.request)
        if problem is not None:
            self.fail(*problem)

    def fail(self, status: int, message: str) -> None:
        self.set_status(status)
        self.finish({"error": message})

    def write_error(self, status_code: int, **kwargs) -> None:
        self.finish({"error": self._reason})

    def body(self) -> dict | None:
        """The JSON object of the request body (an empty body is ``{}``), or None after a 400."""
        try:
            data = json.loads(self.request.body or b"{}")
        except ValueError as exc:
            self.fail(400, f"body is not JSON ({exc})")
            return None
        if not isinstance(data, dict):
            self.fail(400, "body must be a JSON object")
            return None
        return data

    def field(self, data: dict, name: str) -> str | None:
        value = data.get(name)
        if not isinstance(value, str):
            self.fail(400, f"body needs a string field {name!r}")
            return None
        return value

    def act(self, call, *args) -> None:
        """Run a control call and answer with the new status (400/409 for refused requests,
        503 when the brick command failed)."""
        try:
            call(*args)
        except ModeConflict as exc:
            return self.fail(409, str(exc))
        except ControlError as exc:
            return self.fail(400, str(exc))
        except ValueError as exc:
            return self.fail(400, str(exc))
        except Exception as exc:  # noqa: BLE001 - the driver loop reports a lost brick itself
            return self.fail(503, f"{type(exc).__name__}: {exc}")
        self.finish(self.view.status())


class PageHandler(_Handler):
    def get(self) -> None:
        self.set_header("Content-Type", "text/html; charset=utf-8")
        self.finish(self.view.page())


class StatusHandler(_Handler):
    def get(self) -> None:
        self.finish(self.view.status())


class FrameHandler(_Handler):
    def get(self) -> None:
        index = self.get_query_argument("i", "")
        frame = self.view.jpeg(int(index) if index.isdigit() else None)
        if frame is None:
            return self.fail(503, "no camera frame yet")
        index, data = frame
        self.set_header("Content-Type", "image/jpeg")
        self.set_header("X-Frame-Index", str(index))
        self.finish(data)


class ModeHandler(_Handler):
    def post(self) -> None:
        data = self.body()
        mode = data is not None and self.field(data, "mode")
        if mode:
            self.act(self.view.set_mode, mode)


class DriveHandler(_Handler):
    def post(self) -> None:
        data = self.body()
        command = data is not None and self.field(data, "command")
        if command:
            self.act(self.view.drive, command)


class HeartbeatHandler(_Handler):
    def post(self) -> None:
        if self.body() is not None:
            self.act(self.view.heartbeat)


class RecordHandler(_Handler):
    def post(self) -> None:
        data = self.body()
        if data is not None and self.field(data, "action"):
            self.act(self.view.record, data)


class QuitHandler(_Handler):
    def post(self) -> None:
        if self.body() is not None:
            self.act(self.view.quit)


ROUTES = (("/", PageHandler), ("/status", StatusHandler), ("/frame.jpg", FrameHandler), ("/mode", ModeHandler),
          ("/drive", DriveHandler), ("/heartbeat", HeartbeatHandler), ("/record", RecordHandler),
          ("/quit", QuitHandler))


def make_app(view, access: Access) -> tornado.web.Application:
    args = {"view": view, "access": access}
    return tornado.web.Application([(path, handler, args) for path, handler in ROUTES])


class WebServer:
    """Serves ``app`` on already bound ``sockets`` from a daemon thread; ``stop()`` ends it.

    ``on_failure(exc)`` is called (from the server thread) when the server ends by itself."""

    def __init__(self, app: tornado.web.Application, sockets: list, on_failure=None) -> None:
        self.app = app
        self.sockets = sockets
        self.on_failure = on_failure
        self.error: BaseException | None = None
        self._stopping = False
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, name="web-server", daemon=True)

    def start(self, timeout: float = 10.0) -> "WebServer":
        self._thread.start()
        if not self._ready.wait(timeout) or self.error is not None:
            raise RuntimeError(f"the web server did not start: {self.error!r}")
        return self

    def _run(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # noqa: BLE001 - start() or on_failure reports it
            self.error = exc
        finally:
            started = self._ready.is_set()
            self._ready.set()
            if started and not self._stopping and self.on_failure is not None:
                self.on_failure(self.error or RuntimeError("the web server stopped"))

    async def _serve(self) -> None:
        server = tornado.httpserver.HTTPServer(self.app)
        server.add_sockets(self.sockets)
        self._loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        self._ready.set()
        await self._stopped.wait()
        server.stop()
        await server.close_all_connections()

    def stop(self, timeout: float = 5.0) -> None:
        self._stopping = True
        if self._loop is not None and self._stopped is not None:
            try:
                self._loop.call_soon_threadsafe(self._stopped.set)
            except RuntimeError:  # the loop already ended
                pass
        if self._thread.is_alive():
            self._thread.join(timeout)
        for sock in self.sockets:
            sock.close()
