"""End to end: configs compose, a tiny run trains and exports, policy.pt loads without the project."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from spn_torch.lane.data import write_npy_dataset
from spn_torch.lane.pipeline import ConfigError, predict, run
from spn_torch.lane.render import make_dataset

REPO = Path(__file__).resolve().parents[1]
CONFIGS = str(REPO / "configs")


def compose_cfg(overrides: list[str]) -> dict:
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        cfg = compose(config_name="config", overrides=overrides)
    return OmegaConf.to_container(cfg, resolve=True)


TINY = [
    "data.n_train=150", "data.n_test=60", "data.tracks=3", "data.calibration_frames=20", "data.calibration_tracks=2", "preprocess=binarize", "structure=learnspn",
    "weights=hd", "structure.min_instances=60", "weights.epochs=2", "progress=false", "latency_repeats=5",
    "augment=none", "closed_loop.tracks=[square]", "closed_loop.heldout_kinds=[polygon]", "closed_loop.distance_m=0.4",
]
TINY_CONV = [
    "data.n_train=120", "data.n_test=40", "data.tracks=3", "data.calibration_frames=20", "data.calibration_tracks=2", "structure.components=2", "structure.channels=[2,2,2,3]",
    "weights.epochs=2", "augment.copies=1", "progress=false", "latency_repeats=5", "tensorboard=false",
    "closed_loop.enabled=false",
]


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        ["data=npy", "data.dir=/tmp/x", "preprocess=q7_eq", "structure=clusterarch", "weights=d"],
        ["data=pi_car", "data.dir=/tmp/x", "structure=learnspn_dbscan", "weights=em", "model=cnn"],
        ["data=recording", "data.dir=/tmp/x", "weights=s", "model=dfn"],
        ["preprocess=none", "weights=g"],
        ["preprocess=eq", "weights=hg"],
    ],
)
def test_config_groups_compose(overrides: list[str]) -> None:
    cfg = compose_cfg(overrides)
    assert {"data", "preprocess", "structure", "weights", "model"} <= set(cfg)
    assert cfg["preprocess"]["method"] in {"binarize", "q7_eq", "none", "eq"}


def test_every_preprocessing_has_a_config() -> None:
    from spn_torch.lane.reports import PREPROCESS_ORDER

    for method in PREPROCESS_ORDER:
        assert compose_cfg([f"preprocess={method}"])["preprocess"]["method"] == method


def test_table2_sweep_definition() -> None:
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        cfg = compose(config_name="config", overrides=["experiment=table2"], return_hydra_config=True)
    params = cfg.hydra.sweeper.params
    assert params["structure"] == "learnspn,clusterarch"
    assert len(params["preprocess"].split(",")) == 15
    assert len(params["weights"].split(",")) == 3


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[dict, Path]:
    run_dir = tmp_path_factory.mktemp("run")
    cfg = compose_cfg(TINY)
    metrics = run(cfg, run_dir)
    return metrics, run_dir


def test_tiny_run_writes_metrics_and_policy(tiny_run) -> None:
    metrics, run_dir = tiny_run
    saved = json.loads((run_dir / "metrics.json").read_text())
    assert saved["status"] == "ok"
    for key in ("accuracy", "per_class_accuracy", "confusion_matrix", "test_log_likelihood", "ms_per_frame",
                "nodes", "edges", "parameters", "structure_seconds", "weight_seconds", "config"):
        assert key in saved, key
    assert np.array(saved["confusion_matrix"]).sum() == 60
    assert 0.0 <= saved["accuracy"] <= 1.0 and saved["ms_per_frame"] > 0
    # the driver's call when the policy has an OOD threshold (posterior + log P(frame)), timed too
    assert saved["ood"]["ood_threshold"] is not None and saved["ms_per_frame_with_evidence"] > 0
    # stratified frame split (the synthetic default): round(0.2 * n_c) frames of each class c held out
    assert saved["config"]["data"]["validation_split"] == "frames"
    per_class = np.add(saved["data"]["train_label_counts"], saved["data"]["valid_label_counts"])
    assert per_class.sum() == 150
    assert saved["data"]["valid_label_counts"] == [int(round(0.2 * c)) for c in per_class]
    assert saved["validation_accuracy"] is not None and saved["weight_history"]["val_acc"][0] == saved["weight_history"]["val_acc"][0]
    assert saved["calibration"]["fitted_on"] == "calibration" and saved["calibration"]["n_fit"] == 20 and saved["calibration"]["temperature"] > 0
    assert (run_dir / "policy.pt").is_file() and (run_dir / "policy.npz").is_file()
    assert (run_dir / "structure.json").is_file()
    closed = saved["closed_loop"]  # the exported policy driven on a paper and a held-out track at pi3 latency
    assert closed["status"] == "ok", closed
    assert set(closed["tracks"]) == {"square", "polygon:0"} and 0.0 <= closed["score"] <= 1.0
    assert closed["latency_s"] == pytest.approx(4.0 * saved["ms_per_frame"] / 1e3)
    assert any((run_dir / "tensorboard").iterdir())


def test_policy_loads_in_a_fresh_process_without_the_project(tiny_run, tmp_path) -> None:
    metrics, run_dir = tiny_run
    frames, _ = make_dataset(8, seed=99, n_tracks=1)
    np.save(tmp_path / "frames.npy", frames)
    script = textwrap.dedent(
        f"""
        import importlib.abc, json, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split('.')[0] in ('spn_torch', 'deploy', 'hydra', 'sklearn'):
                    raise ImportError('blocked: ' + name)
        sys.meta_path.insert(0, Block())
        import numpy as np, torch
        extra = {{'metadata.json': ''}}
        policy = torch.jit.load({str(run_dir / 'policy.pt')!r}, _extra_files=extra)
        meta = json.loads(extra['metadata.json'])
        assert meta == json.loads(policy.metadata)
        probs = policy(torch.from_numpy(np.load({str(tmp_path / 'frames.npy')!r})))
        np.save({str(tmp_path / 'probs.npy')!r}, probs.numpy())
        try:
            policy(torch.zeros(1, 45, 80, 3))
        except Exception as err:
            assert 'uint8' in str(err), err
        else:
            raise SystemExit('float input was accepted')
        print(json.dumps(meta))
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    meta = json.loads(out.stdout.strip().splitlines()[-1])
    assert meta["actions"] == ["UP", "LEFT", "RIGHT"] and meta["input_shape"] == [45, 80, 3]
    assert meta["preprocess"] == "binarize" and meta["model"] == "spn"
    fresh = np.load(tmp_path / "probs.npy")
    policy = torch.jit.load(str(run_dir / "policy.pt"))
    np.testing.assert_allclose(fresh, predict(policy, frames), atol=1e-6)
    np.testing.assert_allclose(fresh.sum(1), 1.0, atol=1e-5)


def test_npy_source_and_bad_input_names_the_file(tmp_path) -> None:
    frames, labels = make_dataset(120, seed=5, n_tracks=2)
    write_npy_dataset(tmp_path, {s: (frames, labels) for s in ("train", "test", "valid")})
    rest = [o for o in TINY if not o.startswith(("data.", "weights."))]
    cfg = compose_cfg(rest + ["data=npy", f"data.dir={tmp_path}", "data.n_train=60", "data.n_test=30",
                              "weights=s", "tensorboard=false"])
    metrics = run(cfg, tmp_path / "run")
    assert [a + b for a, b in zip(metrics["data"]["train_label_counts"], metrics["data"]["valid_label_counts"])] == [20, 20, 20]
    (tmp_path / "test_labels.npy").unlink()
    with pytest.raises(Exception, match="test_labels.npy"):
        run(cfg, tmp_path / "run2")


def test_unknown_config_field_is_named(tmp_path) -> None:
    cfg = compose_cfg(TINY + ["+structure.bogus=1"])
    with pytest.raises(ConfigError, match=r"structure: unknown field\(s\) \['bogus'\]"):
        run(cfg, tmp_path)


def test_baseline_cnn_trains_and_exports(tmp_path) -> None:
    cfg = compose_cfg(TINY + ["model=cnn", "model.epochs=1", "tensorboard=false"])
    metrics = run(cfg, tmp_path)
    assert metrics["status"] == "ok" and metrics["edges"] is None
    policy = torch.jit.load(str(tmp_path / "policy.pt"))
    assert json.loads(policy.metadata)["model"] == "cnn"
    assert not (tmp_path / "policy.npz").exists()


def test_policy_carries_ood_threshold_and_one_pass_evidence(tiny_run) -> None:
    metrics, run_dir = tiny_run
    policy = torch.jit.load(str(run_dir / "policy.pt"))
    meta = json.loads(policy.metadata)
    assert meta["ood_score"] == "log_evidence" and meta["ood_threshold"] == metrics["ood"]["ood_threshold"]
    # the threshold is a quantile of the calibration frames (held-out worlds) when the run has them
    assert metrics["ood"]["calibrated_on"] == "calibration" and meta["ood_calibration_frames"] == 20
    frames, _ = make_dataset(6, seed=7, n_tracks=1)
    x = torch.from_numpy(frames)
    with torch.no_grad():
        probs, log_px = policy.probs_and_evidence(x)
        torch.testing.assert_close(probs, policy(x), atol=1e-6, rtol=0)
        torch.testing.assert_close(log_px, policy.log_evidence(x), atol=1e-2, rtol=1e-6)
        # log P(frame) is the pixel network's plus the appearance model's, fitted by the run
        pixels, appearance = policy.log_evidence_parts(x)
        torch.testing.assert_close(log_px.double(), pixels.double() + appearance, atol=1e-2, rtol=1e-6)
    assert metrics["appearance"]["enabled"] and meta["appearance"]["grid"] == metrics["appearance"]["grid"]
    assert metrics["appearance"]["fit_frames"] == metrics["augment"]["n_train_augmented"]


def test_tiny_convspn_run_trains_calibrates_and_exports(tmp_path) -> None:
    cfg = compose_cfg(TINY_CONV)
    assert cfg["structure"]["name"] == "convspn" and cfg["weights"]["optimizer"] == "adam"  # the structure's defaults
    metrics = run(cfg, tmp_path)
    assert metrics["status"] == "ok" and metrics["structure"]["stages"] == 5
    assert metrics["augment"]["n_train_augmented"] == 2 * metrics["data"]["n_train"]
    assert metrics["sum_nodes"] > 0 and metrics["parameters"] > metrics["sum_weights"]
    meta = json.loads(torch.jit.load(str(tmp_path / "policy.pt")).metadata)
    assert meta["structure"] == "convspn" and meta["temperature"] == metrics["calibration"]["temperature"]
    from deploy.numpy_runtime import load_npz
    from spn_torch.tensorized.export import load_tensorized

    frames, _ = make_dataset(4, seed=3, n_tracks=1)
    np.testing.assert_allclose(load_npz(tmp_path / "policy.npz").predict(frames),
                               predict(torch.jit.load(str(tmp_path / "policy.pt")), frames), atol=1e-3)
    trained = load_tensorized(tmp_path / "structure.json")
    assert trained.size_stats()["edges"] == metrics["edges"]


def test_bad_convspn_options_fail_before_any_data(tmp_path) -> None:
    cfg = compose_cfg(TINY_CONV + ["structure.patches=[[2,2],[2,2],[2,2],[2,2],[2,2],[2,2],[2,2],[2,2]]",
                                   "structure.channels=4", "data.n_train=999999"])
    with pytest.raises(ConfigError, match="cannot take 8 merge stages"):
        run(cfg, tmp_path)
    cfg = compose_cfg(TINY_CONV + ["structure.components=0"])
    with pytest.raises(ConfigError, match="'components'"):
        run(cfg, tmp_path)


def test_structure_search_keeps_the_best_validation_candidate(tmp_path) -> None:
    rest = [o for o in TINY if not o.startswith("weights")]
    cfg = compose_cfg(rest + ["data.n_train=90", "weights=s", "tensorboard=false",
                              "+structure.search={min_instances:[30,1000]}"])
    metrics = run(cfg, tmp_path)
    tried = metrics["structure_search"]
    assert [t["overrides"]["min_instances"] for t in tried] == [30, 1000]
    best = max(tried, key=lambda t: (t["val_acc"], t["val_cll"]))
    assert metrics["structure_search_best"] == best["overrides"]
    assert metrics["sum_nodes"] == best["sum_nodes"]
    bad = compose_cfg(TINY + ["+structure.search={bogus:[1]}"])
    with pytest.raises(ConfigError, match=r"structure.search: unknown field\(s\) \['bogus'\]"):
        run(bad, tmp_path / "bad")
