"""Discriminative (conditional) hard EM on a tensorized network: weights.em_objective=conditional."""

import math

import pytest
import torch

from spn_torch.learning import WeightLearningConfig, train_weights
from spn_torch.learning.ebw import ebw_update
from spn_torch.learning.tensorized import TensorizedHardEM, TensorizedModel
from spn_torch.tensorized import ConvSPNConfig, build_convspn
from convspn_hand import HAND_ROWS, hand_convspn


def conditional(**changes):
    return WeightLearningConfig(method="em", em_objective="conditional", em_class_scores="max", learn_leaves=True, **changes)


def test_ebw_update_keeps_every_distribution_normalized_and_positive():
    gen = torch.Generator().manual_seed(0)
    log_p = torch.log_softmax(3 * torch.randn(50, 7, 4, generator=gen, dtype=torch.float64), dim=1)
    num = torch.randint(0, 20, (50, 7, 4), generator=gen).double()
    den = torch.randint(0, 200, (50, 7, 4), generator=gen).double()  # denominator far larger: D must grow
    den[0] = 0.0  # numerator only
    num[1] = 0.0  # denominator only
    num[2] = den[2] = 0.0  # unreached: unchanged
    for e in (1e-3, 1.0, 10.0):
        fresh = ebw_update(log_p, num, den, axis=1, e=e)
        p = fresh.exp()
        assert bool(torch.isfinite(fresh).all()) and bool((p > 0).all())
        assert torch.allclose(p.sum(1), torch.ones(50, 4, dtype=torch.float64))
        assert torch.allclose(fresh[2], log_p[2])
        # an entry at most halves per update (D >= 2 D_min)
        assert bool(((p >= 0.5 * log_p.exp() - 1e-12) | (num >= den)).all())


def test_ebw_update_moves_mass_from_denominator_to_numerator():
    log_p = torch.log(torch.tensor([0.5, 0.5], dtype=torch.float64))
    fresh = ebw_update(log_p, torch.tensor([3.0, 0.0], dtype=torch.float64), torch.tensor([0.0, 3.0], dtype=torch.float64), 0, 1.0)
    assert fresh.exp()[0] > 0.5 > fresh.exp()[1]


def test_a_conditional_step_moves_probability_to_the_true_class_tree():
    net, w = hand_convspn()
    model = TensorizedModel(net, 2, 3)
    em = TensorizedHardEM(model, conditional())
    assert net.max_classes
    row = model.prepare(HAND_ROWS[2:])  # pixels (0, 1), class 2; max-product picks class 0
    before = model.joint(row[0], net_mode_max()).log_softmax(1)[0].exp()
    assert int(before.argmax()) == 0
    em.step(row)
    # class 2's MPE child is 0, class 0's too: EBW by hand (E = 2, see spn_torch/learning/ebw.py)
    # class 2 (0.5, 0.5), num (1, 0), den (0, 0): D = 2          -> (2/3, 1/3)
    # class 0 (0.6, 0.4), num (0, 0), den (1, 0): D = 2 / 0.6    -> (1 / (2/0.6 - 1), 0.4 * (2/0.6) / (2/0.6 - 1))
    # class 1 unused: unchanged; prior (1/3 each), num (0, 0, 1), den (1, 0, 0): D = 6 -> (1/6, 2/6, 3/6)
    d0 = 2 / 0.6
    want = torch.tensor([[1 / (d0 - 1), 0.4 * d0 / (d0 - 1)], [0.3, 0.7], [2 / 3, 1 / 3]], dtype=torch.float64)
    got = torch.exp(net.stages[0].sum.log_weights())[0, 0]
    assert torch.allclose(got, want)
    assert torch.allclose(net.log_params()[-1].exp(), torch.tensor([1 / 6, 2 / 6, 3 / 6], dtype=torch.float64))
    # both trees use the same leaf components for this row: the leaves keep their values
    assert torch.allclose(net.log_params()[0].exp()[0, :, :, 0], torch.tensor([[0.8, 0.2], [0.7, 0.3]], dtype=torch.float64))
    after = model.joint(row[0], net_mode_max()).log_softmax(1)[0].exp()
    assert after[2] > before[2] and int(after.argmax()) == 2


def test_a_row_classified_right_changes_nothing():
    net, w = hand_convspn()
    model = TensorizedModel(net, 2, 3)
    em = TensorizedHardEM(model, conditional())
    before = [p.detach().clone() for p in net.log_params()]
    em.step(model.prepare(HAND_ROWS[:1]))  # pixels (0, 0), class 0: max-product picks class 0
    for a, b in zip(before, net.log_params()):
        assert torch.allclose(a, b)


def net_mode_max():
    from spn_torch.semiring import Semiring
    return Semiring.MAX_PRODUCT


def toy_fit(objective: str) -> float:
    """Training accuracy of hard EM on a toy problem: the class is pixel 0's level, pixels 1..7 noise."""
    gen = torch.Generator().manual_seed(1)
    pixels = torch.randint(0, 3, (400, 8), generator=gen)
    rows = torch.cat([pixels, pixels[:, :1]], 1)
    cfg_net = ConvSPNConfig(components=3, channels=[3], patches=[[2, 2], [1, 2]], shared_stages=1)
    net = build_convspn(cfg_net, height=2, width=4, num_values=3, num_classes=3, seed=0, dtype=torch.float64)
    cfg = WeightLearningConfig(method="em", em_objective=objective, em_class_scores="max", learn_leaves=True,
                               epochs=15, batch_size=50, seed=0)
    assert cfg.discriminative == (objective != "joint")
    net, hist = train_weights(net, rows, 8, 3, cfg)
    for p, axis in zip(net.log_params(), [2, -1, -1, 0]):
        assert torch.allclose(p.exp().sum(axis), torch.ones((), dtype=torch.float64))
        assert bool((p.exp() > 0).all())
    return hist.train_acc[-1]


def test_conditional_hard_em_learns_what_the_joint_counts_miss():
    # measured once: joint 0.77, conditional 1.0 (seed 0, E = 2); the assertion leaves margin
    joint, cond = toy_fit("joint"), toy_fit("conditional")
    assert cond > 0.9 and cond > joint + 0.1
    assert toy_fit("conditional_soft") > joint + 0.1  # measured once: 1.0


@pytest.mark.parametrize("field,value", [("em_objective", "mmi"), ("em_ebw", 0.0), ("em_ebw", math.inf),
                                         ("em_warmup", -1), ("em_class_scores", "mean")])
def test_bad_conditional_em_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        WeightLearningConfig(method="em", **{field: value})


def test_em_fields_belong_to_method_em():
    with pytest.raises(ValueError, match="em_objective"):
        WeightLearningConfig(method="d", em_objective="conditional")


def test_ebw_update_survives_probabilities_that_underflow_in_float32():
    log_p = torch.log_softmax(torch.tensor([[0.0, -200.0, -5.0]]), dim=1)  # exp(-200) is 0 in float32
    fresh = ebw_update(log_p, torch.tensor([[0.0, 0.0, 4.0]]), torch.tensor([[1.0, 3.0, 0.0]]), axis=1, e=1.0, floor=1e-6)
    assert fresh.dtype == torch.float32 and bool(torch.isfinite(fresh).all())
    assert torch.allclose(fresh.exp().sum(1), torch.ones(1)) and float(fresh.exp().min()) >= 0.9e-6
