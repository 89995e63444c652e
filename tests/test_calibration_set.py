"""The calibration set (data.calibration_frames): held-out worlds, the temperature fitted on them."""

import json

import numpy as np
import pytest
import torch

from spn_torch.lane.data import DataError
from spn_torch.lane.datasets import CALIBRATION_SEED_OFFSET, EMPTY_FRAMES, EMPTY_LABELS, LaneData, calibration_set
from spn_torch.lane.pipeline import ConfigError, check_config, run
from spn_torch.lane.temperature import (fit_set, fit_temperature, fit_temperature_brier, fit_temperature_ece,
                                        fit_temperature_match, tempered_brier)
from spn_torch.lane.calibration import expected_calibration_error
from spn_torch.lane.temperature import T_MAX, softmax
from spn_torch.lane.world.config import WorldConfig
from spn_torch.lane.world.dataset import make_dataset

from test_pipeline import TINY_CONV, compose_cfg

TINY_CONV = [o for o in TINY_CONV if not o.startswith("data.calibration_")]  # this file sets them


def test_calibration_worlds_are_disjoint_from_train_and_test_worlds():
    seed, world = 2, WorldConfig()
    cfg = {"source": "synthetic", "seed": seed, "calibration_frames": 16, "calibration_tracks": 4}
    frames, labels, tracks = calibration_set(cfg, world)
    assert frames.shape == (16, 45, 80, 3) and labels.shape == (16,) and len(tracks) == 4
    *train, train_info = make_dataset(12, seed=seed * 3 + 1, n_tracks=3, world=world, return_info=True)  # datasets' seeds
    *test, test_info = make_dataset(12, seed=seed * 3 + 2, n_tracks=3, world=world, return_info=True)
    for cal in tracks:
        for other in train_info["tracks"] + test_info["tracks"]:
            same = cal.centerline.shape == other.centerline.shape and np.allclose(cal.centerline, other.centerline)
            assert not same
    seen = {f.tobytes() for f in np.concatenate([train[0], test[0]])}
    assert not any(f.tobytes() in seen for f in frames)
    assert np.array_equal(calibration_set(cfg, world)[0], frames)  # deterministic for the seed
    assert CALIBRATION_SEED_OFFSET + seed not in {seed * 3 + k for k in (1, 2, 3)}


def test_fit_set_picks_the_rows_data_calibration_fit_names():
    def rows(n, v):
        return np.full((n, 45, 80, 3), v, np.uint8), np.arange(n) % 3

    data = LaneData("synthetic", *rows(9, 0), *rows(3, 1), *rows(5, 2), calib_frames=rows(7, 3)[0],
                    calib_labels=rows(7, 3)[1], calib_worlds=7)
    f, y, on = fit_set(data, "calibration")
    assert on == "calibration" and len(y) == 7 and (f == 3).all()
    f, y, on = fit_set(data, "validation")
    assert on == "validation" and len(y) == 5 and (f == 2).all()
    f, y, on = fit_set(data, "pooled")
    assert on == "validation+calibration" and len(y) == 12
    bare = LaneData("npy", *rows(9, 0), *rows(3, 1))
    assert fit_set(bare, "validation")[2].startswith("none")
    with pytest.raises(ValueError, match="data.calibration_frames"):
        fit_set(bare, "calibration")


@pytest.mark.parametrize("override, field", [
    ("data.calibration_fit=train", "data.calibration_fit"),
    ("data.calibration_frames=0", "data.calibration_frames"),  # with calibration_fit=calibration
])
def test_impossible_calibration_settings_name_the_field(override, field):
    cfg = compose_cfg(["data.calibration_fit=calibration", override])
    with pytest.raises(ConfigError, match=field):
        check_config(cfg)


def test_calibration_fit_on_a_source_without_calibration_set_is_named():
    cfg = compose_cfg(["data=npy", "data.dir=/tmp/x", "+data.calibration_fit=pooled"])
    with pytest.raises(ConfigError, match="data.calibration_fit"):
        check_config(cfg)


@pytest.mark.parametrize("key, value", [("calibration_frames", -3), ("calibration_tracks", 0), ("calibration_frames", 2.5)])
def test_bad_calibration_counts_name_the_field(key, value):
    with pytest.raises(DataError, match=f"data.{key}"):
        calibration_set({"seed": 0, key: value, **({"calibration_frames": 4} if key != "calibration_frames" else {})},
                        WorldConfig())


def test_ece_temperature_does_not_raise_the_ece():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, 400)
    scores = rng.normal(size=(400, 3)) + 2.0 * np.eye(3)[labels]
    scores *= 4.0  # overconfident
    t = fit_temperature_ece(scores, labels)
    assert t > 1.0
    assert expected_calibration_error(softmax(scores / t), labels) <= expected_calibration_error(softmax(scores), labels)


def test_temperature_is_fitted_on_the_calibration_frames_and_early_stopping_is_unchanged(tmp_path):
    extra = ["data.calibration_frames=30", "data.calibration_tracks=3", "data.calibration_fit=calibration",
             "data.calibration_map=temperature"]  # one T, refitted below from the policy's scores (the map: test_temperature_map.py)
    metrics = run(compose_cfg(TINY_CONV + extra), tmp_path / "cal")
    cal = metrics["calibration"]
    assert cal["fitted_on"] == "calibration" and cal["n_fit"] == 30 and cal["n_calibration"] == 30
    assert cal["calibration_worlds"] == 3 and metrics["data"]["n_calibration"] == 30
    # refit the temperature on the same calibration frames from the exported policy's own scores
    cfg = compose_cfg(TINY_CONV + extra)
    frames, labels, _ = calibration_set(cfg["data"], WorldConfig.from_mapping(cfg["data"]["world"], where="data.world"))
    policy = torch.jit.load(str(tmp_path / "cal" / "policy.pt"))
    with torch.inference_mode():
        scores = cal["temperature"] * policy.log_posterior(torch.from_numpy(frames)).double().numpy()
    assert fit_temperature(scores, labels) == pytest.approx(cal["temperature"], rel=1e-3)
    # early stopping (validation split) keeps the same parameters with or without the calibration set
    plain = run(compose_cfg(TINY_CONV + ["data.calibration_frames=0", "data.calibration_fit=validation"]), tmp_path / "plain")
    assert plain["calibration"]["fitted_on"] == "validation"
    def kept(history):
        return {k: v for k, v in history.items() if "seconds" not in k}

    assert kept(plain["weight_history"]) == kept(metrics["weight_history"])
    assert plain["accuracy"] == metrics["accuracy"] and plain["validation_accuracy"] == metrics["validation_accuracy"]
    saved = json.loads((tmp_path / "cal" / "metrics.json").read_text())
    assert saved["calibration"]["fitted_on"] == "calibration"


def _overconfident(n: int = 600, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 3, n)
    return 4.0 * (rng.normal(size=(n, 3)) + 1.5 * np.eye(3)[labels]), labels


def test_match_temperature_makes_mean_confidence_equal_accuracy():
    scores, labels = _overconfident()
    t = fit_temperature_match(scores, labels)
    probs = softmax(scores / t)
    accuracy = (scores.argmax(1) == labels).mean()
    assert t > 1.0 and probs.max(1).mean() == pytest.approx(accuracy, abs=1e-6)
    assert softmax(scores).max(1).mean() > accuracy + 0.05  # it was overconfident before


def test_match_temperature_clamps_when_accuracy_is_out_of_reach():
    labels = np.zeros(50, np.int64)
    scores = np.tile([0.0, 3.0, 0.0], (50, 1))  # always wrong: accuracy 0 < 1/3, the floor of confidence
    assert fit_temperature_match(scores, labels) == pytest.approx(T_MAX, rel=1e-3)


def test_brier_temperature_minimizes_the_brier_score():
    scores, labels = _overconfident(seed=1)
    t = fit_temperature_brier(scores, labels)
    grid = np.exp(np.linspace(np.log(0.2), np.log(20), 401))
    best = grid[np.argmin([tempered_brier(scores, labels, g) for g in grid])]
    assert t == pytest.approx(best, rel=0.02) and t > 1.0
    assert tempered_brier(scores, labels, t) < tempered_brier(scores, labels, 1.0)


@pytest.mark.parametrize("fit", ["fit_temperature_brier", "fit_temperature_match"])
def test_alternative_objectives_reject_bad_scores_by_name(fit):
    import spn_torch.lane.temperature as temperature

    with pytest.raises(ValueError, match=fit):
        getattr(temperature, fit)(np.zeros((0, 3)), np.zeros(0, np.int64))
    with pytest.raises(ValueError, match=fit):
        getattr(temperature, fit)(np.array([[0.0, np.inf, 1.0]]), np.array([0]))
