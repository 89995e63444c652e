"""The recording format: an append-only JSON-lines catalog beside a folder of images.

Layout of one session folder::

    <session>/manifest.json      # written atomically (temp file + os.replace)
    <session>/catalog.jsonl      # one line per frame, appended and fsync'd as it comes
    <session>/exclusions.jsonl   # appended ranges of excluded frames ("deleted" stretches)
    <session>/images/000123.png  # cv2-encoded BGR frames, fsync'd before their catalog line

Catalog line: ``{"index": 123, "image": "images/000123.png", "label": "up", "t": 1718000000.1,
"excluded": false}``; labels ``up``/``left``/``right`` (0/1/2). Exclusion line:
``{"start": 100, "end": 140, "reason": "key x", "t": ...}`` (inclusive indices). A crash can
leave at most a truncated last line (skipped and reported) and an image without a line
(ignored); everything flushed before it stays readable. Resuming a session first drops such a
cut-off last line (a complete last line that only lacks its newline gets one), so new records
never glue onto it. A write that fails (disk full, I/O error) raises :class:`CatalogWriteError`
after removing what it half wrote (the image file, the catalog line's bytes, the manifest's
temp file). Image paths are relative to the session: an absolute path or one with ``..`` is
refused by the reader.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from deploy.spec import FRAME_HEIGHT, FRAME_WIDTH, INPUT_SHAPE, LABEL_NAMES

FORMAT = "deploy.catalog/1"


class CatalogWriteError(OSError):
    """Writing the recording failed (disk full, I/O error); what was flushed before stays readable."""


def _write_error(exc: OSError, message: str) -> CatalogWriteError:
    err = CatalogWriteError(message)
    err.errno = exc.errno  # ENOSPC for a full disk
    return err


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _unlink_quietly(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a fsync'd temp file and ``os.replace``; on failure the temp
    file is removed and the old ``path`` (if any) is untouched."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        _unlink_quietly(tmp)
        raise
    _fsync_dir(path.parent)


def repair_tail(path: Path) -> bytes:
    """Make a JSON-lines file end with a complete line before appending to it.

    A last line without its newline is a write cut off by a crash: when it still parses as a
    JSON object it gets its newline, otherwise it is truncated away. Returns the dropped bytes.
    """
    if not path.exists():
        return b""
    raw = path.read_bytes()
    if not raw or raw.endswith(b"\n"):
        return b""
    start = raw.rfind(b"\n") + 1
    tail = raw[start:]
    try:
        complete = isinstance(json.loads(tail), dict)
    except ValueError:
        complete = False
    with open(path, "r+b") as f:
        if complete:
            f.seek(0, os.SEEK_END)
            f.write(b"\n")
        else:
            f.truncate(start)
        f.flush()
        os.fsync(f.fileno())
    return b"" if complete else tail


def image_path_problem(image: str) -> str:
    """Why a catalog image path may not be read ("" when it is a plain path inside the session)."""
    parts = Path(image).parts
    if not image or Path(image).is_absolute() or image.startswith(("/", "\\")) or ":" in (parts[0] if parts else ""):
        return f"image path {image!r} is absolute (must be relative to the session folder)"
    if ".." in parts or ".." in image.replace("\\", "/").split("/"):
        return f"image path {image!r} contains '..' (it would leave the session folder)"
    return ""


class CatalogWriter:
    """Append frames with labels to a session folder (created, or resumed if it exists).

    ``append(frame, label)`` writes ``images/NNNNNN.png`` (fsync), then the catalog line
    (flush + fsync) and returns the frame index; ``exclude(start, end)`` marks a range.
    On resume, ``dropped`` maps a file name to the cut-off last line removed from it.
    Failed writes raise :class:`CatalogWriteError` and leave no partial file or line behind.
    """

    def __init__(self, session_dir: str | Path, durable: bool = True) -> None:
        self.dir = Path(session_dir)
        self.images = self.dir / "images"
        self.durable = durable
        self.catalog_path = self.dir / "catalog.jsonl"
        self.exclusions_path = self.dir / "exclusions.jsonl"
        self.times: list[tuple[int, float]] = []
        self.dropped: dict[str, bytes] = {}
        self._catalog = self._exclusions = None
        try:
            self.images.mkdir(parents=True, exist_ok=True)
            for path in (self.catalog_path, self.exclusions_path):
                tail = repair_tail(path)
                if tail:
                    self.dropped[path.name] = tail
            self.next_index = self._count_existing()
            self._catalog = open(self.catalog_path, "ab", buffering=0)
            self._exclusions = open(self.exclusions_path, "ab", buffering=0)
            self.write_manifest(closed=False)
        except OSError as exc:
            self._close_files()
            raise _write_error(exc, f"{self.dir}: cannot open the session for writing ({exc})") from None

    def _count_existing(self) -> int:
        if not self.catalog_path.exists():
            return 0
        last = -1
        for line in self.catalog_path.read_bytes().splitlines():
            try:
                last = max(last, int(json.loads(line)["index"]))
            except (ValueError, KeyError, TypeError):
                continue
        return last + 1

    def write_manifest(self, closed: bool) -> None:
        manifest = {
            "format": FORMAT,
            "labels": list(LABEL_NAMES),
            "next_index": self.next_index,
            "closed": closed,
            "updated": time.time(),
        }
        write_atomic(self.dir / "manifest.json", json.dumps(manifest, indent=1).encode())

    def _append_line(self, f, record: dict) -> None:
        """Append one line (unbuffered: all of it, or nothing -- a failed write is cut back off)."""
        data = (json.dumps(record) + "\n").encode()
        start = f.seek(0, os.SEEK_END)
        try:
            done = 0
            while done < len(data):
                done += f.write(data[done:])
            if self.durable:
                os.fsync(f.fileno())
        except OSError as exc:
            try:
                f.truncate(start)
            except OSError:
                pass
            raise _write_error(exc, f"{f.name}: cannot append a line ({exc})") from None

    def append(self, frame: np.ndarray, label: str, t: float | None = None) -> int:
        """Save one BGR uint8 frame ``(H, W, 3)`` with label ``up``/``left``/``right``."""
        if label not in LABEL_NAMES:
            raise ValueError(f"label must be one of {LABEL_NAMES}, got {label!r}")
        index = self.next_index
        name = f"images/{index:06d}.png"
        ok, png = cv2.imencode(".png", frame)
        if not ok:
            raise ValueError(f"cv2.imencode failed for frame {index} ({frame.dtype} {frame.shape})")
        try:
            with open(self.dir / name, "wb") as f:
                f.write(png.tobytes())
                f.flush()
                if self.durable:
                    os.fsync(f.fileno())
            if self.durable:
                _fsync_dir(self.images)
        except OSError as exc:
            _unlink_quietly(self.dir / name)
            raise _write_error(exc, f"{self.dir / name}: cannot write the frame ({exc})") from None
        t = time.time() if t is None else t
        try:
            self._append_line(self._catalog, {"index": index, "image": name, "label": label, "t": t, "excluded": False})
        except CatalogWriteError:
            _unlink_quietly(self.dir / name)  # no line, no frame: the next index reuses the name
            raise
        self.next_index += 1
        self.times.append((index, t))
        return index

    def exclude(self, start: int, end: int, reason: str = "") -> None:
        """Mark frames ``start..end`` (inclusive) excluded; nothing is deleted."""
        self._append_line(self._exclusions, {"start": int(start), "end": int(end), "reason": reason, "t": time.time()})

    def exclude_recent(self, seconds: float, reason: str = "recent") -> tuple[int, int] | None:
        """Exclude the frames appended in the last ``seconds``; returns the range or None."""
        now = time.time()
        recent = [i for i, t in self.times if now - t <= seconds]
        if not recent:
            return None
        self.exclude(recent[0], recent[-1], reason)
        return recent[0], recent[-1]

    def _close_files(self) -> None:
        for f in (self._catalog, self._exclusions):
            if f is not None and not f.closed:
                try:
                    f.close()
                except OSError:
                    pass

    def close(self) -> None:
        """Close the files and mark the manifest closed (:class:`CatalogWriteError` if that fails;
        the catalog lines written so far are complete either way)."""
        if self._catalog is None or self._catalog.closed:
            return
        self._close_files()
        try:
            self.write_manifest(closed=True)
        except OSError as exc:
            raise _write_error(exc, f"{self.dir / 'manifest.json'}: cannot update the manifest ({exc})") from None


@dataclass
class CatalogReport:
    """What :func:`read_catalog` did: frames read, entries skipped (path, line, reason), exclusions."""

    session: str
    read: int = 0
    excluded: int = 0
    skipped: list[tuple[str, int, str]] = field(default_factory=list)

    def __str__(self) -> str:
        lines = [f"{self.session}: {self.read} frames, {self.excluded} excluded, {len(self.skipped)} skipped"]
        lines += [f"  {path}:{line}: {reason}" for path, line, reason in self.skipped]
        return "\n".join(lines)


def _read_jsonl(path: Path, report: CatalogReport) -> list[tuple[int, dict]]:
    """Parsed ``(line_number, record)`` pairs; bad lines go to ``report.skipped``."""
    if not path.exists():
        return []
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    out = []
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        last = n == len(lines)  # no trailing newline: the write was cut off
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            why = "truncated last line (cut off by a crash?)" if last else f"invalid JSON ({exc})"
            report.skipped.append((str(path), n, why))
            continue
        out.append((n, rec))
    return out


def _excluded_ranges(session: Path, report: CatalogReport) -> list[tuple[int, int]]:
    ranges = []
    for n, rec in _read_jsonl(session / "exclusions.jsonl", report):
        try:
            ranges.append((int(rec["start"]), int(rec["end"])))
        except (KeyError, TypeError, ValueError):
            report.skipped.append((str(session / "exclusions.jsonl"), n, "exclusion needs integer start and end"))
    return ranges


def read_catalog(
    session_dir: str | Path, include_excluded: bool = False
) -> tuple[np.ndarray, np.ndarray, CatalogReport]:
    """Read one session: frames uint8 ``(n, 45, 80, 3)`` BGR, labels int64 ``(n,)``, report.

    Frames of another size are resized with ``cv2.resize(img, (80, 45))`` (INTER_LINEAR, as
    the original converter). Excluded frames are dropped unless ``include_excluded``.
    Unreadable entries are skipped and listed in the report with their path and reason.
    """
    session = Path(session_dir)
    report = CatalogReport(str(session))
    catalog = session / "catalog.jsonl"
    if not catalog.exists():
        raise FileNotFoundError(f"{session}: no catalog.jsonl (not a recording session)")
    ranges = _excluded_ranges(session, report)
    frames, labels, seen = [], [], set()
    for n, rec in _read_jsonl(catalog, report):
        where = (str(catalog), n)
        try:
            index, image, label = int(rec["index"]), str(rec["image"]), rec["label"]
        except (KeyError, TypeError, ValueError):
            report.skipped.append((*where, "entry needs index, image and label"))
            continue
        if label not in LABEL_NAMES:
            report.skipped.append((*where, f"label {label!r} is not one of {LABEL_NAMES}"))
            continue
        if index in seen:
            report.skipped.append((*where, f"duplicate index {index}"))
            continue
        seen.add(index)
        problem = image_path_problem(image)
        if problem:
            report.skipped.append((*where, problem))
            continue
        if not include_excluded and (rec.get("excluded") or any(a <= index <= b for a, b in ranges)):
            report.excluded += 1
            continue
        path = session / image
        img = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
        if img is None:
            report.skipped.append((str(path), n, "image missing or unreadable"))
            continue
        if img.shape[:2] != (FRAME_HEIGHT, FRAME_WIDTH):
            img = cv2.resize(img, (FRAME_WIDTH, FRAME_HEIGHT))
        frames.append(img)
        labels.append(LABEL_NAMES.index(label))
    report.read = len(frames)
    data = np.stack(frames) if frames else np.zeros((0, *INPUT_SHAPE), np.uint8)
    return data, np.asarray(labels, dtype=np.int64), report
