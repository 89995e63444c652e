"""``python -m deploy.record``: teleoperate the robot from the keyboard and record frames + labels.

Arrow keys (or w/a/d) drive UP/LEFT/RIGHT, down/s/space stop, x/backspace excludes the last
``--exclude-seconds`` of frames, q/Esc quits. Frames are saved only while driving, at most
``--fps`` per second, labelled with the command being held, in the crash-safe catalog format
of :mod:`deploy.catalog` (see docs/robot.md).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from deploy.cli_common import (Parser, add_brick_args, add_camera_args, count, fail, open_source_and_drive,
                               positive_rate, positive_seconds, seconds)
from deploy.spec import LABEL_NAMES, ExitCode


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m deploy.record", description=__doc__)
    p.add_argument("--out", default="recordings", help="folder holding the sessions (default: recordings)")
    p.add_argument("--session", default=None,
                   help="session folder name inside --out (default: date-time); an existing one is resumed")
    p.add_argument("--fps", type=positive_rate, default=10.0, help="most frames saved per second (default: 10)")
    p.add_argument("--exclude-seconds", type=seconds, default=2.0, help="stretch excluded by x/backspace (default: 2 s)")
    p.add_argument("--max-frames", type=count, default=0, help="stop after saving this many frames (default: 0 = no limit)")
    p.add_argument("--camera-timeout", type=positive_seconds, default=1.0,
                   help="stop after this long without a frame (s, default: 1.0)")
    p.add_argument("--keys", choices=("auto", "window", "stdin"), default="auto",
                   help="key input: preview window (cv2.waitKeyEx) or terminal; auto = window when a display exists")
    p.add_argument("--no-fsync", action="store_true", help="flush without fsync (faster, not power-loss safe)")
    add_camera_args(p)
    add_brick_args(p)
    return p


def session_name_problem(name: str) -> str:
    """Why ``name`` cannot be a session folder inside ``--out`` ("" when it can)."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or Path(name).is_absolute() or "\0" in name:
        return (f"--session {name!r}: must be a plain folder name inside --out "
                "(no '/', no '..', not absolute), so the recording cannot land outside it")
    return ""


class _Recorder:
    """The recording loop's state; :meth:`loop` returns ``(code, reason)``."""

    def __init__(self, args, source, drive, writer, camera, terminal, window: bool) -> None:
        self.args, self.source, self.drive, self.writer = args, source, drive, writer
        self.camera, self.terminal, self.window = camera, terminal, window
        self.signalled: list[ExitCode] = []

    def on_signal(self, signum, _frame) -> None:
        self.signalled.append(ExitCode.SIGINT if signum == signal.SIGINT else ExitCode.SIGTERM)

    def loop(self) -> tuple[ExitCode, str]:
        from deploy.record_status import StatusLine

        status = StatusLine()
        try:
            return self._loop(status)
        finally:
            status.end()

    def _loop(self, status) -> tuple[ExitCode, str]:
        from deploy.keys import Teleop, decode_cv2
        from deploy.record_status import draw_status

        args, drive, writer, camera = self.args, self.drive, self.writer, self.camera
        finite = getattr(self.source, "finite", False)
        teleop = Teleop()
        last_frame, last_save, shown = time.monotonic(), 0.0, None
        while True:
            if self.signalled:
                return self.signalled[0], "signal"
            status.update(teleop.state, writer.next_index)
            names = self.terminal.poll(0.0) if self.terminal is not None else []
            if self.window and shown is not None:
                import cv2

                big = cv2.resize(shown, (shown.shape[1] * 3, shown.shape[0] * 3))
                cv2.imshow("record", draw_status(big, teleop.state, writer.next_index))
                names.append(decode_cv2(cv2.waitKeyEx(1)))
            cmds = [teleop.handle(n) for n in names]
            if "quit" in cmds:
                return ExitCode.OK, "quit key"
            if "exclude" in cmds:
                span = writer.exclude_recent(args.exclude_seconds, "key")
                status.end()
                print(f"excluded frames {span}", file=sys.stderr)
            frame = camera.latest(timeout=0.02)
            now = time.monotonic()
            if frame is None:
                if camera.finished.is_set() and finite:
                    return ExitCode.OK, "end of video"
                if now - last_frame > args.camera_timeout:
                    return ExitCode.CAMERA_STALLED, f"no camera frame for {now - last_frame:.2f} s"
                continue
            last_frame, shown = now, frame.raw
            if teleop.state == "stop":
                if drive.moving:
                    drive.stop()
                continue
            drive.send(LABEL_NAMES.index(teleop.state))
            if now - last_save >= 1.0 / args.fps:
                writer.append(frame.raw, teleop.state)
                last_save = now
                if args.max_frames and writer.next_index >= args.max_frames:
                    return ExitCode.OK, "max frames"


def run(args: argparse.Namespace, backends: list | None = None) -> int:
    """Record until a stop condition; returns the exit code. Motors off, recording closed, keys
    and signal handlers restored and a summary printed on every path."""
    from deploy.camera import Camera
    from deploy.catalog import CatalogWriteError, CatalogWriter
    from deploy.keys import TerminalKeys
    from deploy.overlay import display_available
    from deploy.shutdown import signals_deferred

    name = args.session or time.strftime("%Y%m%d-%H%M%S")
    problem = session_name_problem(name)
    if problem:
        return fail(ExitCode.BAD_ARGUMENT, problem)
    session = Path(args.out) / name
    source, drive, failed = open_source_and_drive(args, backends)
    if failed is not None:
        return failed
    code, reason = ExitCode.ERROR, ""
    writer = camera = terminal = None
    saved: dict = {}
    try:
        writer = CatalogWriter(session, durable=not args.no_fsync)
        print(f"recording into {session}", file=sys.stderr)
        for file_name, tail in writer.dropped.items():
            print(f"resumed: dropped the cut-off last line of {file_name} ({len(tail)} bytes)", file=sys.stderr)
        window = args.keys == "window" or (args.keys == "auto" and display_available())
        terminal = None if window else TerminalKeys().__enter__()
        finite = getattr(source, "finite", False)
        camera = Camera(source, fps=args.replay_fps if finite else 0.0, lockstep=finite and args.replay_fps <= 0)
        camera.start()
        recorder = _Recorder(args, source, drive, writer, camera, terminal, window)
        saved = {s: signal.signal(s, recorder.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        code, reason = recorder.loop()
    except CatalogWriteError as exc:
        code, reason = ExitCode.STORAGE_FAILED, f"recording stopped, cannot write: {exc}"
    except KeyboardInterrupt:
        code, reason = ExitCode.SIGINT, "interrupted"
    except Exception as exc:
        code, reason = ExitCode.ERROR, f"{type(exc).__name__}: {exc}"
    finally:
        with signals_deferred():
            try:
                drive.close()
            except BaseException as exc:  # noqa: BLE001 - every path reaches the summary
                reason += f"; motors-off failed: {exc!r}"
                code = ExitCode.BRICK_LOST
            code, reason = _close_rest(code, reason, camera, source, writer, terminal, CatalogWriteError)
        for s, h in saved.items():  # after the deferral ended (it restores what it replaced)
            signal.signal(s, h)
    frames = writer.next_index if writer is not None else 0
    print(f"stopped: {reason}; {frames} frames in {session} (exit {int(code)} {code.name})", file=sys.stderr)
    return int(code)


def _close_rest(code, reason, camera, source, writer, terminal, write_error) -> tuple[ExitCode, str]:
    """Stop the camera, close the recording (a failure there is STORAGE_FAILED), restore the terminal."""
    try:
        camera.stop() if camera is not None else source.release()
    except Exception:  # noqa: BLE001 - a camera that fails to stop changes nothing recorded
        pass
    if writer is not None:
        try:
            writer.close()
        except write_error as exc:
            reason += f"; {exc}"
            if code in (ExitCode.OK, ExitCode.ERROR):
                code = ExitCode.STORAGE_FAILED
    if terminal is not None:
        try:
            terminal.__exit__(None, None, None)
        except Exception:  # noqa: BLE001
            pass
    return code, reason


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
