"""Training-side input errors are named up front (issue 13, item 11): keys, types, counts, splits."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from spn_torch.lane.config_check import InvalidConfig, check_config
from spn_torch.lane.data import DataError, write_npy_dataset
from spn_torch.lane.datasets import load_lane_data
from spn_torch.lane.pipeline import ConfigError, run
from spn_torch.lane.render import make_dataset

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"


def composed(*overrides: str) -> dict:
    with initialize_config_dir(config_dir=str(CONFIGS), version_base=None):
        return OmegaConf.to_container(compose(config_name="config", overrides=list(overrides)), resolve=True)


@pytest.mark.parametrize("overrides,message", [
    (["+learning_rate=0.1"], r"top level: unknown field\(s\) \['learning_rate'\]"),
    (["+data.n_trian=10"], r"data: unknown field\(s\) \['n_trian'\] \(did you mean 'n_train'\?\); \S*data/synthetic\.yaml"),
    (["+model.lr=0.1"], r"model: unknown field\(s\) \['lr'\]; \S*model/spn\.yaml allows \['dtype', 'name'\]"),
    (["data=npy", "data.dir=/x", "+data.tracks=3"], r"data: unknown field\(s\) \['tracks'\]; \S*data/npy\.yaml"),
    (["structure=learnspn", "+structure.pvalu=0.1"], r"structure: unknown field\(s\) \['pvalu'\] \(did you mean 'pvalue'\?\)"),
    (["data.n_train=-5"], r"data\.n_train must be >= 0, got -5"),
    (["data.n_train=abc"], r"data\.n_train must be int like its default 500 in \S*synthetic\.yaml, got 'abc'"),
    (["progress=maybe"], r"progress must be bool like its default True in \S*config\.yaml, got 'maybe'"),
    (["model.dtype=float16"], r"model\.dtype must be one of \['float32', 'float64'\], got 'float16'"),
])
def test_bad_configs_are_named_before_anything_runs(overrides, message, tmp_path) -> None:
    cfg = composed(*overrides)
    with pytest.raises(InvalidConfig, match=message):
        check_config(cfg)
    with pytest.raises(ConfigError, match=message):  # the pipeline's own error type, before any data is loaded
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_documented_optional_fields_and_nulls_pass() -> None:
    check_config(composed("weights.patience=3", "structure=learnspn", "+structure.threads=1", "model.dtype=float64"))
    check_config(composed("data=npy", "data.dir=/x", "data.n_train=null", "model=cnn", "model.epochs=1"))
    check_config(composed("experiment=table2"))


def test_a_group_that_gains_a_field_needs_no_code_change(tmp_path) -> None:
    shutil.copytree(CONFIGS, tmp_path / "configs")
    with open(tmp_path / "configs" / "data" / "synthetic.yaml", "a") as f:
        f.write("blur: 0.5\n")
    cfg = composed("+data.blur=1")
    with pytest.raises(InvalidConfig, match="blur"):
        check_config(cfg)
    check_config(cfg, config_dir=tmp_path / "configs")
    cfg["data"]["blur"] = "strong"
    with pytest.raises(InvalidConfig, match=r"data\.blur must be float"):
        check_config(cfg, config_dir=tmp_path / "configs")


def npy_folder(tmp_path: Path, train_labels=None, n_test: int = 30) -> Path:
    frames, labels = make_dataset(90, seed=3, n_tracks=2)
    train = (frames, labels) if train_labels is None else (frames[: len(train_labels)], np.asarray(train_labels))
    write_npy_dataset(tmp_path, {"train": train, "test": (frames[:n_test], labels[:n_test]),
                                 "valid": (frames[:0], labels[:0])})
    return tmp_path


@pytest.mark.parametrize("train_labels,n_test,message", [
    ([], 30, r"train_labels\.npy \(data\.n_train=None\): the train split is empty"),
    ([1] * 12, 30, r"train_labels\.npy \(data\.n_train=None\): the train split holds only action LEFT \(12 frames\)"),
    (None, 0, r"test_labels\.npy \(data\.n_test=None\): the test split is empty"),
])
def test_unusable_splits_are_named(tmp_path, train_labels, n_test, message) -> None:
    root = npy_folder(tmp_path, train_labels, n_test)
    with pytest.raises(DataError, match=message):
        load_lane_data({"source": "npy", "dir": str(root), "n_train": None, "n_test": None, "n_valid": 0})


def test_balanced_draw_on_a_one_class_file_names_it(tmp_path) -> None:
    root = npy_folder(tmp_path, [2] * 20)
    with pytest.raises(DataError, match=r"train_labels\.npy \(data\.n_train=9\): balanced_draw: class 0 \(up\) is absent"):
        load_lane_data({"source": "npy", "dir": str(root), "n_train": 9, "n_test": 6})


def test_recording_with_no_test_frames_is_named(shared_dir) -> None:
    cfg = {"source": "pi_car", "dir": str(shared_dir / "data" / "pi_car_recording"), "test_fraction": 0.0}
    with pytest.raises(DataError, match=r"pi_car_recording \(test split of data\.source=pi_car, data\.test_fraction=0\.0\)"):
        load_lane_data(cfg)
    with pytest.raises(DataError, match=r"data\.test_fraction must be a number in \[0, 1\), got 'x'"):
        load_lane_data({**cfg, "test_fraction": "x"})


def test_train_py_reports_a_bad_field_in_one_line_and_exits_2(tmp_path) -> None:
    res = subprocess.run([sys.executable, "train.py", "data.n_train=-5", f"hydra.run.dir={tmp_path / 'run'}"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    text = res.stdout + res.stderr
    assert "data.n_train must be >= 0, got -5" in text and "Traceback" not in text
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert saved["status"] == "failed" and "ConfigError" in saved["error"] and "Traceback" in saved["traceback"]
