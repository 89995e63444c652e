"""Train a lane-following policy: ``python train.py [group=option ...]`` (Hydra).

Examples::

    python train.py                                   # synthetic data, binarized, convspn, Adam on the CLL
    python train.py data=npy data.dir=/data preprocess=q4 structure=learnspn weights=d
    python train.py -m experiment=table2              # the paper's Table 2 sweep

Each run writes metrics.json, policy.pt (+ policy.npz), structure.json and TensorBoard logs
into its Hydra run folder. In a sweep a failing run records its error in metrics.json and the
others go on.
"""

from __future__ import annotations

import logging
import math
import sys
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from spn_torch.lane.data import DataError
from spn_torch.lane.pipeline import ConfigError, run, write_metrics

#: exit status of a single run stopped by a bad configuration field or bad input data
BAD_INPUT_EXIT = 2

log = logging.getLogger("train")


def summary_line(m: dict) -> str:
    val = m.get("validation_accuracy")
    cal = m.get("calibration") or {}
    return (
        f"accuracy {m['accuracy']:.3f} (train {m['train_accuracy']:.3f}"
        + (f", validation {val:.3f}" if val is not None else "") + ") | "
        f"ECE {cal.get('ece_raw', float('nan')):.3f} -> {cal.get('ece', float('nan')):.3f} ({temperature_part(cal)}) | "
        f"{m['ms_per_frame']:.3f} ms/frame | structure {m['structure_seconds']:.1f} s, weights {m['weight_seconds']:.1f} s"
        + restart_part(m.get("restarts")) + ", "
        f"total {m['total_seconds']:.1f} s | sum nodes {m.get('sum_nodes')}, edges {m['edges']}"
        + closed_loop_part(m.get("closed_loop")) + f" | {m['policy']}"
    )


def restart_part(rs: dict | None) -> str:
    """`` (restart 2 of 4 by val_acc, 0.702 / 0.688 / 0.712 / 0.695)`` when ``weights.restarts`` > 1."""
    if not rs:
        return ""
    scores = " / ".join(f"{r[rs['select']]:.3f}" for r in rs["runs"])
    return f" (restart {rs['chosen']} of {len(rs['runs'])} by {rs['select']}: {scores}; all {rs['seconds']:.1f} s)"


def temperature_part(cal: dict) -> str:
    """``T 1.25``; with the evidence map also its floor and slope, e.g. ``T 1.25, by evidence from
    0.95 (slope -0.0021/nat)``: T(x) never below 0.95, higher for frames the network finds less likely."""
    text = f"T {cal.get('temperature', 1.0):.2f}"
    tmap = cal.get("temperature_map")
    if tmap:
        text += f", by evidence from {math.exp(tmap['log_t_lo']):.2f} (slope {tmap['slope']:.3g}/nat)"
    return text


def closed_loop_part(cl: dict | None) -> str:
    """`` | closed loop ...`` for the summary line: in-lane and finished fractions at the device."""
    if not cl or cl.get("status") == "disabled":
        return ""
    if cl.get("status") != "ok":
        return f" | closed loop {cl.get('status')}: {cl.get('error')}"
    overall = cl.get("overall") or {}
    device = (cl.get("device") or {}).get("name", "?")
    return (f" | closed loop at {device} ({1000 * cl.get('latency_s', float('nan')):.0f} ms): "
            f"{overall.get('in_lane', float('nan')):.0%} in lane, {overall.get('finished', float('nan')):.0%} finished")


@hydra.main(version_base=None, config_path="configs", config_name="config")
def main(cfg: DictConfig) -> float | None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    plain = OmegaConf.to_container(cfg, resolve=True)
    sweeping = HydraConfig.get().mode == RunMode.MULTIRUN
    if sweeping:  # parallel cells drawing bars would garble the terminal; SweepProgressCallback reports cells
        plain["progress"] = False
    fail_fast = cfg.get("fail_fast")
    fail_fast = (not sweeping) if fail_fast is None else bool(fail_fast)
    try:
        metrics = run(plain, run_dir)
    except Exception as err:  # a failed run records why; a sweep goes on
        write_metrics(run_dir, {"status": "failed", "error": f"{type(err).__name__}: {err}",
                                "traceback": traceback.format_exc(), "config": plain})
        if fail_fast and isinstance(err, (ConfigError, DataError)):  # the user's input: its message is the report
            log.error("%s (traceback in %s)", err, run_dir / "metrics.json")
            sys.exit(BAD_INPUT_EXIT)
        log.error("run failed: %s: %s", type(err).__name__, err)
        if fail_fast:
            raise
        return None
    if sweeping:  # one line per cell; the sweep's own progress and table come from SweepProgressCallback
        cell = " ".join(HydraConfig.get().overrides.task)
        log.info("cell %s (%s): %s", HydraConfig.get().job.num, cell, summary_line(metrics))
    else:
        log.info(summary_line(metrics))
        log.info(written_line(run_dir))
    return metrics["accuracy"]


def written_line(run_dir: Path) -> str:
    """Where the run's files are, and how to look at them."""
    names = [p.name + ("/" if p.is_dir() else "") for p in sorted(run_dir.iterdir()) if not p.name.startswith(".")]
    line = f"wrote {run_dir}/: {', '.join(names)}"
    if (run_dir / "tensorboard").is_dir():
        line += f" (curves: {tensorboard_command()} --logdir {run_dir})"
    return line


def tensorboard_command() -> str:
    """The ``tensorboard`` script next to this Python (``.venv/bin/tensorboard``), as a user can type it."""
    script = Path(sys.executable).with_name("tensorboard")
    if not script.exists():
        return "tensorboard"
    try:
        return str(script.relative_to(Path.cwd()))
    except ValueError:
        return str(script)


if __name__ == "__main__":
    from spn_torch.lane.launchers import missing_launcher_message

    if (missing := missing_launcher_message(sys.argv[1:])) is not None:  # before Hydra's traceback
        print(missing, file=sys.stderr)
        sys.exit(2)
    sys.exit(main())
