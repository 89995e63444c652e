"""Stepwise (mini-batch) hard EM on a tensorized network: weights.em_step."""

import pytest
import torch

from spn_torch.learning import WeightLearningConfig
from spn_torch.learning.tensorized import TensorizedHardEM, TensorizedModel
from spn_torch.tensorized import ConvSPNConfig, build_convspn


def _tiny_net():
    """1x2 image, 2 levels, K = 2, one 1x2 stage; class sums (0.6, 0.4), (0.3, 0.7), (0.5, 0.5)."""
    cfg = ConvSPNConfig(components=2, channels=(), patches=((1, 2),), shared_stages=0, init_noise=0.0, leaf_init="uniform")
    net = build_convspn(cfg, 1, 2, 2, 3, dtype=torch.float64)
    p = torch.tensor([[[0.8, 0.1], [0.2, 0.9]], [[0.7, 0.1], [0.3, 0.9]]], dtype=torch.float64)  # (W, level, K)
    w = torch.tensor([[0.6, 0.4], [0.3, 0.7], [0.5, 0.5]], dtype=torch.float64)
    with torch.no_grad():
        net.leaf.logits.copy_(torch.log(p).unsqueeze(0))
        net.stages[0].sum.logits.copy_(torch.log(w).view(1, 1, 3, 2))
    return net, w


def test_stepwise_em_moves_each_distribution_a_step_toward_the_batch_estimate():
    net, w = _tiny_net()
    # MPE children (hand-computed in tests/test_convspn.py): class 0 -> 0, class 1 -> 1, class 2 -> 0
    rows = torch.tensor([[0, 0, 0], [1, 1, 1], [0, 1, 2]])
    model = TensorizedModel(net, 2, 3)
    em = TensorizedHardEM(model, WeightLearningConfig(method="em", smoothing=1.0, em_step=0.25))
    em.step(model.prepare(rows))  # the M-step happens inside step
    fresh = torch.tensor([[2 / 3, 1 / 3], [1 / 3, 2 / 3], [2 / 3, 1 / 3]], dtype=torch.float64)
    got = torch.exp(net.stages[0].sum.log_weights())[0, 0]
    assert torch.allclose(got, 0.75 * w + 0.25 * fresh)
    assert torch.allclose(got.sum(-1), torch.ones(3, dtype=torch.float64))
    em.end_epoch()  # nothing counted since: no further change
    assert torch.allclose(torch.exp(net.stages[0].sum.log_weights())[0, 0], 0.75 * w + 0.25 * fresh)


@pytest.mark.parametrize("step", [0.0, 1.5, float("nan")])
def test_em_step_outside_0_1_is_a_named_error(step):
    with pytest.raises(ValueError, match="em_step"):
        WeightLearningConfig(method="em", em_step=step)
