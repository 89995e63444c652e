"""Command-line pieces shared by ``deploy.drive`` and ``deploy.record``: parser, camera, brick.

Every option value is checked by argparse (:class:`Parser` exits with ``BAD_ARGUMENT``, 8, and
names the option), before a camera or a brick is opened; only then come the camera
(``NO_CAMERA`` 4, ``REFUSED_DATA`` 9) and the brick (``NO_BRICK`` 3).
"""

from __future__ import annotations

import argparse
import math
import sys

from deploy.brick import MailboxDrive, MotorConfig, MotorDrive, NullDrive, port_name
from deploy.spec import ExitCode


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors exit with ``ExitCode.BAD_ARGUMENT`` (not argparse's 2,
    which is ``BAD_POLICY`` here)."""

    def error(self, message: str):  # type: ignore[override]
        self.print_usage(sys.stderr)
        code = ExitCode.BAD_ARGUMENT
        self.exit(int(code), f"{self.prog}: error: {message} (exit {int(code)} {code.name})\n")


def _checked(convert, ok, what: str):
    def parse(text: str):
        try:
            value = convert(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    parse.__name__ = what  # argparse shows it in "invalid <name> value"
    return parse


def _finite(v: float) -> bool:
    return math.isfinite(v)


port = _checked(port_name, lambda v: True, "a motor port A, B or C")
finite = _checked(float, _finite, "a finite number")
power = _checked(int, lambda v: -100 <= v <= 100, "an integer power in -100..100")
ratio = _checked(float, lambda v: _finite(v) and -1.0 <= v <= 1.0, "a share of the turn power in [-1, 1]")
fraction = _checked(float, lambda v: _finite(v) and 0.0 <= v <= 1.0, "a number in [0, 1]")
seconds = _checked(float, lambda v: _finite(v) and v >= 0.0, "a non-negative number of seconds")
positive_seconds = _checked(float, lambda v: _finite(v) and v > 0.0, "a positive number of seconds")
count = _checked(int, lambda v: v >= 0, "an integer >= 0")
positive_int = _checked(int, lambda v: v >= 1, "an integer >= 1")
rate = _checked(float, lambda v: _finite(v) and v >= 0.0, "a non-negative rate")
positive_rate = _checked(float, lambda v: _finite(v) and v > 0.0, "a positive rate")
inbox = _checked(int, lambda v: 0 <= v <= 19, "a mailbox number 0..19")


def mailbox_codes(text: str) -> bytes:
    """``"0,1,2,3"`` -> the 4 bytes for UP, LEFT, RIGHT, STOP (each 0..255)."""
    parts = text.split(",")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(parts) != 4 or len(values) != 4 or not all(0 <= v <= 255 for v in values):
        raise argparse.ArgumentTypeError(
            f"must be 4 comma-separated bytes 0..255 for UP,LEFT,RIGHT,STOP, got {text!r}")
    return bytes(values)


mailbox_codes.__name__ = "mailbox codes"


def add_camera_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("camera")
    g.add_argument("--camera", default="0",
                   help="device index, video file, or folder (recorded session / numbered images) (default: 0)")
    g.add_argument("--camera-width", type=count, default=160, help="capture width for a device (default: 160)")
    g.add_argument("--camera-height", type=count, default=90, help="capture height for a device (default: 90)")
    g.add_argument("--replay-fps", type=rate, default=0.0,
                   help="pace a video/folder at this rate instead of frame-by-frame lockstep (default: 0 = lockstep)")


def add_brick_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("brick")
    g.add_argument("--dry-run", action="store_true", help="run everything but the brick")
    g.add_argument("--backend", dest="backends", action="append", choices=("usb", "bluetooth"),
                   help="nxt-python backend, may repeat (default: usb, then bluetooth)")
    g.add_argument("--brick-name", default=None, help="NXT brick name to match")
    g.add_argument("--brick-host", default=None, help="NXT Bluetooth address to match (00:16:53:..)")
    g.add_argument("--protocol", choices=("motors", "mailbox"), default="motors",
                   help="motors: drive the two motors directly; mailbox: one byte per action to a brick program")
    g.add_argument("--mailbox", type=inbox, default=1, help="mailbox (inbox) for --protocol mailbox (default: 1)")
    g.add_argument("--mailbox-codes", type=mailbox_codes, default=b"\x00\x01\x02\x03",
                   help="bytes sent for UP,LEFT,RIGHT,STOP with --protocol mailbox (default: 0,1,2,3)")
    g.add_argument("--left-port", type=port, default="B", help="left motor port (default: B)")
    g.add_argument("--right-port", type=port, default="C", help="right motor port (default: C)")
    g.add_argument("--forward-power", type=power, default=60, help="both motors for UP (default: 60)")
    g.add_argument("--turn-power", type=power, default=60, help="turn power for LEFT/RIGHT (default: 60)")
    g.add_argument("--inner-ratio", type=ratio, default=2 / 3, help="inner wheel share of the turn power (default: 2/3)")
    g.add_argument("--outer-ratio", type=ratio, default=1.0, help="outer wheel share of the turn power (default: 1)")
    g.add_argument("--reverse", action="store_true", help="negate all powers (motors mounted backwards)")
    g.add_argument("--brake", action="store_true", help="brake instead of coasting when stopping")


def motor_config(args: argparse.Namespace) -> MotorConfig:
    """The validated :class:`MotorConfig` of the options (``ValueError`` names the problem)."""
    return MotorConfig(args.left_port, args.right_port, args.forward_power, args.turn_power,
                       args.inner_ratio, args.outer_ratio, args.reverse, args.brake)


def open_drive(args: argparse.Namespace, backends: list | None = None, config: MotorConfig | None = None):
    """The drive the options ask for; ``backends`` (objects) override ``--backend`` (tests).
    A brick that was found is closed again if the drive cannot be built on it."""
    config = config or motor_config(args)
    if args.dry_run:
        return NullDrive(config)
    from deploy.brick import find_brick

    brick = find_brick(backends or args.backends, name=args.brick_name, host=args.brick_host)
    try:
        if args.protocol == "mailbox":
            return MailboxDrive(brick, config, args.mailbox, args.mailbox_codes)
        return MotorDrive(brick, config)
    except BaseException:
        brick.close()
        raise


def fail(code: ExitCode, message: str) -> int:
    print(f"error: {message} (exit {int(code)} {code.name})", file=sys.stderr)
    return int(code)


def no_camera_hint(spec: str) -> str:
    """What to do when camera ``spec`` would not open: for a device index, how to replay frames."""
    if not str(spec).isdigit():
        return ""
    return ("No camera device here? Replay recorded frames instead: --camera FOLDER, either a recording "
            "session (catalog.jsonl, written by deploy.record) or a folder of numbered images (0.png, 1.png ... "
            "or 1-right.png, the label in the name), e.g. --camera ../shared/data/robot_frames; or --camera VIDEO.mp4")


def open_source_and_drive(args: argparse.Namespace, backends: list | None = None):
    """Check the motor options, open the camera, then the drive: ``(source, drive, None)``, or
    ``(None, None, exit status)`` after printing why (the camera is released when the brick
    cannot be found)."""
    from deploy.camera import open_source
    from deploy.safe_pickle import RefusedPickle

    try:
        config = motor_config(args)
    except ValueError as exc:
        return None, None, fail(ExitCode.BAD_ARGUMENT, f"motor options: {exc}")
    try:
        source = open_source(args.camera, args.camera_width, args.camera_height)
    except RefusedPickle as exc:
        return None, None, fail(ExitCode.REFUSED_DATA, str(exc))
    except OSError as exc:
        code = fail(ExitCode.NO_CAMERA, str(exc))
        if no_camera_hint(args.camera):
            print(no_camera_hint(args.camera), file=sys.stderr)
        return None, None, code
    try:
        drive = open_drive(args, backends, config)
    except Exception as exc:  # nxt.locator.BrickNotFoundError, USB/Bluetooth errors
        source.release()
        return None, None, fail(ExitCode.NO_BRICK, f"no NXT brick: {type(exc).__name__}: {exc}")
    return source, drive, None
