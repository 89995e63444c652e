"""Stopping safely: motors off that no signal can interrupt and no error can cut short.

:func:`signals_deferred` swaps the SIGINT/SIGTERM handlers for ones that only record the
signal, so a second Ctrl-C during the few milliseconds of motors-off cannot raise
``KeyboardInterrupt`` halfway through it (Python runs handlers in the main thread between
bytecodes; a handler that does not raise lets interrupted system calls resume). Off the
main thread it does nothing (handlers can only be set there, and only run there).

:func:`stop_motors` closes a drive and catches everything (``BaseException`` included), so a
caller's cleanup always goes on; the drive's own stop tries every port before re-raising.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator

DEFERRED = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def signals_deferred() -> Iterator[list[int]]:
    """Inside the block SIGINT/SIGTERM are recorded (yielded list of signal numbers), not acted on."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return
    saved = {}
    try:
        for sig in DEFERRED:
            saved[sig] = signal.signal(sig, lambda signum, _frame: received.append(signum))
        yield received
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def stop_motors(drive) -> BaseException | None:
    """``drive.close()`` (motors off on every port, then release) with signals deferred.

    Returns the first error raised (None when the motors went off cleanly); never raises.
    """
    with signals_deferred():
        try:
            drive.close()
        except BaseException as exc:  # noqa: BLE001 - reported by the caller, cleanup goes on
            return exc
    return None
