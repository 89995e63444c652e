"""WeightLearningConfig validation and method names."""

from __future__ import annotations

import pytest

from spn_torch.learning import METHODS, WeightLearningConfig, parse_method


@pytest.mark.parametrize(
    "name,letter",
    [("g", "g"), ("D", "d"), ("gen_soft", "g"), ("disc-soft", "d"), ("gen_hard", "hg"), ("disc_hard", "hd"),
     ("hard_em", "em"), ("none", "s"), ("proportional", "s"), ("random", "s"), ("hg", "hg")],
)
def test_parse_method(name, letter):
    assert parse_method(name) == letter
    assert WeightLearningConfig(method=name).method == letter


def test_unknown_method_lists_the_names():
    with pytest.raises(ValueError, match="field 'method' = 'sgd' is unknown"):
        parse_method("sgd")


@pytest.mark.parametrize(
    "field,value",
    [("lr", 0.0), ("lr", float("nan")), ("epochs", -1), ("epochs", 1.5), ("batch_size", 0), ("l2", -1.0),
     ("smoothing", -0.1), ("min_weight", 0.0), ("tol", -1.0), ("patience", -2), ("validation_fraction", 1.0),
     ("renormalize", 1), ("learn_leaves", "yes"), ("optimizer", "rmsprop"), ("seed", None)],
)
def test_invalid_field_is_named(field, value):
    with pytest.raises(ValueError, match=repr(field)):
        WeightLearningConfig(**{field: value})


def test_adam_only_for_gradient_methods():
    WeightLearningConfig(method="d", optimizer="adam")
    WeightLearningConfig(method="hd", optimizer="adam")  # tensorized networks learn their logits with it
    with pytest.raises(ValueError, match="'optimizer'"):
        WeightLearningConfig(method="em", optimizer="adam")


def test_compiled_hard_gd_refuses_adam():
    from spn_torch.compile import compile_spn
    from spn_torch.learning.hard import HardLearner
    from spn_torch.learning.model import FullModel
    from spn_torch.learning.toy import correlated_problem

    graph, _ = correlated_problem(50)
    model = FullModel(compile_spn(graph), 0, 2)
    with pytest.raises(ValueError, match="'sgd'"):
        HardLearner(model, WeightLearningConfig(method="hd", optimizer="adam"))


def test_from_dict_rejects_unknown_keys_and_round_trips():
    cfg = WeightLearningConfig.from_dict({"method": "disc_soft", "lr": 0.1, "patience": 3})
    assert cfg.method == "d" and cfg.discriminative
    assert WeightLearningConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="learning_rate"):
        WeightLearningConfig.from_dict({"learning_rate": 0.1})
    assert set(METHODS) == {"g", "d", "hg", "hd", "em", "s"}


def test_frozen():
    cfg = WeightLearningConfig()
    with pytest.raises(Exception):
        cfg.lr = 1.0  # type: ignore[misc]
    assert cfg.with_(lr=0.5).lr == 0.5
