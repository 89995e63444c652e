"""Recording from the web view: the frames a person drives by hand, in the :mod:`deploy.catalog` format.

The same rule as ``deploy.record``: a frame is saved only while a drive command is held in
manual mode (the decision row says ``reason = manual`` and ``scale > 0``), at most ``fps``
per second, at the camera's resolution, labelled with the command that was sent for it
(``up``/``left``/``right``). Sessions go to ``<out>/<name>``; an existing name is resumed.
A write that fails (disk full, I/O error) ends the recording (``error`` says why); every frame
flushed before stays readable, and driving goes on.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from deploy.catalog import CatalogWriteError, CatalogWriter
from deploy.record import session_name_problem


class WebRecorder:
    """Start/stop/exclude from the server thread, :meth:`on_decision` from the driver thread."""

    def __init__(self, out: str | Path, fps: float = 10.0, durable: bool = True) -> None:
        if not fps > 0:
            raise ValueError(f"recording fps must be positive, got {fps!r}")
        self.out = Path(out)
        self.fps = fps
        self.durable = durable
        self.lock = threading.Lock()
        self.writer: CatalogWriter | None = None
        self.session: Path | None = None
        self.frames = 0  # frames saved into the current (or last) session by this run
        self.error = ""
        self.saving = False  # the last decision saved (or would have saved) a frame
        self._last_save = 0.0

    @property
    def recording(self) -> bool:
        return self.writer is not None

    def start(self, name: str | None = None) -> Path:
        """Open ``<out>/<name>`` (default: the date and time) and start recording; returns the folder.

        ``ValueError`` for a name that is not a plain folder name, :class:`CatalogWriteError`
        when the folder cannot be written."""
        name = name or time.strftime("%Y%m%d-%H%M%S")
        problem = session_name_problem(name)
        if problem:
            raise ValueError(problem.replace("--session", "session"))
        with self.lock:
            self._close()
            self.writer = CatalogWriter(self.out / name, durable=self.durable)
            self.session = self.writer.dir
            self.frames = 0
            self.error = ""
            self._last_save = 0.0
            return self.session

    def stop(self) -> None:
        """Close the session (manifest marked closed); ``error`` is set if that fails."""
        with self.lock:
            self._close()

    def exclude_recent(self, seconds: float) -> tuple[int, int] | None:
        """Mark the frames of the last ``seconds`` excluded (nothing deleted); the range or None."""
        with self.lock:
            if self.writer is None:
                return None
            try:
                return self.writer.exclude_recent(seconds, "web view")
            except CatalogWriteError as exc:
                self._fail(exc)
                return None

    def on_decision(self, row: dict, frame) -> None:
        """Save ``frame.raw`` labelled with the manual command of ``row`` (rate-limited)."""
        self.saving = self.writer is not None and row["reason"] == "manual" and row["scale"] > 0
        if not self.saving:
            return
        now = time.monotonic()
        if now - self._last_save < 1.0 / self.fps:
            return
        with self.lock:
            if self.writer is None:
                return
            try:
                self.writer.append(frame.raw, row["action"].lower(), t=row["t"])
            except CatalogWriteError as exc:
                self._fail(exc)
                return
            self.frames += 1
            self._last_save = now

    def status(self) -> dict:
        return {"recording": self.recording, "frames_recorded": self.frames, "record_saving": self.saving,
                "record_session": str(self.session) if self.session is not None else None,
                "record_error": self.error or None}

    def _fail(self, exc: CatalogWriteError) -> None:
        self.error = f"recording stopped, cannot write: {exc}"
        self._close()

    def _close(self) -> None:
        writer, self.writer = self.writer, None
        if writer is not None:
            try:
                writer.close()
            except CatalogWriteError as exc:
                self.error = f"{exc}"
