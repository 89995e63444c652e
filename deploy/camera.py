"""Frame sources and the camera thread that keeps only the latest frame.

Sources (``open_source(spec)``): an integer device index or a video file
(``cv2.VideoCapture``), a recording session folder (``catalog.jsonl``, see
:mod:`deploy.catalog`) or a folder of numbered images (the original robot project's
layout, labels read from ``<folder>_pickle`` when present, through the restricted loader of
:mod:`deploy.safe_pickle`: a pickle that refers to any object is refused; or from the file
names, ``<n>-<label>.png`` such as ``1-right.png``), replayed in the order of ``<n>``. Each has
``read() -> (ok, frame)``, ``release()``, ``finite`` (a file that ends) and optionally ``labels``.

:class:`Camera` reads its source in a thread and keeps only the newest frame, resized to the
policy input ``(45, 80, 3)`` with ``cv2.resize(img, (80, 45))`` (INTER_LINEAR), as the data
pipeline did.
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from deploy.safe_pickle import load_label_pickle
from deploy.spec import FRAME_HEIGHT, FRAME_WIDTH, LABEL_NAMES


def resize_frame(img: np.ndarray) -> np.ndarray:
    """BGR uint8 ``(H, W, 3)`` -> ``(45, 80, 3)`` like the data pipeline (cv2 INTER_LINEAR)."""
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"camera frame must be uint8 BGR (H, W, 3), got {img.dtype} {img.shape}")
    if img.shape[:2] == (FRAME_HEIGHT, FRAME_WIDTH):
        return np.ascontiguousarray(img)
    return cv2.resize(img, (FRAME_WIDTH, FRAME_HEIGHT))


class VideoSource:
    """``cv2.VideoCapture`` over a device index or a video file."""

    def __init__(self, spec: int | str, width: int | None = None, height: int | None = None) -> None:
        self.cap = _quiet_open(spec)
        self.finite = not isinstance(spec, int)
        self.labels = None
        if not self.cap.isOpened():
            raise OSError(f"camera {spec!r}: cv2.VideoCapture could not open it")
        if width:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self.fps = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)

    def read(self) -> tuple[bool, np.ndarray | None]:
        return self.cap.read()

    def release(self) -> None:
        self.cap.release()


def _quiet_open(spec: int | str) -> "cv2.VideoCapture":
    """``cv2.VideoCapture(spec)`` without OpenCV's own warnings for a device that is not there
    (the caller reports it, with what to do instead)."""
    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is None or not isinstance(spec, int):
        return cv2.VideoCapture(spec)
    level = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_ERROR)
    try:
        return cv2.VideoCapture(spec)
    finally:
        logging.setLogLevel(level)


class FolderSource:
    """Frames of a recording session (``catalog.jsonl``) or a folder of numbered images."""

    finite = True
    fps = 0.0

    def __init__(self, folder: str | Path) -> None:
        folder = Path(folder)
        self.labels: list[int | None] = []
        self.paths: list[Path] = []
        if (folder / "catalog.jsonl").exists():
            from deploy.catalog import read_catalog

            frames, labels, _ = read_catalog(folder)
            self._frames = list(frames)
            self.labels = [int(v) for v in labels]
        else:
            files = [p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")]
            if not files:
                raise OSError(f"camera {str(folder)!r}: folder has no catalog.jsonl and no images")
            files.sort(key=_frame_order)
            names = self._pickle_labels(folder.with_name(folder.name + "_pickle"))
            self.paths = files
            self._frames = None
            self.labels = [_label_index(names.get(p.stem) or _name_label(p.stem)) for p in files]
        self.pos = 0

    @staticmethod
    def _pickle_labels(path: Path) -> dict:
        if not path.exists():
            return {}
        return {str(k): str(v) for k, v in load_label_pickle(path).items()}  # RefusedPickle names the file

    def read(self) -> tuple[bool, np.ndarray | None]:
        count = len(self._frames) if self._frames is not None else len(self.paths)
        if self.pos >= count:
            return False, None
        i = self.pos
        self.pos += 1
        if self._frames is not None:
            return True, self._frames[i]
        img = cv2.imread(str(self.paths[i]), cv2.IMREAD_COLOR)
        return (img is not None), img

    def release(self) -> None:
        self.pos = 1 << 62


NAMED_FRAME = re.compile(r"(\d+)[-_ ]([A-Za-z]+)")


def _frame_order(path: Path) -> tuple:
    """Numbered frames (``12.png``, ``12-left.png``) by their number, then the rest by name."""
    m = NAMED_FRAME.fullmatch(path.stem)
    if path.stem.isdigit() or m:
        return (0, int(m.group(1) if m else path.stem), path.stem)
    return (1, 0, path.stem)


def _name_label(stem: str) -> str | None:
    """The label a file name carries (``1-right`` -> ``right``), else None."""
    m = NAMED_FRAME.fullmatch(stem)
    return m.group(2).lower() if m else None


def _label_index(name: str | None) -> int | None:
    return LABEL_NAMES.index(name) if name in LABEL_NAMES else None


def open_source(spec: str | int, width: int | None = None, height: int | None = None):
    """A frame source for ``spec``: device index (``"0"``), video file, or folder."""
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
        return VideoSource(int(spec), width, height)
    path = Path(spec)
    if path.is_dir():
        return FolderSource(path)
    if not path.exists():
        raise OSError(f"camera {spec!r}: no such device index, video file or folder")
    return VideoSource(str(path))


@dataclass
class Frame:
    """One captured frame: ``image`` ``(45, 80, 3)`` uint8 BGR, ``raw`` as captured."""

    seq: int
    t: float  # time.monotonic() at capture
    image: np.ndarray
    raw: np.ndarray
    label: int | None = None


class Camera:
    """Reads ``source`` in a daemon thread, keeping only the latest frame.

    ``fps``: pace a finite source (0 = as fast as read); ``lockstep``: the reader waits until
    each frame was taken (replay decides on every frame). ``latest(timeout)`` returns the next
    frame newer than the last one returned, or None after ``timeout`` seconds. ``finished`` is
    set when a finite source ends; ``failures`` counts failed reads.
    """

    def __init__(self, source, fps: float = 0.0, lockstep: bool = False, retry_s: float = 0.01) -> None:
        self.source = source
        self.fps = fps
        self.lockstep = lockstep
        self.retry_s = retry_s
        self.failures = 0
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._taken = -1
        self._seq = 0
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)

    def start(self) -> "Camera":
        self._thread.start()
        return self

    def _run(self) -> None:
        labels = getattr(self.source, "labels", None) or []
        next_t = time.monotonic()
        try:
            while not self._stop.is_set():
                ok, img = self.source.read()
                if not ok or img is None:
                    self.failures += 1
                    if getattr(self.source, "finite", False):
                        break
                    time.sleep(self.retry_s)
                    continue
                frame = Frame(self._seq, time.monotonic(), resize_frame(img), img,
                              labels[self._seq] if self._seq < len(labels) else None)
                with self._cond:
                    if self.lockstep:
                        self._cond.wait_for(lambda: self._taken >= self._seq - 1 or self._stop.is_set())
                    self._latest = frame
                    self._seq += 1
                    self._cond.notify_all()
                if self.fps > 0:
                    next_t += 1.0 / self.fps
                    time.sleep(max(0.0, next_t - time.monotonic()))
        except BaseException as exc:  # reported to the consumer through finished + error
            self._error = exc
        finally:
            self.finished.set()
            with self._cond:
                self._cond.notify_all()

    @property
    def error(self) -> BaseException | None:
        return self._error

    def latest(self, timeout: float) -> Frame | None:
        """The newest frame not returned before, waiting up to ``timeout`` s; None if none came."""
        with self._cond:
            ok = self._cond.wait_for(
                lambda: (self._latest is not None and self._latest.seq > self._taken) or self.finished.is_set(),
                timeout,
            )
            if not ok or self._latest is None or self._latest.seq <= self._taken:
                return None
            self._taken = self._latest.seq
            self._cond.notify_all()
            return self._latest

    def stop(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=2.0)
        try:
            self.source.release()
        except Exception:
            pass
