"""Progress bars and "wrote ..." lines for the command-line tools (probe.py, simulate.py, sweeps).

Bars are tqdm bars on stderr, so stdout keeps only results; they are drawn on a terminal only.
``enabled=False`` (the tools' ``--no-progress``, ``progress=false`` in training) switches
them off, and so does the environment variable ``TQDM_DISABLE=1`` for every bar of the
project. :func:`report_written`
prints what a command wrote, one ``wrote PATH`` line per file or folder, on stdout.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

from tqdm.auto import tqdm


def bars_disabled_by_env() -> bool:
    """True when ``TQDM_DISABLE`` is set to a true value (1, true, yes)."""
    return os.environ.get("TQDM_DISABLE", "").strip().lower() in ("1", "true", "yes")


def bar(iterable: Iterable | None = None, desc: str = "", unit: str = "it", enabled: bool = True, *,
        total: float | None = None, leave: bool = False, delay: float = 1.0, **kw: Any) -> tqdm:
    """A tqdm bar on stderr (over ``iterable``, or updated by hand up to ``total``) that appears
    once its job has taken ``delay`` seconds (quick jobs stay quiet) and is cleared when done
    unless ``leave``; a no-op when not ``enabled``, ``TQDM_DISABLE=1``, or stderr is not a
    terminal (a log file or a pipe gets the step lines of :class:`Steps`, not redrawn bars)."""
    return tqdm(iterable, total=total, desc=desc, unit=unit, leave=leave, file=sys.stderr, delay=delay,
                disable=(not enabled) or bars_disabled_by_env() or not _stderr_is_terminal(),
                dynamic_ncols=True, **kw)


def _stderr_is_terminal() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


class Steps:
    """Announces the named steps of a longer job, one line each on stderr, so that no step is
    silent; steps with many items of their own show a :func:`bar` under their line::

        steps = Steps(7, "train")
        steps.next("loading synthetic data")   # train [1/7 00:00] loading synthetic data
        ...
        steps.close()

    Lines go through ``tqdm.write`` and so never break a bar that is running."""

    def __init__(self, total: int, desc: str, enabled: bool = True) -> None:
        self.total, self.desc = total, desc
        self.enabled = enabled and not bars_disabled_by_env()
        self.count = 0
        self.started = time.time()

    def next(self, name: str) -> None:
        """Step ``name`` runs now (the previous one is done)."""
        self.count += 1
        if self.enabled:
            elapsed = tqdm.format_interval(time.time() - self.started)
            tqdm.write(f"{self.desc} [{self.count}/{self.total} {elapsed}] {name}", file=sys.stderr)

    def close(self) -> None:
        """The last step is done."""


def report_written(paths: Iterable[str | Path], stream: Any = None) -> list[Path]:
    """Print ``wrote PATH`` for each existing path (folders end in ``/``); returns those paths."""
    stream = stream or sys.stdout
    shown = []
    for p in paths:
        p = Path(p)
        if p.exists():
            print(f"wrote {p}{'/' if p.is_dir() else ''}", file=stream)
            shown.append(p)
    return shown


def written_since(folder: str | Path, since: float) -> list[Path]:
    """The entries directly in ``folder`` (files and folders) changed at or after ``since``
    (``time.time()``), sorted: what a command that writes into ``folder`` wrote."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    slack = 1.0  # file systems with coarse timestamps
    return sorted(p for p in folder.iterdir() if _changed(p) >= since - slack)


def _changed(path: Path) -> float:
    if path.is_dir():
        stamps = [path.stat().st_mtime] + [q.stat().st_mtime for q in path.rglob("*")]
        return max(stamps)
    return path.stat().st_mtime


# ------------------------------------------------------------------ simulator runs
def expected_decisions(max_time: float, frame_period: float, dt: float, latency_s: float | None) -> int:
    """How many decisions a simulated run makes at most: the time limit over the decision period
    (one camera frame, or a fixed latency when longer; ``latency_s`` None: not known before the run)."""
    period_steps = max(1, int(round(frame_period / dt)))
    if latency_s is not None:
        period_steps = max(period_steps, int(round(latency_s / dt)))
    return max(1, int(math.ceil(max_time / (period_steps * dt))))


def with_decision_bar(policy: Any, progress_bar: tqdm) -> Any:
    """``policy`` (a :class:`~spn_torch.lane.sim.SimPolicy`) wrapped so that each decision ticks
    ``progress_bar``; name, metadata and answers are the policy's own (the tick is a counter
    increment, next to nothing in the measured compute time)."""
    from spn_torch.lane.sim import SimPolicy

    class _Ticking(SimPolicy):
        def __init__(self) -> None:
            self.inner = policy
            self.name, self.needs_frame, self.metadata = policy.name, policy.needs_frame, policy.metadata

        def __call__(self, frames, poses):
            out = self.inner(frames, poses)
            progress_bar.update(1)
            return out

    return _Ticking()


def simulate_with_progress(track: Any, policy: Any, latency: Any, desc: str, enabled: bool = True, leave: bool = False,
                           **kw: Any):
    """:func:`~spn_torch.lane.sim.run_safe` with a bar over the run's decisions (stderr).

    The bar's total is the most decisions the time limit allows; a run that finishes its laps
    early closes the bar at the decisions it made."""
    from spn_torch.lane.sim import Latency, PolicyError, SimConfig, load_sim_policy, run_safe

    cfg = kw.get("config", SimConfig())
    robot = kw.get("robot")
    latency = Latency.parse(latency)
    if not enabled or bars_disabled_by_env() or not _stderr_is_terminal():
        return run_safe(track, policy, latency, **kw)
    try:
        loaded = load_sim_policy(policy, track)
    except PolicyError:
        return run_safe(track, policy, latency, **kw)  # the same failed result, reported the usual way
    speed = robot.forward_speed if robot is not None else 0.2
    max_time = cfg.max_time or 2.0 * cfg.laps * track.length / max(speed, 1e-6)
    fixed = latency.seconds if latency.kind == "fixed" else None
    total = expected_decisions(max_time, cfg.frame_period, cfg.dt, fixed)
    with bar(None, desc, "decision", total=total, leave=leave) as b:
        result = run_safe(track, with_decision_bar(loaded, b), latency, **kw)
        b.total = b.n
        b.refresh()
    return result


def eta_line(done: int, total: int | None, started: float, prefix: str, unit: str = "cells") -> str:
    """``prefix: 12/90 cells done [04:01 elapsed, about 26:09 left]``."""
    elapsed = time.time() - started
    if not total:
        return f"{prefix}: {done} {unit} done [{tqdm.format_interval(elapsed)} elapsed]"
    left = f", about {tqdm.format_interval(elapsed / done * (total - done))} left" if 0 < done < total else ""
    return f"{prefix}: {done}/{total} {unit} done [{tqdm.format_interval(elapsed)} elapsed{left}]"


def format_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)
