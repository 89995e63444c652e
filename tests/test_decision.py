"""The one decision rule (deploy.decision.decide): argmax, confidence floor, OOD gate, validation."""

import dataclasses

import numpy as np
import pytest

from deploy.decision import (REASONS, Command, DecisionConfig, DecisionState, Decider, InvalidPolicyOutput,
                             check_probs, decide)


def test_argmax_with_ties_to_the_lower_id_and_full_power() -> None:
    cmd, state = decide([0.2, 0.5, 0.3], None, DecisionState(), DecisionConfig())
    assert cmd == Command(1, 1.0, "confident", 0.5, False) and cmd.name == "LEFT" and state == DecisionState(0)
    assert decide(np.array([[0.4, 0.2, 0.4]]), None, DecisionState(), DecisionConfig())[0].action == 0


def test_confidence_floor_scales_power_and_keeps_the_argmax() -> None:
    cfg = DecisionConfig(confidence_floor=0.6, slow_factor=0.25)
    cmd, _ = decide([0.1, 0.35, 0.55], None, DecisionState(), cfg)
    assert (cmd.action, cmd.scale, cmd.reason) == (2, 0.25, "unsure")  # not the previous action: the argmax
    assert decide([0.1, 0.3, 0.6], None, DecisionState(), cfg)[0].scale == 1.0  # at the floor counts as sure
    stop = DecisionConfig(confidence_floor=0.6, slow_factor=0.0)
    assert decide([0.1, 0.35, 0.55], None, DecisionState(), stop)[0].scale == 0.0


def test_ood_gate_patience_and_release() -> None:
    d = Decider(DecisionConfig(ood_action="slow", ood_threshold=-10.0, ood_patience=2, slow_factor=0.3))
    first = d.step([0.8, 0.1, 0.1], -20.0)
    assert first.unfamiliar and first.scale == 1.0 and first.reason == "confident"  # streak 1 < patience 2
    second = d.step([0.8, 0.1, 0.1], -20.0)
    assert second.scale == 0.3 and second.reason == "unfamiliar" and d.state.ood_streak == 2
    assert d.step([0.8, 0.1, 0.1], 0.0).scale == 1.0 and d.state.ood_streak == 0  # one familiar frame releases
    d.step([0.8, 0.1, 0.1], -20.0)
    assert d.state.ood_streak == 1
    d.reset()
    assert d.state == DecisionState()


def test_ood_stop_ignore_and_both_reasons() -> None:
    stop = DecisionConfig(ood_action="stop", ood_threshold=1.0)
    assert decide([0.9, 0.05, 0.05], 0.0, DecisionState(), stop)[0].scale == 0.0
    assert decide([0.9, 0.05, 0.05], 2.0, DecisionState(), stop)[0].scale == 1.0
    ignore = DecisionConfig(ood_action="ignore", ood_threshold=1.0)
    cmd, state = decide([0.9, 0.05, 0.05], -np.inf, DecisionState(), ignore)
    assert cmd.unfamiliar and cmd.scale == 1.0 and state.ood_streak == 1
    both = DecisionConfig(confidence_floor=0.9, slow_factor=0.5, ood_action="slow", ood_threshold=1.0)
    cmd = decide([0.4, 0.3, 0.3], 0.0, DecisionState(), both)[0]
    assert cmd.scale == 0.5 and cmd.reason == "unsure+unfamiliar" and cmd.reason in REASONS
    # no threshold: evidence is ignored, nothing is flagged
    assert not decide([0.9, 0.05, 0.05], -1e9, DecisionState(), DecisionConfig(ood_action="stop"))[0].unfamiliar


@pytest.mark.parametrize("probs,why", [
    ([5.0, -3.0, -1.0], "outside"), ([0.5, 0.4, 0.4], "sum"), ([0.5, 0.5], "expected 3"),
    ([np.nan, 0.5, 0.5], "non-finite"), (["a", "b", "c"], "not numbers"), ([0.2, 0.3, 0.5, 0.0], "expected 3"),
])
def test_non_probabilities_are_refused(probs, why) -> None:
    with pytest.raises(InvalidPolicyOutput, match=why):
        decide(probs, None, DecisionState(), DecisionConfig())


def test_float32_rounding_is_accepted() -> None:
    p = np.array([0.1, 0.2, 0.7], np.float32) * np.float32(1.0000003)
    assert check_probs(p).shape == (3,)


def test_evidence_problems_are_refused() -> None:
    gate = DecisionConfig(ood_action="slow", ood_threshold=0.0)
    with pytest.raises(InvalidPolicyOutput, match="needs log P"):
        decide([1.0, 0.0, 0.0], None, DecisionState(), gate)
    with pytest.raises(InvalidPolicyOutput, match="nan"):
        decide([1.0, 0.0, 0.0], float("nan"), DecisionState(), gate)


@pytest.mark.parametrize("field,value", [
    ("confidence_floor", 1.5), ("slow_factor", -0.1), ("ood_action", "panic"), ("ood_threshold", float("inf")),
    ("ood_patience", 0), ("ood_patience", 1.5), ("prob_tolerance", 0.0), ("slow_factor", True),
])
def test_config_is_validated(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        DecisionConfig(**{field: value})


def test_config_is_frozen_and_takes_the_policy_threshold() -> None:
    cfg = DecisionConfig(ood_action="stop")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.slow_factor = 0.1  # type: ignore[misc]
    assert cfg.with_metadata({"ood_threshold": -5}).ood_threshold == -5.0
    assert DecisionConfig(ood_threshold=1.0).with_metadata({"ood_threshold": -5}).ood_threshold == 1.0
    assert cfg.with_metadata({}).ood_threshold is None and not cfg.gate_active
