"""Progress of a Hydra sweep (``python train.py -m ...``) as a whole, and its table of cells.

:class:`SweepProgressCallback` (registered for every multirun in ``configs/config.yaml``)
counts the sweep's cells when it starts (the basic sweeper's expansion of
``hydra.sweeper.params`` and the command line), then watches the sweep folder from the main
process: each time a cell's ``metrics.json`` appears it prints one line on stderr::

    sweep: 12/90 cells done [04:01 elapsed, about 26:09 left]

That works with any launcher (joblib's worker processes, a cluster) because it only reads the
folders the runs write. When the sweep ends it prints the table of cells (overrides, status,
accuracy, ms per frame, seconds) and writes it to ``cells.md`` in the sweep folder. Switch it
off with ``~hydra.callbacks.sweep_progress`` on the command line. The cells themselves run
without step lines and bars (``train.py`` sets ``progress=false`` in a sweep): two cells
drawing at once would garble the terminal.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from typing import Any, Sequence

from spn_torch.lane.progress import eta_line, format_table

POLL_SECONDS = 1.0


def planned_cells(sweeper_params: dict[str, str], task_overrides: Sequence[str]) -> list[list[str]] | None:
    """The overrides of every cell the basic sweeper will launch, in launch order; None when
    they cannot be worked out (another sweeper's syntax)."""
    try:
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
        from hydra.core.override_parser.overrides_parser import OverridesParser

        lines = [f"{k}={v}" for k, v in (sweeper_params or {}).items()] + list(task_overrides)
        overrides = OverridesParser.create().parse_overrides(lines)
        return [cell for batch in BasicSweeper.split_arguments(overrides, None) for cell in batch]
    except Exception:  # noqa: BLE001 - progress is a courtesy; the sweep runs without it
        return None


def swept_keys(cells: Sequence[Sequence[str]]) -> list[str]:
    """Override keys whose value differs between cells (the sweep's axes), in override order."""
    values: dict[str, set[str]] = {}
    for cell in cells:
        for item in cell:
            key, _, value = item.partition("=")
            values.setdefault(key, set()).add(value)
    return [k for k, v in values.items() if len(v) > 1]


def read_cell(folder: Path) -> dict[str, Any] | None:
    """A finished cell's row (overrides, status, accuracy, ms/frame, seconds), None if unfinished."""
    path = folder / "metrics.json"
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if m.get("status") not in ("ok", "failed"):
        return None
    return {"folder": folder.name, "overrides": _overrides(folder), "status": m.get("status"),
            "error": m.get("error", ""), "accuracy": m.get("accuracy"), "ms_per_frame": m.get("ms_per_frame"),
            "seconds": m.get("total_seconds")}


def _overrides(folder: Path) -> list[str]:
    try:
        import yaml

        return [str(x) for x in yaml.safe_load((folder / ".hydra" / "overrides.yaml").read_text()) or []]
    except (OSError, ValueError, ImportError):
        return []


def _result(row: dict[str, Any]) -> str:
    if row["status"] != "ok":
        return f"failed ({row['error'][:60]})"
    return f"{100 * row['accuracy']:.1f} % / {row['ms_per_frame']:.2f} ms"


def cells_table(rows: Sequence[dict[str, Any]], keys: Sequence[str], planned: int | None = None) -> str:
    """Markdown: one row per cell (its swept overrides, status, accuracy, ms/frame, seconds)."""
    def order(r: dict[str, Any]):
        return (0, int(r["folder"])) if r["folder"].isdigit() else (1, r["folder"])

    body = []
    for r in sorted(rows, key=order):
        given = dict(o.partition("=")[::2] for o in r["overrides"])
        ok = r["status"] == "ok"
        body.append([r["folder"], *(given.get(k, "") for k in keys), r["status"] if ok else f"failed: {r['error'][:60]}",
                     f"{100 * r['accuracy']:.1f}" if ok else "", f"{r['ms_per_frame']:.2f}" if ok else "",
                     f"{r['seconds']:.0f}" if r.get("seconds") is not None else ""])
    text = format_table(["cell", *keys, "status", "accuracy %", "ms/frame", "seconds"], body)
    failed = sum(r["status"] != "ok" for r in rows)
    note = f"{len(rows)} cells finished" + (f" of {planned}" if planned else "") + (f", {failed} failed" if failed else "")
    return text + "\n\n" + note + "\n"


class SweepWatcher:
    """Polls ``sweep_dir/*/metrics.json`` in a thread and prints a line per finished cell."""

    def __init__(self, sweep_dir: Path, cells: list[list[str]] | None, stream: Any = None) -> None:
        self.sweep_dir, self.cells = Path(sweep_dir), cells
        self.keys = swept_keys(cells) if cells else []
        self.total = len(cells) if cells else None
        self.stream = stream or sys.stderr
        self.started = time.time()
        self.rows: dict[str, dict[str, Any]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sweep-progress", daemon=True)

    def start(self) -> "SweepWatcher":
        print(f"sweep: {self.total if self.total else 'an unknown number of'} cells into {self.sweep_dir}"
              + (f" (swept: {', '.join(self.keys)})" if self.keys else ""), file=self.stream, flush=True)
        self._thread.start()
        return self

    def poll(self) -> None:
        """Pick up newly finished cells (written since the sweep started) and report them."""
        for path in sorted(self.sweep_dir.glob("*/metrics.json")):
            folder = path.parent
            if folder.name in self.rows:
                continue
            try:
                if path.stat().st_mtime < self.started - 1.0:
                    continue  # left by an earlier sweep into the same folder
            except OSError:
                continue
            row = read_cell(folder)
            if row is None:
                continue
            self.rows[folder.name] = row
            line = eta_line(len(self.rows), self.total, self.started, "sweep")
            if row["status"] != "ok":  # the run's own log line has the result; a failure is worth repeating
                line += f"; cell {folder.name} {_result(row)}"
            print(line, file=self.stream, flush=True)

    def _run(self) -> None:
        while not self._stop.wait(POLL_SECONDS):
            try:
                self.poll()
            except Exception:  # noqa: BLE001 - never take the sweep down
                pass

    def stop(self) -> str:
        """Stop watching, take the last cells in, write ``cells.md``; returns the table."""
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout=5.0)
        self.poll()
        table = cells_table(list(self.rows.values()), self.keys, self.total)
        (self.sweep_dir / "cells.md").write_text(table)
        return table


try:  # the callback needs Hydra; the functions above do not
    from hydra.experimental.callback import Callback

    class SweepProgressCallback(Callback):
        """Hydra callback: sweep progress on stderr while it runs, the table of cells at its end."""

        def __init__(self) -> None:
            self.watcher: SweepWatcher | None = None

        def __getstate__(self) -> dict:  # launchers pickle the callbacks for their workers; the
            return {}                    # watcher (a thread) stays in the main process

        def __setstate__(self, state: dict) -> None:
            self.watcher = None

        def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
            from omegaconf import OmegaConf

            params = config.hydra.sweeper.get("params")
            params = OmegaConf.to_container(params, resolve=False) if params is not None else {}
            cells = planned_cells({str(k): str(v) for k, v in params.items()}, list(config.hydra.overrides.task))
            sweep_dir = Path(config.hydra.sweep.dir)
            sweep_dir.mkdir(parents=True, exist_ok=True)
            self.watcher = SweepWatcher(sweep_dir, cells).start()

        def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
            if self.watcher is None:
                return
            table = self.watcher.stop()
            print("\n" + table)
            print(f"wrote {self.watcher.sweep_dir / 'cells.md'} (run folders {self.watcher.sweep_dir}/<cell>/)")

except ImportError:  # pragma: no cover
    pass
