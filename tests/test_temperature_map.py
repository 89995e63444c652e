"""The evidence temperature map (data.calibration_map=evidence): log T(x) affine in the top class score."""

from pathlib import Path

import numpy as np
import pytest
import torch

from deploy.numpy_runtime import PolicyFormatError, load_npz
from deploy.runtime import load_policy
from spn_torch.lane.calibration import expected_calibration_error
from spn_torch.lane.pipeline import ConfigError, check_config, run
from spn_torch.lane.policy import export_policy
from spn_torch.lane.temperature import (EvidenceTemperature, calibration_metrics, fit_evidence_temperature,
                                        fit_temperature, softmax, temperature_at_bound, tempered_nll)

from test_convspn_export import frames, lane_policy
from test_pipeline import TINY_CONV, compose_cfg


def _frame_dependent(n: int = 3000, seed: int = 0):
    """Scores too sharp by a temperature that grows as the feature falls: log T = 0.4 - 0.5 z."""
    rng = np.random.default_rng(seed)
    true = rng.normal(size=(n, 3)) * 1.5
    labels = (rng.random(n)[:, None] > np.cumsum(softmax(true), 1)).sum(1)  # drawn from softmax(true)
    feature = rng.normal(size=n) * 40.0 - 2000.0
    z = (feature - feature.mean()) / feature.std()
    scores = true * np.exp(0.4 - 0.5 * z)[:, None]
    return scores, feature, labels


def test_fit_recovers_a_frame_dependent_temperature_and_beats_one_temperature():
    scores, feature, labels = _frame_dependent()
    m = fit_evidence_temperature(scores, feature, labels)
    sd = feature.std()
    assert m.slope * sd == pytest.approx(-0.5, abs=0.1) and m.log_t0 == pytest.approx(0.4, abs=0.1)
    t_map = np.exp(m.log_temperature(feature))
    t_one = fit_temperature(scores, labels)
    nll_map = -np.log(softmax(scores / t_map[:, None])[np.arange(len(labels)), labels]).mean()
    assert nll_map < tempered_nll(scores, labels, t_one) - 0.01
    held_out = _frame_dependent(seed=1)
    ece_map = expected_calibration_error(softmax(held_out[0] / np.exp(m.log_temperature(held_out[1]))[:, None]), held_out[2])
    assert ece_map < expected_calibration_error(softmax(held_out[0] / t_one), held_out[2])


def test_constant_feature_gives_one_temperature_and_the_map_never_sharpens_past_its_fit_frames():
    scores, feature, labels = _frame_dependent()
    flat = fit_evidence_temperature(scores, np.full(len(labels), -5.0), labels)
    assert flat.slope == 0.0 and np.exp(flat.log_t0) == pytest.approx(fit_temperature(scores, labels))
    m = fit_evidence_temperature(scores, feature, labels)
    assert m.log_t_lo == pytest.approx(m.log_temperature(feature).min())
    far = np.array([feature.max() + 1e4, feature.min() - 1e5])  # off the fit range both ways
    assert m.log_temperature(far)[0] == m.log_t_lo and m.log_temperature(far)[1] == m.log_t_hi
    d = m.to_dict()
    assert d["feature"] == "top_class_score" and set(d) >= {"log_t0", "slope", "ref", "log_t_lo", "log_t_hi"}


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="top_scores"):
        fit_evidence_temperature(np.zeros((3, 3)), np.array([0.0, np.nan, 1.0]), np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="fit_evidence_temperature"):
        fit_evidence_temperature(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64))


def test_calibration_metrics_with_frame_temperatures():
    scores, feature, labels = _frame_dependent(600)
    t = np.exp(0.4 - 0.5 * (feature - feature.mean()) / feature.std())
    m = calibration_metrics(scores, labels, 2.0, frame_temperatures=t)
    assert m["temperature"] == 2.0
    assert m["ece"] == pytest.approx(expected_calibration_error(softmax(scores / t[:, None]), labels))
    assert m["ece_raw"] == pytest.approx(expected_calibration_error(softmax(scores), labels))


def _mapped_policy(dtype=torch.float64):
    policy = lane_policy("binarize_aligned", temperature=1.3, dtype=dtype)
    x = torch.from_numpy(frames(6))
    with torch.no_grad():
        top = policy._joint(x).amax(1).double().numpy()
    ref = float(np.median(top))
    policy.set_temperature_map(0.2, -2.0 / max(1e-9, float(top.std())), ref, -0.5, 3.0)
    return policy, x


def test_policy_applies_the_map_in_every_query_but_the_masked_one(tmp_path: Path):
    policy, x = _mapped_policy()
    with torch.no_grad():
        joint = policy._joint(x).double()
        log_t = (policy.t_log0 + policy.t_slope * (joint.amax(1) - policy.t_ref)).clamp(-0.5, 3.0)
        expected = torch.softmax(joint / log_t.exp().unsqueeze(1), 1)
        assert log_t.std() > 0.1  # the frames do get different temperatures
        torch.testing.assert_close(policy(x).double(), expected, atol=1e-9, rtol=0)
        torch.testing.assert_close(policy.log_posterior(x).exp().double(), expected, atol=1e-9, rtol=0)
        probs, ev = policy.probs_and_evidence(x)
        torch.testing.assert_close(probs.double(), expected, atol=1e-9, rtol=0)
        torch.testing.assert_close(ev, policy.log_evidence(x))  # the evidence is not tempered
        masked = policy.forward_masked(x, torch.zeros(6, 45, 80, dtype=torch.bool)).double()
        torch.testing.assert_close(masked, torch.softmax(joint / 1.3, 1), atol=1e-9, rtol=0)  # one temperature
    pt, npz = export_policy(policy, tmp_path / "policy.pt")
    np.testing.assert_allclose(load_policy(pt).predict(x.numpy()), expected.numpy(), atol=1e-9)
    numpy_rt = load_npz(npz)
    np.testing.assert_allclose(numpy_rt.predict(x.numpy()), expected.numpy(), atol=1e-9)
    assert numpy_rt.temperature == pytest.approx(1.3) and numpy_rt.temperature_map[1] == pytest.approx(policy.t_slope)


def test_float32_policy_with_a_map_agrees_with_numpy(tmp_path: Path):
    policy, x = _mapped_policy(torch.float32)
    _, npz = export_policy(policy, tmp_path / "policy.pt")
    with torch.no_grad():
        eager = policy(x).double().numpy()
    np.testing.assert_allclose(load_npz(npz).predict(x.numpy()), eager, atol=1e-3)


def test_files_without_a_map_use_the_one_temperature_and_a_bad_map_is_named(tmp_path: Path):
    policy = lane_policy("binarize_aligned", temperature=1.7)
    _, npz = export_policy(policy, tmp_path / "plain.pt")
    arrays = dict(np.load(npz))
    assert "temperature_map" not in arrays and load_npz(npz).temperature_map is None
    arrays["temperature_map"] = np.array([0.0, 1.0, 0.0, 2.0, 1.0])  # lo > hi
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(PolicyFormatError, match="bad.npz: temperature_map"):
        load_npz(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="temperature map"):
        policy.set_temperature_map(0.0, float("nan"), 0.0, -1.0, 1.0)


def test_calibration_map_is_checked_by_name():
    with pytest.raises(ConfigError, match="data.calibration_map"):
        check_config(compose_cfg(TINY_CONV + ["data.calibration_map=frames"]))


def test_train_fits_the_map_on_the_calibration_frames_and_records_it(tmp_path: Path):
    extra = ["data.calibration_frames=40", "data.calibration_tracks=4", "data.calibration_fit=calibration"]
    cfg = [o for o in TINY_CONV if not o.startswith("data.calibration_")] + extra
    metrics = run(compose_cfg(cfg + ["data.calibration_map=evidence"]), tmp_path / "map")
    plain = run(compose_cfg(cfg + ["data.calibration_map=temperature"]), tmp_path / "plain")
    cal, tmap = metrics["calibration"], metrics["calibration"]["temperature_map"]
    assert plain["calibration"]["temperature_map"] is None and tmap["feature"] == "top_class_score"
    assert cal["temperature"] == pytest.approx(plain["calibration"]["temperature"])  # the same one-T fit beside it
    assert metrics["accuracy"] == plain["accuracy"]  # a positive temperature per frame keeps every argmax
    assert load_policy(tmp_path / "map" / "policy.pt").metadata["temperature_map"] == tmap
    assert load_npz(tmp_path / "map" / "policy.npz").temperature_map[1] == pytest.approx(tmap["slope"])


def test_summary_line_names_the_evidence_map():
    """train.py's summary line says when the temperature depends on the frame, with the map's floor
    and slope; with one temperature it shows T alone."""
    import importlib.util
    import math
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("train_entry", Path(__file__).resolve().parents[1] / "train.py")
    train_entry = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(train_entry)
    one = {"temperature": 1.25}
    assert train_entry.temperature_part(one) == "T 1.25"
    mapped = {"temperature": 1.25, "temperature_map": {"log_t_lo": math.log(0.95), "slope": -0.0021}}
    assert train_entry.temperature_part(mapped) == "T 1.25, by evidence from 0.95 (slope -0.0021/nat)"


def test_temperature_range_holds_learnspn_sized_scores_and_flags_its_ends():
    rng = np.random.default_rng(5)
    labels = rng.integers(0, 3, 400)
    # class scores hundreds of nats apart, right 70 % of the time: the NLL-optimal T is in the hundreds
    noise = rng.normal(0.0, 300.0, (400, 3))
    noise[np.arange(400), labels] += 160.0
    t = fit_temperature(noise, labels)
    assert 100.0 < t < 5000.0 and not temperature_at_bound(t)
    assert tempered_nll(noise, labels, t) < tempered_nll(noise, labels, 100.0)
    # always right by a wide margin: the fit sharpens to the lower end and says so
    sure = np.zeros((30, 3))
    sure[np.arange(30), labels[:30]] = 50.0
    t_sure = fit_temperature(sure, labels[:30])
    assert temperature_at_bound(t_sure) and t_sure == pytest.approx(0.05, rel=1e-6)
    assert calibration_metrics(sure, labels[:30], t_sure)["temperature_at_bound"] is True
    assert calibration_metrics(noise, labels, t)["temperature_at_bound"] is False
