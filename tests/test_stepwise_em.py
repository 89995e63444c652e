"""Stepwise (mini-batch) hard EM on a tensorized network: weights.em_step."""

import pytest
import torch

from spn_torch.learning import WeightLearningConfig
from spn_torch.learning.tensorized import TensorizedHardEM, TensorizedModel
from convspn_hand import HAND_ROWS, hand_convspn


def test_stepwise_em_moves_each_distribution_a_step_toward_the_batch_estimate():
    net, w = hand_convspn()
    # MPE children (hand-computed in tests/test_convspn.py): class 0 -> 0, class 1 -> 1, class 2 -> 0
    rows = HAND_ROWS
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
