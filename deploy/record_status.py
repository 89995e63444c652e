"""What the recorder shows while it runs: the key held (the label being recorded) and the frames saved.

* In the preview window (:func:`draw_status`): a band over the top of the enlarged frame,
  ``LEFT  123 frames`` (``stopped`` in grey when no drive key is held, red while recording).
* In the terminal (:class:`StatusLine`): one line on stderr, rewritten in place on a TTY
  (``\\r``), or a new line on each change of the held key when stderr is a file or a pipe, so a
  log gets no flood.
"""

from __future__ import annotations

import sys
import time

import numpy as np

HELP = "arrows/wasd drive, space stops, x excludes the last seconds, q quits"


def status_text(state: str, frames: int) -> str:
    """``"holding LEFT, 123 frames saved"``, or ``"stopped (no key held), 123 frames saved"``."""
    held = "stopped (no key held)" if state == "stop" else f"holding {state.upper()}"
    return f"{held}, {frames} frame{'s' if frames != 1 else ''} saved"


def draw_status(image: np.ndarray, state: str, frames: int) -> np.ndarray:
    """A copy of the BGR ``image`` ``(h, w, 3)`` with the held key and the frame count drawn on top."""
    import cv2

    out = image.copy()
    h, w = out.shape[:2]
    band = max(18, h // 9)
    cv2.rectangle(out, (0, 0), (w, band), (0, 0, 0), -1)
    moving = state != "stop"
    colour = (60, 60, 230) if moving else (170, 170, 170)  # red while frames are being recorded
    label = f"REC {state.upper()}" if moving else "stopped"
    scale = band / 30.0
    cv2.putText(out, f"{label}  {frames} frames", (6, band - max(4, band // 5)), cv2.FONT_HERSHEY_SIMPLEX,
                scale, colour, max(1, int(round(scale * 2))), cv2.LINE_AA)
    return out


class StatusLine:
    """The recorder's status on ``stream`` (stderr): in place on a TTY, else one line per change of key."""

    def __init__(self, stream=None, min_interval: float = 0.2) -> None:
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval = min_interval
        self.shown: tuple[str, int] | None = None
        self.last = 0.0

    def update(self, state: str, frames: int) -> None:
        """Show ``state`` / ``frames`` if they changed (at most every ``min_interval`` s for counts)."""
        now = time.monotonic()
        if self.shown == (state, frames):
            return
        key_changed = self.shown is None or self.shown[0] != state
        if not key_changed and (not self.tty or now - self.last < self.min_interval):
            return
        self.shown, self.last = (state, frames), now
        text = status_text(state, frames)
        if self.tty:
            self.stream.write(f"\r{text} ({HELP})\x1b[K")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def end(self) -> None:
        """Leave the in-place line before the summary is printed."""
        if self.tty and self.shown is not None:
            self.stream.write("\n")
            self.stream.flush()
        self.shown = None
