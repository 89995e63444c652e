"""The simulator decides with the robot's rule (deploy.decision): floor, OOD gate, evidence, both runtimes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deploy.decision import DecisionConfig
from sim_policies import Constant, WithEvidence, save
from spn_torch.lane.sim import RobotConfig, RuntimePolicy, SimConfig, run_safe, simulate
from spn_torch.lane.sim_tracks import load_track


def _run(path: str, decision: DecisionConfig, max_time: float = 2.0, track: str = "square"):
    r = run_safe(load_track(track), path, 0.1, config=SimConfig(max_time=max_time, decision=decision))
    assert r.ok, r.metrics
    return r


def test_confidence_floor_scales_both_wheels(tmp_path):
    unsure_up = save(Constant([0.45, 0.3, 0.25]), tmp_path / "unsure.pt")
    full = _run(unsure_up, DecisionConfig())
    slow = _run(unsure_up, DecisionConfig(confidence_floor=0.5, slow_factor=0.5))
    up = RobotConfig().forward_speed
    # the first 0.1 s (before the first decision takes effect) drive the initial UP at full speed
    assert full.metrics["distance_m"] == pytest.approx(2.0 * up, rel=1e-6)
    assert slow.metrics["distance_m"] == pytest.approx((0.1 + 1.9 * 0.5) * up, rel=1e-6)
    assert set(slow.decisions["reason"]) == {"unsure"} and np.all(slow.decisions["scale"] == 0.5)
    assert set(full.decisions["reason"]) == {"confident"} and full.metrics["speed_scale_mean"] == 1.0
    # same action, same straight path: only slower (scaling both wheels keeps the radius)
    assert np.array_equal(full.decisions["action"], np.zeros(len(full.decisions["action"])))
    assert slow.metrics["reason_counts"] == {"unsure": slow.metrics["decisions"]}


def test_ood_gate_uses_the_policys_evidence_and_threshold(tmp_path):
    unfamiliar = save(WithEvidence([0.9, 0.05, 0.05], log_px=-500.0, ood_threshold=-100.0), tmp_path / "ood.pt")
    assert RuntimePolicy.load(unfamiliar).has_evidence
    ignore = _run(unfamiliar, DecisionConfig())  # threshold from the metadata; ignore = only flagged
    assert np.all(ignore.decisions["log_px"] == -500.0) and np.all(ignore.decisions["unfamiliar"])
    assert ignore.metrics["unfamiliar_decisions"] == ignore.metrics["decisions"]
    assert ignore.metrics["decision_rule"]["ood_threshold"] == -100.0
    stop = _run(unfamiliar, DecisionConfig(ood_action="stop", ood_patience=3))
    assert list(stop.decisions["reason"][:4]) == ["confident", "confident", "unfamiliar", "unfamiliar"]
    # decisions 0 and 1 drive (effective from 0.1 s to 0.3 s), the third stops the robot at 0.3 s
    assert stop.metrics["distance_m"] == pytest.approx(0.3 * RobotConfig().forward_speed, rel=1e-6)
    familiar = save(WithEvidence([0.9, 0.05, 0.05], log_px=-50.0, ood_threshold=-100.0), tmp_path / "ok.pt")
    assert not _run(familiar, DecisionConfig(ood_action="stop")).decisions["unfamiliar"].any()


def test_active_gate_without_evidence_is_a_policy_failure(tmp_path):
    no_evidence = save(Constant([0.9, 0.05, 0.05]), tmp_path / "plain.pt")
    r = run_safe(load_track("square"), no_evidence, 0.0,
                 config=SimConfig(max_time=1.0, decision=DecisionConfig(ood_action="slow", ood_threshold=-10.0)))
    assert r.metrics["status"] == "failed" and "needs log P(frame)" in r.metrics["error"]


def test_policy_pt_and_npz_drive_alike(tmp_path):
    from spn_torch.compile import compile_spn
    from spn_torch.lane.policy import SPNPolicy, export_policy, policy_metadata, update_metadata
    from spn_torch.lane.preprocess import Preprocess
    from test_deploy_support import random_lane_spn

    pre = Preprocess("q4")
    policy = SPNPolicy(pre, compile_spn(random_lane_spn(3, levels=pre.num_levels), torch.float64),
                       policy_metadata(pre, "spn"))
    update_metadata(policy, ood_threshold=-1e9)
    pt, npz = export_policy(policy, tmp_path / "policy.pt")
    track = load_track("mountain")
    runs = [simulate(track, RuntimePolicy.load(p), 0.05, SimConfig(max_time=1.5, seed=2)) for p in (pt, npz)]
    assert all(r.ok for r in runs), [r.metrics for r in runs]
    a, b = (r.decisions for r in runs)
    np.testing.assert_allclose(a["probs"][0], b["probs"][0], atol=1e-5)
    np.testing.assert_allclose(a["log_px"][0], b["log_px"][0], rtol=1e-6)  # SPN evidence passed by both runtimes
    assert np.isfinite(a["log_px"]).all() and np.array_equal(a["action"], b["action"])
