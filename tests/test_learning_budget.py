"""Stopping rules for large data sets: the time budget, capped epochs and the validation subset."""

from __future__ import annotations

import pytest
import torch

import spn_torch.learning.train as train_mod
from spn_torch import compile_spn
from spn_torch.lane.training import ConfigError, weights_config
from spn_torch.learning import WeightLearningConfig, train_weights
from spn_torch.learning.train import make_model
from spn_factory import correlated_problem


class FakeClock:
    """A wall clock that advances ``tick`` seconds at every reading (deterministic budgets)."""

    def __init__(self, tick: float) -> None:
        self.now, self.tick = 0.0, tick

    def __call__(self) -> float:
        self.now += self.tick
        return self.now


def _problem(seed: int = 2):
    graph, x = correlated_problem(300, seed=seed)
    return compile_spn(graph, torch.float64), x[:240], x[240:]


def _val_cll(spn, x_val, cfg) -> float:
    model = make_model(spn, 0, 2, cfg)
    return model.evaluate(model.prepare(x_val))["cll"]


def test_budget_stops_training_and_keeps_the_best_parameters(monkeypatch):
    monkeypatch.setattr(train_mod, "_clock", FakeClock(0.01))
    spn, x, x_val = _problem()
    # the validation CLL of this run rises, then falls and wobbles: the best epoch is not the last
    cfg = WeightLearningConfig(method="d", lr=0.02, epochs=10_000, batch_size=40, max_seconds=1.0)
    spn, hist = train_weights(spn, x, 0, 2, cfg, x_val=x_val)
    assert hist.stopped == "time_budget"
    assert 1 < len(hist) < 10_001
    best = max(range(len(hist)), key=lambda i: hist.val_cll[i])
    assert hist.best_epoch == best and 0 < best < len(hist) - 1
    assert _val_cll(spn, x_val, cfg) == pytest.approx(hist.val_cll[best], abs=1e-9)
    assert hist.rows[0] == 0 and all(0 < r <= 240 for r in hist.rows[1:])


def test_budget_keeps_the_best_even_when_it_is_epoch_zero(monkeypatch):
    monkeypatch.setattr(train_mod, "_clock", FakeClock(0.01))
    spn, x, x_val = _problem()
    before = _val_cll(spn, x_val, WeightLearningConfig(method="d"))
    # an absurd lr ruins the network in the first updates: the initial parameters must come back
    cfg = WeightLearningConfig(method="d", lr=50.0, epochs=10_000, batch_size=40, max_seconds=1.0)
    spn, hist = train_weights(spn, x, 0, 2, cfg, x_val=x_val)
    assert hist.stopped == "time_budget"
    best = max(range(len(hist)), key=lambda i: hist.val_cll[i])
    assert hist.best_epoch == best
    assert _val_cll(spn, x_val, cfg) == pytest.approx(hist.val_cll[best], abs=1e-9)
    if best == 0:
        assert _val_cll(spn, x_val, cfg) == pytest.approx(before, abs=1e-9)


def test_budget_ends_an_epoch_early_and_records_its_rows(monkeypatch):
    monkeypatch.setattr(train_mod, "_clock", FakeClock(0.01))
    spn, x, x_val = _problem()
    # one epoch of 240 rows is 24 batches (~24+ clock readings): a 0.15 s budget ends it midway
    cfg = WeightLearningConfig(method="d", lr=0.01, epochs=5, batch_size=10, max_seconds=0.15)
    spn, hist = train_weights(spn, x, 0, 2, cfg, x_val=x_val)
    assert hist.stopped == "time_budget"
    assert len(hist) == 2 and 0 < hist.rows[1] < 240 and hist.rows[1] % 10 == 0


def test_no_budget_runs_every_epoch():
    spn, x, x_val = _problem()
    cfg = WeightLearningConfig(method="d", lr=0.01, epochs=3, batch_size=50)
    _, hist = train_weights(spn, x, 0, 2, cfg, x_val=x_val)
    assert hist.stopped == "epochs" and len(hist) == 4 and hist.rows == [0, 240, 240, 240]


def test_epoch_rows_caps_epochs_and_uses_every_row():
    spn, x, x_val = _problem()
    cfg = WeightLearningConfig(method="g", lr=0.01, epochs=5, batch_size=32, epoch_rows=100)
    _, hist = train_weights(spn, x, 0, 2, cfg, x_val=x_val)
    assert hist.rows == [0, 100, 100, 100, 100, 100]
    order = train_mod._EpochRows(240, 100, torch.Generator().manual_seed(0))
    first = torch.cat([order.next(), order.next(), order.next()[:40]])  # the first pass: 240 rows
    assert sorted(first.tolist()) == list(range(240))
    with pytest.raises(ValueError, match="epoch_rows"):
        loader = torch.utils.data.DataLoader(torch.utils.data.TensorDataset(x), batch_size=50)
        train_weights(spn, loader, 0, 2, cfg.with_(reduce=False), x_val=x_val)


def test_val_rows_uses_a_fixed_subset():
    spn, x, x_val = _problem()
    cfg = WeightLearningConfig(method="d", lr=0.01, epochs=2, batch_size=50, val_rows=25)
    _, a = train_weights(spn, x, 0, 2, cfg, x_val=x_val)
    assert all(abs(v * 25 - round(v * 25)) < 1e-9 for v in a.val_acc)  # accuracies over 25 rows
    spn2, *_ = _problem()
    _, b = train_weights(spn2, x, 0, 2, cfg, x_val=x_val)
    assert a.val_cll == b.val_cll  # the same subset every time (seeded)
    spn3, *_ = _problem()
    _, full = train_weights(spn3, x, 0, 2, cfg.with_(val_rows=len(x_val)), x_val=x_val)
    spn4, *_ = _problem()
    _, zero = train_weights(spn4, x, 0, 2, cfg.with_(val_rows=0), x_val=x_val)
    assert full.val_cll == pytest.approx(zero.val_cll)


@pytest.mark.parametrize("field, value", [("max_seconds", -1.0), ("max_seconds", float("inf")), ("epoch_rows", -5),
                                          ("epoch_rows", 2.5), ("val_rows", -1), ("val_rows", "all")])
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        WeightLearningConfig(**{field: value})
    with pytest.raises(ConfigError, match=f"weights.*{field}"):
        weights_config({"seed": 0, "weights": {"method": "d", field: value}})


def test_large_data_experiment_sets_the_bounded_fields():
    from pathlib import Path

    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from spn_torch.lane.config_check import check_config

    configs = Path(__file__).resolve().parents[1] / "configs"
    with initialize_config_dir(config_dir=str(configs), version_base=None):
        cfg = OmegaConf.to_container(compose("config", overrides=["experiment=large_data", "data.dir=/x"]), resolve=True)
    check_config(cfg)
    w = weights_config(cfg)
    assert (w.max_seconds, w.epoch_rows, w.val_rows, w.patience) == (450, 10000, 3000, 6)
    assert cfg["data"]["source"] == "npy" and cfg["data"]["n_train"] is None and cfg["augment"]["copies"] == 0
    with initialize_config_dir(config_dir=str(configs), version_base=None):
        default = OmegaConf.to_container(compose("config"), resolve=True)
    w0 = weights_config(default)
    assert (w0.max_seconds, w0.epoch_rows, w0.val_rows) == (0.0, 0, 0)  # the 500-frame default: all off
