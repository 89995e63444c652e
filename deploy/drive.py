"""``python -m deploy.drive --policy policy.pt``: drive the robot with a policy (see docs/robot.md)."""

from __future__ import annotations

import argparse
import sys

from deploy.cli_common import (Parser, add_brick_args, add_camera_args, count, fail, finite, fraction,
                               open_source_and_drive, positive_int, positive_seconds, seconds)
from deploy.spec import ExitCode, PolicyFormatError


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m deploy.drive", description=__doc__)
    p.add_argument("--policy", required=True, help="policy.pt (TorchScript) or policy.npz (numpy runtime)")
    p.add_argument("--threads", type=count, default=0, help="torch intra-op threads (default: torch's choice)")
    add_camera_args(p)
    add_brick_args(p)
    s = p.add_argument_group("safety (the decision rule is deploy.decision.decide, see docs/robot.md)")
    s.add_argument("--camera-timeout", type=positive_seconds, default=1.0,
                   help="stop and exit after this long without a frame (s, default: 1.0)")
    s.add_argument("--decision-timeout", type=seconds, default=0.5,
                   help="motors off after this long without a decision (s, default: 0.5; 0 = off)")
    s.add_argument("--ood", choices=["ignore", "slow", "stop"], default="ignore",
                   help="on a frame the SPN finds unfamiliar (log P(frame) below the policy's ood_threshold): "
                        "ignore (log only), slow (slow factor) or stop (default: ignore)")
    s.add_argument("--ood-threshold", type=finite, default=None,
                   help="override the policy metadata's ood_threshold")
    s.add_argument("--ood-patience", type=positive_int, default=1,
                   help="consecutive unfamiliar frames before --ood acts; one familiar frame resets (default: 1)")
    s.add_argument("--confidence-floor", type=fraction, default=0.0,
                   help="below this max probability, scale the power (default: 0 = off)")
    s.add_argument("--slow-factor", type=fraction, default=0.5,
                   help="power factor while below the floor or unfamiliar with --ood slow (0 = stop; default: 0.5)")
    s.add_argument("--max-decisions", type=count, default=0, help="stop after this many decisions (default: 0 = unlimited)")
    o = p.add_argument_group("output")
    o.add_argument("--log", default="decisions.jsonl", help="decision log, .jsonl or .csv (default: decisions.jsonl; '' = off)")
    o.add_argument("--overlay-video", default=None, help="write the overlay view to this video file (.avi MJPG / .mp4)")
    o.add_argument("--window", choices=("auto", "on", "off"), default="auto", help="overlay window (default: auto = when a display exists)")
    o.add_argument("--keys", choices=("auto", "stdin", "none"), default="auto", help="read q/Esc from the terminal (default: auto = if stdin is a TTY)")
    return p


def _load(args: argparse.Namespace):
    """``(policy, safety, None)`` or ``(None, None, exit status)``: what needs no camera or brick."""
    from deploy.decision import DecisionConfig
    from deploy.driver import SafetyConfig
    from deploy.runtime import describe, load_policy

    decision = DecisionConfig(args.confidence_floor, args.slow_factor, args.ood, args.ood_threshold, args.ood_patience)
    safety = SafetyConfig(args.camera_timeout, args.decision_timeout, args.max_decisions, decision)
    try:
        policy = load_policy(args.policy, args.threads or None)
    except PolicyFormatError as exc:
        return None, None, fail(ExitCode.BAD_POLICY, str(exc))
    if args.ood != "ignore":
        if decision.with_metadata(policy.metadata).ood_threshold is None:
            return None, None, fail(ExitCode.BAD_POLICY, f"{args.policy}: --ood {args.ood} needs an OOD threshold: the "
                                    "metadata has no ood_threshold; give --ood-threshold")
        if not getattr(policy, "has_evidence", hasattr(policy, "predict_with_evidence")):
            return None, None, fail(ExitCode.BAD_POLICY, f"{args.policy}: --ood {args.ood}: this policy gives no "
                                    "log P(frame)")
    print(f"policy: {describe(policy)}", file=sys.stderr)
    return policy, safety, None


def run(args: argparse.Namespace, backends: list | None = None, extension=None) -> int:
    """Run the driver for parsed ``args``; returns the exit code. Everything that can fail
    without the robot (policy, log file) is opened before the brick; whatever fails after the
    brick opened stops the motors and releases the brick.

    ``extension`` (the web view, :mod:`deploy.web`) joins the run: ``wrap(source, drive) ->
    (source, drive)`` right after they opened, ``driver_options() -> dict`` (extra
    :class:`~deploy.driver.Driver` hooks), ``start(driver)`` before the loop -- all three inside
    the guarded setup, so their failure stops the motors -- and ``stop()`` after the loop ended
    (or the setup failed)."""
    from deploy.camera import Camera
    from deploy.decision_log import DecisionLog
    from deploy.driver import Driver
    from deploy.overlay import OverlaySink, display_available
    from deploy.shutdown import stop_motors

    policy, safety, failed = _load(args)
    if failed is not None:
        return failed
    try:
        log = DecisionLog(args.log or None)
    except OSError as exc:
        return fail(ExitCode.BAD_ARGUMENT, f"--log {args.log!r}: cannot open the decision log ({exc.strerror or exc})")
    source, drive, failed = open_source_and_drive(args, backends)
    if failed is not None:
        log.close()
        return failed
    camera = terminal = overlay = None
    try:
        if extension is not None:
            source, drive = extension.wrap(source, drive)
        finite = getattr(source, "finite", False)
        window = args.window == "on" or (args.window == "auto" and display_available())
        overlay = OverlaySink(window, args.overlay_video) if (window or args.overlay_video) else None
        camera = Camera(source, fps=args.replay_fps if finite else 0.0, lockstep=finite and args.replay_fps <= 0)
        camera.start()
        keys = None
        if args.keys == "stdin" or (args.keys == "auto" and sys.stdin.isatty()):
            from deploy.keys import TerminalKeys

            terminal = TerminalKeys().__enter__()
            keys = terminal.poll
        driver = Driver(camera, policy, drive, log, safety, overlay, keys,
                        **(extension.driver_options() if extension is not None else {}))
        if extension is not None:
            extension.start(driver)
    except BaseException as exc:  # noqa: BLE001 - setup after the brick opened: motors off on every path
        error = stop_motors(drive)
        _close_quietly(terminal and (lambda: terminal.__exit__(None, None, None)),
                       camera.stop if camera is not None else source.release, log.close, overlay and overlay.close,
                       extension and extension.stop)
        note = f"; motors-off failed: {error!r}" if error is not None else ""
        if isinstance(exc, KeyboardInterrupt):
            return fail(ExitCode.SIGINT, "interrupted during setup" + note)
        return fail(ExitCode.BRICK_LOST if error is not None else ExitCode.ERROR,
                    f"setup failed: {type(exc).__name__}: {exc}{note}")
    try:
        code = driver.run()
    finally:
        _close_quietly(terminal and (lambda: terminal.__exit__(None, None, None)), extension and extension.stop)
    summary = f"stopped: {driver.reason} after {driver.decisions} decisions (exit {int(code)} {code.name})"
    if driver.labelled:
        summary += f"; agreement with recorded labels {driver.agree}/{driver.labelled} = {driver.agree / driver.labelled:.1%}"
    written = [p for p in (args.log, args.overlay_video) if p]
    if written:
        summary += f"; wrote {', '.join(written)}"
    print(summary, file=sys.stderr)
    return int(code)


def _close_quietly(*closers) -> None:
    for closer in closers:
        if closer:
            try:
                closer()
            except BaseException:  # noqa: BLE001 - the motors are already off
                pass


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
