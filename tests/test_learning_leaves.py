"""Leaf learning by hard EM on compiled (LearnSPN-style) networks."""

import numpy as np
import pytest
import torch

from spn_torch.compile import compile_spn
from spn_torch.graph import Categorical, Gaussian, Graph, Indicator, Product, Sum
from spn_torch.learning import WeightLearningConfig, train_weights


def _mixture() -> Graph:
    """Y (2 values) x one 3-valued variable X; per class a mixture of two categorical leaves."""
    def branch(y):
        mix = Sum([Categorical(1, [0.6, 0.3, 0.1]), Categorical(1, [0.1, 0.3, 0.6])], [0.5, 0.5])
        return Product([Indicator(0, y, 2), mix])
    return Graph(Sum([branch(0), branch(1)], [0.5, 0.5]), num_vars=2)


def test_hard_em_reestimates_categorical_leaves_from_mpe_counts():
    spn = compile_spn(_mixture(), torch.float64, class_var=0)
    # class 0 rows: X = 0, 0, 2 -> MPE picks leaf A (0.6) for X = 0 and leaf B (0.6) for X = 2
    x = torch.tensor([[0, 0], [0, 0], [0, 2]])
    cfg = WeightLearningConfig(method="em", epochs=1, batch_size=10, smoothing=1.0, learn_leaves=True)
    before = spn.categorical.log_probs.detach().clone()
    train_weights(spn, x, 0, 2, cfg)
    table = torch.exp(spn.categorical.log_probs.detach())
    rows = [i for i in range(table.shape[0]) if int(spn.categorical.var[i]) == 1]
    got = sorted(table[rows].tolist(), key=lambda r: -r[0])
    # leaf A (class 0) saw X=0 twice: (2+1, 0+1, 0+1) / 5; leaf B (class 0) saw X=2 once: (1, 1, 2) / 4
    assert any(np.allclose(r, [3 / 5, 1 / 5, 1 / 5]) for r in got)
    assert any(np.allclose(r, [1 / 4, 1 / 4, 2 / 4]) for r in got)
    # class 1 leaves saw nothing: (0 + 1) / 3 each with smoothing 1
    assert sum(np.allclose(r, [1 / 3, 1 / 3, 1 / 3]) for r in got) == 2
    ind = [i for i in range(table.shape[0]) if int(spn.categorical.var[i]) == 0]
    assert torch.equal(spn.categorical.log_probs.detach()[ind], before[ind])  # indicators stay fixed


def test_hard_em_reestimates_gaussian_leaves():
    g = Graph(Sum([Product([Indicator(0, 0, 2), Gaussian(1, 1.0, 1.0)]),
                   Product([Indicator(0, 1, 2), Gaussian(1, 5.0, 1.0)])], [0.5, 0.5]), num_vars=2)
    spn = compile_spn(g, torch.float64, class_var=0)
    x = torch.tensor([[0, 1.0], [0, 3.0], [1, 6.0], [1, 8.0]], dtype=torch.float64)  # negative = missing
    train_weights(spn, x, 0, 2, WeightLearningConfig(method="em", epochs=1, batch_size=10, learn_leaves=True))
    order = torch.argsort(spn.gaussian.mean.detach())
    assert torch.allclose(spn.gaussian.mean.detach()[order], torch.tensor([2.0, 7.0], dtype=torch.float64))
    assert torch.allclose(torch.exp(spn.gaussian.log_std.detach()[order]), torch.tensor([1.0, 1.0], dtype=torch.float64))


def test_hard_gradient_methods_refuse_leaf_learning_on_compiled_networks():
    spn = compile_spn(_mixture(), torch.float64, class_var=0)
    with pytest.raises(ValueError, match="learn_leaves"):
        train_weights(spn, torch.tensor([[0, 1]]), 0, 2, WeightLearningConfig(method="hd", learn_leaves=True, epochs=1))
