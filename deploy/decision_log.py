"""Per-decision log: JSON lines (default) or CSV, chosen by the file suffix, flushed per row.

Fields: ``t`` (unix time of the command), ``frame`` (camera sequence number), ``p_up``,
``p_left``, ``p_right``, ``action`` (UP/LEFT/RIGHT), ``scale`` (power factor from
:func:`deploy.decision.decide`, 0 = stopped), ``reason`` (``confident``, ``unsure``,
``unfamiliar``, ``unsure+unfamiliar``), ``log_px`` (log P(frame) or empty), ``unfamiliar``
(below the OOD threshold), ``latency_ms`` (frame taken -> command sent), ``policy_ms``,
``frame_age_ms`` (capture -> frame taken), ``label`` (recorded label in replay, else empty).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import IO

FIELDS = ("t", "frame", "p_up", "p_left", "p_right", "action", "scale", "reason", "log_px", "unfamiliar", "latency_ms",
          "policy_ms", "frame_age_ms", "label")


class DecisionLog:
    """Append rows to ``path`` (``.csv`` -> CSV with a header, anything else -> JSONL); None = off."""

    def __init__(self, path: str | Path | None) -> None:
        self.rows = 0
        self._f: IO[str] | None = None
        self._csv = None
        if path is None:
            return
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(path, "a", newline="")
        if path.suffix.lower() == ".csv":
            self._csv = csv.DictWriter(self._f, fieldnames=FIELDS)
            if self._f.tell() == 0:
                self._csv.writeheader()

    def write(self, row: dict) -> None:
        self.rows += 1
        if self._f is None:
            return
        if self._csv is not None:
            self._csv.writerow({k: row.get(k, "") for k in FIELDS})
        else:
            self._f.write(json.dumps(row) + "\n")
        self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
