"""The camera view with P(UP), P(LEFT), P(RIGHT) and the chosen action drawn on it.

:func:`draw_overlay` returns a new BGR image (the frame scaled by ``scale``, bars and labels
below it). :class:`OverlaySink` shows it in a window when a display exists and/or writes it
to a video file.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from deploy.spec import ACTIONS
_COLORS = ((0, 200, 0), (0, 160, 255), (255, 120, 0))


def draw_overlay(frame: np.ndarray, probs, action: int, scale: int = 4, note: str = "") -> np.ndarray:
    """BGR ``(H, W, 3)`` frame -> BGR ``(H*scale + 60, W*scale, 3)`` annotated image."""
    h, w = frame.shape[:2]
    view = cv2.resize(frame, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    panel = np.full((60, view.shape[1], 3), 30, np.uint8)
    out = np.vstack([view, panel])
    bar_w = view.shape[1] // 3
    for i, (name, p) in enumerate(zip(ACTIONS, probs)):
        x0 = i * bar_w + 4
        y1 = out.shape[0] - 6
        height = int(round(float(p) * 36))
        cv2.rectangle(out, (x0, y1 - height), (x0 + bar_w - 8, y1), _COLORS[i], -1)
        thick = 2 if i == action else 1
        cv2.putText(out, f"{name} {float(p):.2f}", (x0, view.shape[0] + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), thick, cv2.LINE_AA)
    cv2.rectangle(out, (0, 0), (view.shape[1] - 1, view.shape[0] - 1), _COLORS[action], 2)
    cv2.putText(out, ACTIONS[action] + (f" {note}" if note else ""), (6, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.7,
                _COLORS[action], 2, cv2.LINE_AA)
    return out


def display_available() -> bool:
    """True when a GUI window can be opened (a display, and an OpenCV built with highgui)."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    try:
        cv2.namedWindow("spn-probe", cv2.WINDOW_AUTOSIZE)
        cv2.destroyWindow("spn-probe")
        return True
    except cv2.error:
        return False


class OverlaySink:
    """Window and/or video output; ``show(img)`` returns the ``cv2.waitKeyEx`` code or -1."""

    def __init__(self, window: bool = False, video: str | None = None, fps: float = 10.0) -> None:
        self.window = window
        self.video_path = video
        self.fps = fps
        self.writer = None

    def show(self, img: np.ndarray) -> int:
        if self.video_path:
            if self.writer is None:
                fourcc = cv2.VideoWriter_fourcc(*("MJPG" if self.video_path.endswith(".avi") else "mp4v"))
                self.writer = cv2.VideoWriter(self.video_path, fourcc, self.fps, (img.shape[1], img.shape[0]))
                if not self.writer.isOpened():
                    raise OSError(f"overlay video {self.video_path!r}: cv2.VideoWriter could not open it")
            self.writer.write(img)
        if self.window:
            cv2.imshow("spn lane following", img)
            return cv2.waitKeyEx(1)
        return -1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None
        if self.window:
            try:
                cv2.destroyAllWindows()
            except cv2.error:
                pass
