"""A first run that explains itself: progress lines and bars, 'wrote' lines, the sweep's cell
count and table, names by configuration, the recorder's status, replay labels in file names."""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from spn_torch.lane import progress, sweep_progress
from spn_torch.lane.studies import Model, choose_model, policy_names

REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ progress helpers
def test_steps_announce_each_step_and_can_be_silenced(capsys, monkeypatch) -> None:
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    steps = progress.Steps(3, "job")
    steps.next("first")
    steps.next("second thing")
    steps.close()
    err = capsys.readouterr().err.splitlines()
    assert [line.split("] ")[1] for line in err] == ["first", "second thing"]
    assert err[0].startswith("job [1/3 00:00]") and err[1].startswith("job [2/3 ")
    progress.Steps(2, "quiet", enabled=False).next("x")
    monkeypatch.setenv("TQDM_DISABLE", "1")
    progress.Steps(2, "env").next("y")
    assert capsys.readouterr().err == ""


def test_expected_decisions_and_written_lines(tmp_path) -> None:
    assert progress.expected_decisions(10.0, 1 / 30, 0.01, None) == 334  # one decision per 3 steps
    assert progress.expected_decisions(10.0, 1 / 30, 0.01, 0.5) == 20  # a fixed latency paces them
    started = time.time()
    (tmp_path / "report.md").write_text("x")
    (tmp_path / "iter0").mkdir()
    (tmp_path / "iter0" / "metrics.json").write_text("{}")
    out = io.StringIO()
    shown = progress.report_written(progress.written_since(tmp_path, started), out)
    assert out.getvalue().splitlines() == [f"wrote {tmp_path / 'iter0'}/", f"wrote {tmp_path / 'report.md'}"]
    assert len(shown) == 2
    assert progress.eta_line(3, 10, time.time() - 30, "sweep").startswith("sweep: 3/10 cells done [00:30 elapsed, about 01:")


# ------------------------------------------------------------------ sweeps
def test_planned_cells_expand_params_and_command_line() -> None:
    cells = sweep_progress.planned_cells({"structure": "learnspn,clusterarch", "weights": "hd,d,s"},
                                         ["preprocess=q4,binarize", "data.n_train=100"])
    assert len(cells) == 12 and cells[0] == ["structure=learnspn", "weights=hd", "preprocess=q4", "data.n_train=100"]
    assert sweep_progress.swept_keys(cells) == ["structure", "weights", "preprocess"]
    assert sweep_progress.planned_cells({}, ["weights=hd"]) == [["weights=hd"]]


def _cell(sweep: Path, name: str, overrides: list[str], metrics: dict) -> None:
    folder = sweep / name
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    (folder / "metrics.json").write_text(json.dumps(metrics))


def test_sweep_watcher_counts_cells_and_writes_the_table(tmp_path) -> None:
    cells = [["weights=hd", "preprocess=q4"], ["weights=s", "preprocess=q4"], ["weights=hd", "preprocess=b"]]
    err = io.StringIO()
    watcher = sweep_progress.SweepWatcher(tmp_path, cells, stream=err)
    _cell(tmp_path, "0", cells[0], {"status": "ok", "accuracy": 0.768, "ms_per_frame": 1.5, "total_seconds": 29.0})
    _cell(tmp_path, "1", cells[1], {"status": "failed", "error": "ValueError: bad weights"})
    _cell(tmp_path, "2", cells[2], {"status": "running"})  # not finished: not counted
    watcher.poll()
    watcher.poll()  # nothing new: no second line
    lines = err.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith("sweep: 1/3 cells done") and lines[1].startswith("sweep: 2/3 cells done")
    assert "cell 1 failed (ValueError: bad weights)" in lines[1]
    table = watcher.stop()
    assert (tmp_path / "cells.md").read_text() == table
    rows = [line for line in table.splitlines() if line.startswith("| ")]
    assert rows[0] == "| cell | weights | preprocess | status | accuracy % | ms/frame | seconds |"
    assert rows[1] == "| 0 | hd | q4 | ok | 76.8 | 1.50 | 29 |"
    assert rows[2].startswith("| 1 | s | q4 | failed: ValueError: bad weights")
    assert "2 cells finished of 3, 1 failed" in table


def test_sweep_callback_survives_pickling() -> None:
    import pickle

    cb = sweep_progress.SweepProgressCallback()
    cb.watcher = sweep_progress.SweepWatcher(Path("."), None)
    assert pickle.loads(pickle.dumps(cb)).watcher is None


# ------------------------------------------------------------------ names by configuration
def test_policy_names_use_the_training_configuration(tmp_path) -> None:
    run = tmp_path / "25"
    run.mkdir()
    (run / "policy.pt").write_bytes(b"")
    cfg = {"model": {"name": "spn"}, "structure": {"name": "learnspn"}, "weights": {"method": "d"},
           "preprocess": {"method": "q3_eq"}}
    (run / "metrics.json").write_text(json.dumps({"status": "ok", "accuracy": 0.814, "ms_per_frame": 0.74, "config": cfg}))
    bare = tmp_path / "other" / "policy.pt"
    bare.parent.mkdir()
    bare.write_bytes(b"")
    names = policy_names([str(run / "policy.pt"), "expert", str(bare)])
    assert list(names) == ["learnspn/d/q3_eq@25", "expert", "other"]
    # choose --table4-models finds a model by that name in a sweep keyed by it
    sweep = {"results": {"learnspn/d/q3_eq@25": [{"latency_s": 0.0, "in_lane_pct": 90.0, "failed": 0, "runs": 1}]}}
    model = Model("learnspn/d/q3_eq@25", str(run / "policy.pt"), 0.814, 0.74)
    assert choose_model(sweep, {"accurate": model})["choice"] == "accurate"


# ------------------------------------------------------------------ robot side
def test_replay_labels_and_order_from_file_names(tmp_path, shared_dir) -> None:
    import cv2

    from deploy.camera import FolderSource

    src = FolderSource(shared_dir / "data" / "robot_frames")
    assert [p.name for p in src.paths] == ["1-right.png", "2-left.png", "3-up.png", "4-up.png"]
    assert src.labels == [2, 1, 0, 0]
    img = np.zeros((45, 80, 3), np.uint8)
    for name in ("10-up.png", "2-left.png", "3-forward.png", "notes.png"):
        cv2.imwrite(str(tmp_path / name), img)
    src = FolderSource(tmp_path)
    assert [p.name for p in src.paths] == ["2-left.png", "3-forward.png", "10-up.png", "notes.png"]
    assert src.labels == [1, None, 0, None]


def test_recorder_status_line_and_preview_band() -> None:
    from deploy.record_status import StatusLine, draw_status, status_text

    assert status_text("left", 1) == "holding LEFT, 1 frame saved"
    assert status_text("stop", 12) == "stopped (no key held), 12 frames saved"

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Tty()
    line = StatusLine(tty, min_interval=0.0)
    line.update("stop", 0)
    line.update("left", 3)
    line.update("left", 3)  # unchanged: nothing written
    line.end()
    assert tty.getvalue().count("\r") == 2 and "\rholding LEFT, 3 frames saved" in tty.getvalue()
    log = io.StringIO()  # not a terminal: a line per change of key only
    line = StatusLine(log)
    for state, frames in (("up", 0), ("up", 1), ("up", 2), ("right", 3)):
        line.update(state, frames)
    assert log.getvalue().splitlines() == ["holding UP, 0 frames saved", "holding RIGHT, 3 frames saved"]
    frame = np.full((135, 240, 3), 200, np.uint8)
    shown = draw_status(frame, "left", 7)
    assert shown.shape == frame.shape and (frame == 200).all()  # the input is not drawn on
    assert (shown[:10] != 200).any() and (shown[-50:] == 200).all()


def test_drive_without_camera_says_how_to_replay(tmp_path) -> None:
    sys.path.insert(0, str(REPO / "tests"))
    from test_deploy_support import write_policies

    _, npz = write_policies(tmp_path / "p")
    res = subprocess.run([sys.executable, "-m", "deploy.drive", "--policy", str(npz), "--dry-run", "--camera", "97",
                          "--log", ""], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert res.returncode == 4
    assert "(exit 4 NO_CAMERA)" in res.stderr and "--camera ../shared/data/robot_frames" in res.stderr
    assert "WARN" not in res.stderr  # OpenCV's own device warnings are not shown


# ------------------------------------------------------------------ a training run and probe.py
@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("run") / "spn"
    cmd = [sys.executable, "train.py", "preprocess=binarize", "structure=learnspn", "weights=s", "data.n_train=90", "data.n_test=30",
           "data.tracks=3", "data.calibration_frames=20", "data.calibration_tracks=2", "structure.min_instances=100",
           "latency_repeats=5", "closed_loop.tracks=[square]", "closed_loop.heldout_kinds=[]", "closed_loop.distance_m=0.4",
           f"hydra.run.dir={out}"]
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    return out, res


def test_training_prints_steps_then_one_summary_and_what_it_wrote(trained_run) -> None:
    out, res = trained_run
    text = res.stdout + res.stderr
    steps = [line for line in res.stderr.splitlines() if line.startswith("train [")]
    assert [re.match(r"train \[(\d)/8 \d\d:\d\d\] \w", s).group(1) for s in steps] == list("12345678")
    assert "rendering 90 training and 30 test frames" in steps[0] and "timing 5 single-frame calls" in steps[6] and "closed-loop score" in steps[7]
    assert re.search(r"closed loop at pi3 \(\d+ ms\): \d+% in lane, \d+% finished", text)
    assert text.count("accuracy ") == 1 and '{"accuracy"' not in text  # the summary once, no JSON copy
    wrote = [line for line in text.splitlines() if "wrote " in line]
    assert len(wrote) == 1 and f"wrote {out}/: metrics.json, policy.npz, policy.pt, structure.json, tensorboard/" in wrote[0]
    assert "--logdir" in wrote[0]


def test_probe_names_models_and_reports_what_it_wrote(trained_run, capsys, monkeypatch, shared_dir) -> None:
    sys.path.insert(0, str(REPO))
    import probe

    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    out, _ = trained_run
    res = probe.probe(str(out), n=20, shift_n=4, shared=shared_dir, fractions=(0.0, 0.5), do_insight=False,
                      progress=True)  # the pictures: tests/test_insight.py
    err = capsys.readouterr().err
    steps = re.findall(r"^probe \[(\d)/6 \d\d:\d\d\] ", err, flags=re.M)
    assert steps == list("123456")
    assert "learnspn/s/binarize log P(x)" in res["ood_auc"]["dark"]
    assert probe.written(res) == [f"wrote {out / 'probe.json'}", f"wrote {out / 'probe' / 'reliability.png'}"]
    assert (out / "probe.json").is_file() and (out / "probe" / "reliability.png").is_file()


def test_sweep_callback_with_and_without_sweeper_params(tmp_path, capsys) -> None:
    from omegaconf import OmegaConf

    for i, sweeper in enumerate(({}, {"params": {"weights": "hd,s"}})):
        cfg = OmegaConf.create({"hydra": {"sweeper": sweeper, "overrides": {"task": ["preprocess=q2,q4"]},
                                          "sweep": {"dir": str(tmp_path / str(i))}}})
        cb = sweep_progress.SweepProgressCallback()
        cb.on_multirun_start(cfg)
        assert cb.watcher.total == 2 * (i + 1)
        cb.on_multirun_end(cfg)
        assert f"0 cells finished of {2 * (i + 1)}" in (tmp_path / str(i) / "cells.md").read_text()
    assert "wrote " in capsys.readouterr().out
