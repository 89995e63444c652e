"""Sweeps beyond one machine: launcher presets, the missing-plugin message, a real 2-cell sweep
through hydra-submitit-launcher's submitit_local, and the collector (docs/cluster.md)."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from spn_torch.lane import collect, launchers
from spn_torch.lane.reports import collect_runs, write_sweep_tables

REPO = Path(__file__).resolve().parents[1]
TINY = ["structure=learnspn", "weights=s", "data.n_train=60", "data.n_test=20", "data.tracks=3", "augment=none",
        "data.calibration_frames=20", "data.calibration_tracks=2",
        "latency_repeats=2", "tensorboard=false", "closed_loop.enabled=false"]  # the closed loop: test_pipeline.py
HAVE_SUBMITIT = importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is not None


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(REPO / "configs"), version_base=None):
        return compose("config", overrides=overrides, return_hydra_config=True)


def test_default_launcher_is_joblib_with_two_jobs() -> None:
    launcher = _compose([]).hydra.launcher
    assert launcher._target_.endswith("JoblibLauncher") and launcher.n_jobs == 2


@pytest.mark.skipif(not HAVE_SUBMITIT, reason="hydra-submitit-launcher not installed (pip install -e '.[slurm]')")
def test_slurm_preset_takes_command_line_settings() -> None:
    launcher = _compose(["hydra/launcher=slurm", "hydra.launcher.partition=cpu_short",
                         "hydra.launcher.array_parallelism=30", "hydra.launcher.timeout_min=20"]).hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert (launcher.partition, launcher.array_parallelism, launcher.timeout_min) == ("cpu_short", 30, 20)
    assert launcher.cpus_per_task == 2 and launcher.mem_gb == 8  # the preset's own values
    assert launcher.submitit_folder.endswith("/.submitit/%j")  # job logs inside the sweep folder


def test_requested_launcher_reads_the_command_line() -> None:
    assert launchers.requested_launcher(["-m", "preprocess=q2,q4", "hydra/launcher=submitit_slurm"]) == "submitit_slurm"
    assert launchers.requested_launcher(["+hydra/launcher=ray"]) == "ray"
    assert launchers.requested_launcher(["preprocess=q2", "hydra.launcher.n_jobs=1"]) is None


def test_missing_launcher_plugin_names_the_extra(monkeypatch) -> None:
    monkeypatch.setattr(launchers, "plugin_installed", lambda plugin: False)
    msg = launchers.missing_launcher_message(["-m", "hydra/launcher=submitit_slurm", "preprocess=q2,q4"])
    assert "hydra-submitit-launcher" in msg and 'pip install -e ".[cluster]"' in msg and "docs/cluster.md" in msg
    assert launchers.missing_launcher_message(["-m", "hydra/launcher=joblib"]) is None  # not a cluster launcher
    monkeypatch.setattr(launchers, "plugin_installed", lambda plugin: True)
    assert launchers.missing_launcher_message(["-m", "hydra/launcher=submitit_slurm"]) is None


@pytest.mark.skipif(launchers.plugin_installed(launchers.RAY), reason="hydra-ray-launcher is installed here")
def test_train_py_with_an_uninstalled_launcher_says_what_to_install() -> None:
    res = subprocess.run([sys.executable, "train.py", "-m", "hydra/launcher=ray", "preprocess=q2,q4"], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert 'pip install -e ".[cluster]"' in res.stderr and "hydra-ray-launcher" in res.stderr
    assert "Traceback" not in res.stderr and "ConfigCompositionException" not in res.stderr


# ------------------------------------------------------------------ a real sweep through submitit_local
@pytest.fixture(scope="module")
def submitit_sweep(tmp_path_factory) -> Path:
    """Three tiny cells through submitit_local; cell 2 gets the signal a scheduler sends at the
    time limit (SIGUSR2 from submitit, --signal=USR2@120 on Slurm) as soon as it has started."""
    if not HAVE_SUBMITIT:
        pytest.skip("hydra-submitit-launcher not installed (pip install -e '.[slurm]')")
    sweep = tmp_path_factory.mktemp("sweep") / "multirun"
    cmd = [sys.executable, "train.py", "-m", "hydra/launcher=submitit_local", *TINY, "preprocess=binarize,q2,q3",
           "hydra.launcher.timeout_min=10", "+hydra.launcher.max_num_timeout=0",  # past the limit, no requeue
           f"hydra.sweep.dir={sweep}"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        started = sweep / "2" / ".hydra" / "overrides.yaml"  # Hydra writes it just before the run starts
        deadline = time.time() + 240
        while not started.is_file() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.1)
        job_id = yaml.safe_load((sweep / "2" / ".hydra" / "hydra.yaml").read_text())["hydra"]["job"]["id"]
        children = Path(f"/proc/{job_id}/task/{job_id}/children").read_text().split()  # the local controller's task
        assert len(children) == 1 and not (sweep / "2" / "metrics.json").exists()
        os.kill(int(children[0]), signal.SIGUSR2)
        out, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-3000:]
    return sweep


def test_submitit_local_sweep_runs_cells_as_jobs_and_collects(submitit_sweep, tmp_path, capsys) -> None:
    jobs = sorted(p.name for p in (submitit_sweep / ".submitit").iterdir() if p.name != "%j")
    assert len(jobs) == 3  # one submitit job per cell, each with its logs
    rows = collect_runs(submitit_sweep)
    assert [r["run"] for r in rows] == ["0", "1", "2"] and sorted(r["job_id"] for r in rows) == jobs
    for cell in ("0", "1"):
        m = json.loads((submitit_sweep / cell / "metrics.json").read_text())
        assert m["status"] == "ok" and 0.0 <= m["accuracy"] <= 1.0
    assert collect.main([str(submitit_sweep), "--out", str(tmp_path), "--strict"]) == 1
    out = capsys.readouterr().out
    assert "3 cells, 2 ok, 1 failed" in out
    table2 = (tmp_path / "table2.md").read_text()
    for cell, symbol in (("0", "B"), ("1", "Q2")):
        m = json.loads((submitit_sweep / cell / "metrics.json").read_text())
        assert f"| {symbol} | {100 * m['accuracy']:.1f} / {m['ms_per_frame']:.2f} |" in table2
    assert len((tmp_path / "table3.md").read_text().splitlines()) == 4  # header, rule, the two good cells


def test_a_cell_signalled_at_the_time_limit_leaves_metrics_json_with_the_reason(submitit_sweep, tmp_path) -> None:
    m = json.loads((submitit_sweep / "2" / "metrics.json").read_text())
    assert m["status"] == "failed" and "UncompletedJobError" in m["error"] and "timed-out" in m["error"]
    row = collect_runs(submitit_sweep)[2]
    assert row["status"] == "failed" and row["preprocess"] == "q3"
    assert row["error"].startswith("killed at the time limit (hydra.launcher.timeout_min)")
    write_sweep_tables(submitit_sweep, tmp_path)
    table2 = (tmp_path / "table2.md").read_text()
    assert "| Q3 | failed |" in table2 and "Failed cells (1 of 3):" in table2 and "killed at the time limit" in table2


def test_collector_lists_killed_and_never_started_cells_of_a_copied_submitit_sweep(submitit_sweep, tmp_path, capsys) -> None:
    copy = tmp_path / "from_cluster"  # a sweep copied off the cluster: paths in hydra.yaml point elsewhere
    shutil.copytree(submitit_sweep, copy)
    (copy / "1" / "metrics.json").unlink()  # killed by the scheduler: no metrics.json
    job = collect_runs(copy)[1]["job_id"]
    with (copy / ".submitit" / job / f"{job}_0_log.err").open("a") as fh:
        fh.write(f"slurmstepd: error: *** JOB {job} ON node7 CANCELLED AT 2026-12-16T17:00:00 DUE TO TIME LIMIT ***\n")
    plan = (copy / "multirun.yaml").read_text()
    assert "- preprocess=binarize,q2,q3\n" in plan
    (copy / "multirun.yaml").write_text(plan.replace("- preprocess=binarize,q2,q3\n", "- preprocess=binarize,q2,q3,q4\n"))

    assert collect.main([str(copy), "--strict"]) == 1
    out = capsys.readouterr().out
    assert "4 cells, 1 ok, 3 failed" in out
    rows = {r["run"]: r for r in csv.DictReader((copy / "table2.csv").open())}
    assert rows["0"]["status"] == "ok"
    assert rows["1"]["status"] == "failed" and "no metrics.json" in rows["1"]["error"]
    assert f"{job}/{job}_0_log.err: slurmstepd: error: *** JOB {job}" in rows["1"]["error"]
    assert "DUE TO TIME LIMIT" in rows["1"]["error"]
    assert rows["#3"]["status"] == "failed" and rows["#3"]["preprocess"] == "q4"
    assert rows["#3"]["error"].startswith("never started")
    table2 = (copy / "table2.md").read_text()
    assert "| Q2 | failed |" in table2 and "| Q4 | failed |" in table2
    assert "Failed cells (3 of 4):" in table2 and "DUE TO TIME LIMIT" in table2


# ------------------------------------------------------------------ the collector on hand-made cells
def _cell(folder: Path, metrics: dict | None, preprocess: str, raw: str | None = None) -> None:
    (folder / ".hydra").mkdir(parents=True)
    cfg = {"model": {"name": "spn"}, "structure": {"name": "learnspn"}, "weights": {"method": "s"},
           "preprocess": {"method": preprocess}}
    (folder / ".hydra" / "config.yaml").write_text(json.dumps(cfg))  # JSON is YAML
    (folder / ".hydra" / "overrides.yaml").write_text(f"- preprocess={preprocess}\n")
    if raw is not None:
        (folder / "metrics.json").write_text(raw)
    elif metrics is not None:
        (folder / "metrics.json").write_text(json.dumps({**metrics, "config": cfg}))


def test_collector_never_drops_failed_running_missing_or_unreadable_cells(tmp_path, capsys) -> None:
    sweep = tmp_path / "day" / "10-00-00"  # collected from a folder above the sweep, cells at depth 2
    ok = {"status": "ok", "accuracy": 0.8, "ms_per_frame": 0.5, "edges": 100, "parameters": 50, "total_seconds": 3.0}
    _cell(sweep / "0", ok, "binarize")
    _cell(sweep / "1", {"status": "failed", "error": "MemoryError: structure learning"}, "q2")
    _cell(sweep / "2", {"status": "running"}, "q3")
    _cell(sweep / "10", None, "q4")
    _cell(sweep / "11", None, "q5", raw='{"status": "ok", "accur')
    (sweep / "0" / "tensorboard").mkdir()
    assert collect.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "5 cells, 1 ok, 4 failed" in out
    rows = {r["run"]: r for r in collect_runs(tmp_path)}
    assert list(rows) == [f"day/10-00-00/{c}" for c in ("0", "1", "2", "10", "11")]  # natural order
    reasons = {k.rsplit("/", 1)[1]: r["error"] for k, r in rows.items()}
    assert reasons["0"] == "" and rows["day/10-00-00/0"]["accuracy"] == 0.8
    assert reasons["1"] == "MemoryError: structure learning"
    assert "metrics.json says 'running'" in reasons["2"] and "killed" in reasons["2"]
    assert reasons["10"].startswith("no metrics.json")
    assert reasons["11"].startswith("metrics.json unreadable")
    assert all(rows[k]["status"] == "failed" for k in list(rows)[1:])
    table2 = (tmp_path / "table2.md").read_text()
    assert "| B | 80.0 / 0.50 |" in table2
    for symbol in ("Q2", "Q3", "Q4", "Q5"):
        assert f"| {symbol} | failed |" in table2
    assert "MemoryError: structure learning" in table2


def test_collector_on_a_folder_without_cells_says_so(tmp_path, capsys) -> None:
    assert collect.main([str(tmp_path)]) == 2
    assert "no sweep cells" in capsys.readouterr().err
    assert collect.main([str(tmp_path / "absent")]) == 2
