"""``weights.restarts``: several structure + weight learning runs on the same frames, the one with
the best validation score kept; ``restarts=1`` is the single run."""

from __future__ import annotations

import pytest
from test_pipeline import TINY_CONV, compose_cfg

from spn_torch.learning import WeightLearningConfig
from spn_torch.lane.pipeline import ConfigError, run
from spn_torch.lane.training import restart_score

SMALL = TINY_CONV + ["data.n_train=80", "data.n_test=30", "weights.epochs=1", "weights.monitor_rows=50"]


def test_restart_fields_are_checked_and_seeded():
    assert WeightLearningConfig().restarts == 1 and WeightLearningConfig(seed=3).restart_seed(0) == 3
    assert WeightLearningConfig(seed=3).restart_seed(2) == 2003
    with pytest.raises(ValueError, match="'restarts' = 0"):
        WeightLearningConfig(restarts=0)
    with pytest.raises(ValueError, match="'first_restart' = -1"):
        WeightLearningConfig(first_restart=-1)
    with pytest.raises(ValueError, match="'restart_select' = 'laps'"):
        WeightLearningConfig(restart_select="laps")
    fit = {"val_acc": 0.7, "val_cll": -0.5}
    assert restart_score(fit, "val_acc") == (0.7, -0.5) and restart_score(fit, "val_cll") == (-0.5, 0.7)
    sel = {"val_acc": 0.7, "val_cll": -0.5, "sel_acc": 0.6, "sel_cll": -0.8}
    assert restart_score(sel, "sel_acc") == (0.6, -0.8) and restart_score(sel, "sel_cll") == (-0.8, 0.6)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    for name, extra in {"one": [], "two": ["weights.restarts=2"], "second": ["weights.first_restart=1"]}.items():
        out[name] = run(compose_cfg(SMALL + extra), tmp_path_factory.mktemp(name))
    return out


def test_restarts_keep_the_best_validation_score(runs):
    rs = runs["two"]["restarts"]
    assert [r["restart"] for r in rs["runs"]] == [0, 1] and [r["init_seed"] for r in rs["runs"]] == [0, 1000]
    assert rs["select"] == "val_acc" and rs["chosen"] == rs["chosen_init_seed"] // 1000
    keys = [(r["val_acc"], r["val_cll"]) for r in rs["runs"]]
    assert keys[rs["chosen"]] == max(keys)
    assert keys[0] != keys[1]  # the init seed changes the learned network
    hist = runs["two"]["weight_history"]
    assert (hist["val_acc"][hist["best_epoch"]], hist["val_cll"][hist["best_epoch"]]) == keys[rs["chosen"]]


def test_one_restart_is_the_single_run_and_restart_k_trains_alone(runs):
    one, two, second = runs["one"], runs["two"], runs["second"]
    assert "restarts" not in one and "restarts" not in second
    for k, single in ((0, one), (1, second)):
        hist = single["weight_history"]
        rec = two["restarts"]["runs"][k]
        assert (hist["val_acc"][hist["best_epoch"]], hist["val_cll"][hist["best_epoch"]]) == (rec["val_acc"], rec["val_cll"])
    chosen = (one, second)[two["restarts"]["chosen"]]
    for key in ("accuracy", "test_conditional_log_likelihood", "confusion_matrix"):
        assert two[key] == chosen[key], key
    assert two["calibration"]["temperature"] == chosen["calibration"]["temperature"]


def test_restarts_need_a_validation_split(tmp_path):
    cfg = compose_cfg(SMALL + ["weights.restarts=2", "data.validation_fraction=0"])
    with pytest.raises(ConfigError, match="weights.restarts > 1 needs a validation split"):
        run(cfg, tmp_path)


def test_restarts_chosen_on_the_calibration_frames(tmp_path):
    metrics = run(compose_cfg(SMALL + ["weights.restarts=2", "weights.restart_select=sel_acc"]), tmp_path)
    rs = metrics["restarts"]
    keys = [(r["sel_acc"], r["sel_cll"]) for r in rs["runs"]]
    assert rs["select"] == "sel_acc" and keys[rs["chosen"]] == max(keys)
    assert all(0.0 <= r["sel_acc"] <= 1.0 and r["sel_cll"] < 0 for r in rs["runs"])
    cfg = compose_cfg(SMALL + ["weights.restarts=2", "weights.restart_select=sel_cll", "data.calibration_frames=0",
                               "data.calibration_fit=validation"])
    with pytest.raises(ConfigError, match="restart_select=sel_cll needs selection frames"):
        run(cfg, tmp_path / "none")
