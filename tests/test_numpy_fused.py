"""The fused pass of the numpy tensorized runtime (deploy/numpy_fused.py) against its layered pass and torch."""

import numpy as np
import pytest
import torch

from deploy.numpy_tensorized import NumpyTensorizedSPN
from spn_torch.semiring import Semiring
from spn_torch.tensorized import ConvSPNConfig, build_convspn
from spn_torch.tensorized.export import tensorized_arrays

CASES = {  # padded grids (45 rows, 3x5 and 2x3 patches), shuffled pairing, shared and per-region sums
    "binary_shuffled": (2, dict(components=3, channels=(4, 5), patches=((2, 2), (2, 3), (12, 14)), shared_stages=1,
                                pairing="shuffled")),
    "three_levels": (3, dict(components=2, channels=(3, 3, 4), patches=((1, 3), (3, 2), (2, 2), (4, 7)), shared_stages=0)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_fused_numpy_pass_equals_the_layered_pass_and_torch(case: str) -> None:
    levels, options = CASES[case]
    net = build_convspn(ConvSPNConfig(init_noise=1.0, **options), 45, 80, levels, 3, seed=5, dtype=torch.float64)
    spn = NumpyTensorizedSPN(tensorized_arrays(net))
    assert spn.fused is not None, "a first stage of few configurations runs fused"
    pixels = np.random.default_rng(2).integers(0, levels, (7, 3600))
    pixels[0] = 0
    pixels[1] = levels - 1
    fused = spn.class_log_joint(pixels)
    assert fused.shape == (7, 3)
    spn.fused = None
    layered = spn.class_log_joint(pixels)
    np.testing.assert_allclose(fused, layered, rtol=1e-12, atol=1e-9)
    with torch.no_grad():
        torch_joint = net.freeze().joint_from_levels(torch.from_numpy(pixels).view(-1, 45, 80), None, Semiring.SUM_PRODUCT).numpy()
    np.testing.assert_allclose(fused, torch_joint, rtol=1e-10, atol=1e-8)
    one = NumpyTensorizedSPN(tensorized_arrays(net))
    np.testing.assert_allclose(one.class_log_joint(pixels[3:4]), fused[3:4], rtol=1e-12, atol=1e-9)


def test_many_configurations_run_stage_by_stage() -> None:
    net = build_convspn(ConvSPNConfig(components=2, channels=(3,), patches=((3, 2), (15, 40)), shared_stages=0),
                        45, 80, 4, 3, seed=1, dtype=torch.float64)  # 4 ** 6 configurations per patch
    spn = NumpyTensorizedSPN(tensorized_arrays(net))
    assert spn.fused is None
    pixels = np.random.default_rng(0).integers(0, 4, (2, 3600))
    with torch.no_grad():
        expected = net.joint_from_levels(torch.from_numpy(pixels).view(-1, 45, 80), None, Semiring.SUM_PRODUCT).numpy()
    np.testing.assert_allclose(spn.class_log_joint(pixels), expected, rtol=1e-10)


def test_a_batch_of_several_chunks_equals_the_layered_pass() -> None:
    """A batch runs in chunks of CHUNK frames: one longer than two chunks (the last one partial) gives
    the layered pass's values, row for row."""
    from deploy.numpy_fused import CHUNK

    levels, options = CASES["binary_shuffled"]
    net = build_convspn(ConvSPNConfig(init_noise=1.0, **options), 45, 80, levels, 3, seed=7, dtype=torch.float64)
    spn = NumpyTensorizedSPN(tensorized_arrays(net))
    pixels = np.random.default_rng(4).integers(0, levels, (2 * CHUNK + 5, 3600))
    fused = spn.class_log_joint(pixels)
    assert fused.shape == (2 * CHUNK + 5, 3)
    spn.fused = None
    np.testing.assert_allclose(fused, spn.class_log_joint(pixels), rtol=1e-12, atol=1e-9)
