"""Find every cell of a sweep folder, wherever it ran, and say why each unfinished cell failed.

A *cell* is one run of a sweep: a folder holding ``metrics.json`` or Hydra's ``.hydra/``. The
folder is searched at any depth (one sweep ``multirun/DAY/TIME/``, a whole day of sweeps, or the
folder a cluster's results were copied into), skipping hidden folders (``.submitit/``,
``.hydra/``) and TensorBoard logs. Each cell gets a status and a reason:

* ``ok``: ``metrics.json`` with ``"status": "ok"``;
* ``failed``: ``metrics.json`` with ``"status": "failed"`` (its ``error``), ``metrics.json``
  still saying ``running`` or missing although Hydra started the cell (killed: time limit,
  out of memory, cancelled - the last telling line of the scheduler's log is added where the
  submitit launcher left one under ``.submitit/<job id>/``), or unreadable;
* ``failed`` too for a cell the sweep planned (its ``multirun.yaml``) that has no folder at
  all: the job never started.

Nothing here needs Hydra or submitit; ``yaml`` (PyYAML) reads Hydra's files.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import yaml

REASON_PATTERNS = re.compile(r"due to time limit|cancelled|oom|out of memory|killed|memoryerror|error|exception|"
                             r"timed out|preempt", re.IGNORECASE)
SKIP_FOLDERS = {"tensorboard", "__pycache__"}


def find_cell_folders(root: str | Path) -> list[Path]:
    """Every cell folder under ``root`` (``root`` itself when it is one), in natural order."""
    root = Path(root)
    if _is_cell(root):
        return [root]
    found = []
    for folder, subdirs, _ in os.walk(root):
        path = Path(folder)
        if path != root and _is_cell(path):
            found.append(path)
            subdirs[:] = []  # cells do not nest
            continue
        subdirs[:] = [d for d in subdirs if not d.startswith(".") and d not in SKIP_FOLDERS]
    return sorted(found, key=lambda p: natural_key(p.relative_to(root).as_posix()))


def natural_key(text: str) -> list[Any]:
    """Sort key putting ``2`` before ``10``."""
    return [(0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", text) if t]


def _is_cell(path: Path) -> bool:
    return (path / "metrics.json").is_file() or (path / ".hydra" / "config.yaml").is_file()


def _load_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return None


def read_cell(folder: Path) -> dict[str, Any]:
    """``{"status", "reason", "metrics", "config", "overrides", "job_id"}`` of one cell folder."""
    overrides = [str(o) for o in (_load_yaml(folder / ".hydra" / "overrides.yaml") or [])]
    hydra_cfg = (_load_yaml(folder / ".hydra" / "hydra.yaml") or {}).get("hydra", {})
    job_id = str((hydra_cfg.get("job") or {}).get("id") or "")
    metrics: dict[str, Any] = {}
    path = folder / "metrics.json"
    if path.is_file():
        try:
            metrics = json.loads(path.read_text())
            status = metrics.get("status")
            if status == "ok":
                reason = ""
            elif status == "failed":
                reason = str(metrics.get("error") or "failed without an error message")
                if "UncompletedJobError" in reason:  # submitit's answer to the scheduler's time-limit signal
                    reason = f"killed at the time limit (hydra.launcher.timeout_min): {reason}"
            else:
                reason = f"metrics.json says '{status}': the cell was killed before it finished"
        except (OSError, ValueError) as err:
            status, reason = "unreadable", f"metrics.json unreadable ({type(err).__name__}: {err})"
    else:
        status, reason = "missing", "no metrics.json: the cell was killed (time limit, memory, cancel) or is still running"
    if status not in ("ok", "failed"):
        log_line = scheduler_reason(folder, hydra_cfg, job_id)
        if log_line:
            reason += f"; {log_line}"
    config = metrics.get("config") or _load_yaml(folder / ".hydra" / "config.yaml") or {}
    return {"status": "ok" if status == "ok" else "failed", "reason": reason, "metrics": metrics,
            "config": config, "overrides": overrides, "job_id": job_id}


def scheduler_reason(folder: Path, hydra_cfg: dict[str, Any], job_id: str) -> str:
    """The last telling line (time limit, cancel, out of memory, an error) of the submitit logs
    of the cell's job (``.submitit/<id>/<id>_0_log.err``, then ``.out``; else the last line),
    naming the file; empty when there are none (joblib, Ray, a run without a scheduler)."""
    if not job_id:
        return ""
    for logs in _submitit_folders(folder, hydra_cfg, job_id):
        files = [logs / f"{job_id}_0_log.err", logs / f"{job_id}_0_log.out"]
        texts = [(f, _lines(f)) for f in files]
        for telling_only in (True, False):
            for f, lines in texts:
                picked = [ln for ln in lines if REASON_PATTERNS.search(ln)] if telling_only else lines
                if picked:
                    return f"{logs.name}/{f.name}: {picked[-1][:240]}"
    return ""


def _submitit_folders(folder: Path, hydra_cfg: dict[str, Any], job_id: str) -> list[Path]:
    """Where the job's submitit logs are: ``.submitit/<id>`` next to the cell or in a folder above
    it (the sweep may have been copied off the cluster), then the path the launcher recorded."""
    candidates = [parent / ".submitit" / job_id for parent in [folder, *folder.parents][:4]]
    pattern = str((hydra_cfg.get("launcher") or {}).get("submitit_folder") or "")
    sweep_dir = str((hydra_cfg.get("sweep") or {}).get("dir") or "")
    if pattern:
        candidates.append(Path(pattern.replace("${hydra.sweep.dir}", sweep_dir).replace("%j", job_id)))
    return [c for c in candidates if c.is_dir()]


def _lines(path: Path) -> list[str]:
    try:
        return [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return []


def planned_but_missing(root: str | Path, cells: list[Path]) -> list[dict[str, Any]]:
    """Cells that a sweep under ``root`` planned (its ``multirun.yaml``) but that have no folder:
    ``{"sweep", "job_num", "overrides"}`` each."""
    from spn_torch.lane.sweep_progress import planned_cells

    root = Path(root)
    missing = []
    for plan in sorted(root.rglob("multirun.yaml")):
        if any(part.startswith(".") for part in plan.relative_to(root).parts[:-1]):
            continue
        hydra_cfg = (_load_yaml(plan) or {}).get("hydra", {})
        params = (hydra_cfg.get("sweeper") or {}).get("params") or {}
        task = (hydra_cfg.get("overrides") or {}).get("task") or []
        planned = planned_cells({str(k): str(v) for k, v in params.items()}, [str(t) for t in task])
        if not planned:
            continue
        have = {_override_key(_load_yaml(c / ".hydra" / "overrides.yaml") or []) for c in cells
                if plan.parent in c.parents}
        for num, overrides in enumerate(planned):
            if _override_key(overrides) not in have:
                missing.append({"sweep": plan.parent, "job_num": num, "overrides": list(overrides)})
    return missing


def _override_key(overrides: list[Any]) -> tuple[str, ...]:
    """Overrides compared as Hydra writes them (``tensorboard=false`` and ``=False`` alike)."""
    return tuple(sorted(str(o).lower() for o in overrides))
