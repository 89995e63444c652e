"""A tensorized SPN policy: policy.pt, policy.npz (numpy runtime parity), the trained-network file."""

from pathlib import Path

import numpy as np
import pytest
import torch

from deploy.numpy_runtime import load_npz
from deploy.runtime import load_policy
from spn_torch.lane.policy import TensorizedPolicy, export_policy, policy_metadata
from spn_torch.lane.preprocess import Preprocess
from spn_torch.semiring import Semiring
from spn_torch.tensorized import ConvSPNConfig, build_convspn
from spn_torch.tensorized.export import load_tensorized, save_tensorized

CASES = {
    "binarize_aligned": ("binarize", dict(components=3, channels=(3, 4), patches=((2, 2), (3, 4), (4, 5)), shared_stages=1)),
    "q2_shuffled": ("q2", dict(components=2, channels=(3,), patches=((3, 2), (5, 8)), shared_stages=0, pairing="shuffled")),
}


def frames(n: int = 6, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(40, 200, (n, 1, 1, 3))
    noise = rng.integers(-40, 40, (n, 45, 80, 3))
    stripe = np.zeros((n, 45, 80, 3), np.int64)
    stripe[:, :, 30:38] = 60
    return np.clip(base + noise + stripe, 0, 255).astype(np.uint8)


def lane_policy(case: str, temperature: float = 1.0, dtype: torch.dtype = torch.float64) -> TensorizedPolicy:
    method, options = CASES[case]
    pre = Preprocess(method)
    net = build_convspn(ConvSPNConfig(init_noise=1.0, **options), 45, 80, pre.num_levels, 3, seed=3, dtype=dtype)
    return TensorizedPolicy(pre, net, policy_metadata(pre, "spn", structure="convspn"), temperature=temperature)


@pytest.mark.parametrize("case", sorted(CASES))
def test_numpy_runtime_matches_the_torch_policy(case: str, tmp_path: Path) -> None:
    policy = lane_policy(case, temperature=1.7)
    x = frames()
    with torch.no_grad():
        eager_probs = policy(torch.from_numpy(x)).double().numpy()
        eager_ev = policy.log_evidence(torch.from_numpy(x)).double().numpy()
    pt, npz = export_policy(policy, tmp_path / "policy.pt")
    torch_rt, numpy_rt = load_policy(pt), load_npz(npz)
    p_np, ev_np = numpy_rt.predict_with_evidence(x)
    np.testing.assert_allclose(p_np, eager_probs, atol=1e-9)
    np.testing.assert_allclose(ev_np, eager_ev, rtol=1e-10)
    np.testing.assert_allclose(torch_rt.predict(x), eager_probs, atol=1e-9)
    assert numpy_rt.temperature == pytest.approx(1.7)


def test_float32_policy_agrees_with_the_float64_numpy_runtime(tmp_path: Path) -> None:
    """log S of a frame is about -2,500; float32 rounding leaves ~1e-4 on the posterior."""
    policy = lane_policy("binarize_aligned", dtype=torch.float32)
    x = frames()
    _, npz = export_policy(policy, tmp_path / "policy.pt")
    with torch.no_grad():
        eager = policy(torch.from_numpy(x)).double().numpy()
    np.testing.assert_allclose(load_npz(npz).predict(x), eager, atol=1e-3)


def test_temperature_scales_the_posterior_not_the_evidence() -> None:
    x = torch.from_numpy(frames(3))
    cold, hot = lane_policy("binarize_aligned", 1.0), lane_policy("binarize_aligned", 4.0)
    with torch.no_grad():
        assert torch.allclose(cold.log_evidence(x), hot.log_evidence(x))
        expected = torch.softmax(torch.log(cold(x)) / 4.0, dim=1)
        assert torch.allclose(hot(x), expected, atol=1e-5)
        masked = torch.zeros(3, 45, 80, dtype=torch.bool)
        assert torch.allclose(hot.forward_masked(x, masked), hot(x), atol=1e-5)


def test_scripted_policy_answers_every_query(tmp_path: Path) -> None:
    policy = lane_policy("q2_shuffled")
    pt, _ = export_policy(policy, tmp_path / "policy.pt")
    mod = torch.jit.load(str(pt))
    x = torch.from_numpy(frames(4))
    probs, ev = mod.probs_and_evidence(x)
    assert torch.allclose(probs.sum(1), torch.ones(4, dtype=probs.dtype), atol=1e-5)
    missing = torch.zeros(4, 45, 80, dtype=torch.bool)
    missing[:, :20] = True
    masked = mod.forward_masked(x, missing)
    assert masked.shape == (4, 3) and not torch.allclose(masked, probs)
    rows = torch.full((2, 3601), -1, dtype=torch.long)
    rows[:, -1] = torch.tensor([0, 2])
    completed, _ = mod.spn.mpe(rows)
    assert completed.shape == (2, 3601) and bool((completed[:, :-1] >= 0).all())


def test_trained_network_file_round_trips(tmp_path: Path) -> None:
    net = lane_policy("q2_shuffled").spn
    path = save_tensorized(net, tmp_path / "structure.json")
    assert (tmp_path / "structure_weights.npz").is_file()
    back = load_tensorized(path, torch.float64)
    rows = torch.randint(0, 4, (5, 3601))
    rows[:, -1] = torch.randint(0, 3, (5,))
    assert torch.allclose(back(rows), net(rows), atol=1e-9)


def test_max_product_class_scores_in_both_runtimes(tmp_path: Path) -> None:
    policy = lane_policy("q2_shuffled", temperature=1.3)
    policy.spn.max_classes = True
    x = frames()
    levels = policy.preprocess(torch.from_numpy(x)).view(-1, 45, 80)
    with torch.no_grad():
        scores = policy.spn.joint_from_levels(levels, None, Semiring.MAX_PRODUCT)
        joint = policy.spn.joint_from_levels(levels, None, Semiring.SUM_PRODUCT)
        probs, ev = policy.probs_and_evidence(torch.from_numpy(x))
    assert torch.allclose(probs, torch.softmax(scores / 1.3, 1)) and torch.allclose(ev, torch.logsumexp(joint, 1))
    _, npz = export_policy(policy, tmp_path / "policy.pt")
    p_np, ev_np = load_npz(npz).predict_with_evidence(x)
    np.testing.assert_allclose(p_np, probs.numpy(), atol=1e-9)
    np.testing.assert_allclose(ev_np, ev.numpy(), rtol=1e-10)
    assert load_tensorized(save_tensorized(policy.spn, tmp_path / "s.json"), torch.float64).max_classes


def test_exported_policy_checks_its_input_once_with_a_clear_error(tmp_path: Path) -> None:
    """The policies preprocess through Preprocess.discretize (no second check): every entry point of the
    exported and frozen policy must still reject bad frames with the policy's own message."""
    from deploy.runtime import frozen_copy

    pt, _ = export_policy(lane_policy("binarize_aligned"), tmp_path / "policy.pt")
    mod = torch.jit.load(str(pt))
    good = torch.from_numpy(frames(2))
    assert torch.equal(mod.preprocess.discretize(good), mod.preprocess(good))
    for module in (mod, frozen_copy(mod)):
        for call in (module.forward, module.probs_and_evidence):
            call(good)
            with pytest.raises((ValueError, torch.jit.Error), match="policy input must be a uint8"):
                call(good.to(torch.float32))
            with pytest.raises((ValueError, torch.jit.Error), match=r"policy input must have shape \(batch, 45, 80, 3\)"):
                call(good[:, :, :40].contiguous())
    for name in ("log_posterior", "log_evidence", "log_evidence_parts"):
        with pytest.raises((ValueError, torch.jit.Error), match="policy input must"):
            getattr(mod, name)(good[0])
