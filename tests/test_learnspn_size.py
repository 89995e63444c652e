"""LearnSPN's size control (issue 15): min_instances as a fraction of n, caps on edges and sums."""

import numpy as np
import pytest

from spn_torch.lane.training import ConfigError, structure_config
from spn_torch.structure import LearnSPNConfig, StructureInputError, learn_spn

pytestmark = pytest.mark.usefixtures("one_thread")


def _mixture(n: int, seed: int, vars_: int = 12, k: int = 3, components: int = 6) -> np.ndarray:
    """``(n, vars_)`` draws from a mixture of ``components`` product distributions (clusters to find)."""
    rng = np.random.default_rng(seed)
    probs = rng.dirichlet(np.full(k, 0.3), size=(components, vars_))  # (c, v, k)
    z = rng.integers(0, components, n)
    u = rng.random((n, vars_, 1))
    return (u > np.cumsum(probs[z], axis=2)).sum(2).clip(0, k - 1)


def _learn(x: np.ndarray, **opts) -> dict:
    res = learn_spn(x, [3] * x.shape[1], LearnSPNConfig(kmeans_n_init=1, **opts), seed=0)
    res.graph.validate(require_normalized=True)
    return res.stats


def test_fraction_keeps_size_from_growing_with_n() -> None:
    small, large = _mixture(400, 0), _mixture(1600, 1)
    plain = (_learn(small, min_instances=10), _learn(large, min_instances=10))
    frac = (_learn(small, min_instances=10, min_instances_fraction=0.1),
            _learn(large, min_instances=10, min_instances_fraction=0.1))
    assert frac[1]["min_instances_used"] == 160 and frac[0]["min_instances_used"] == 40
    assert plain[1]["min_instances_used"] == 10
    # without the fraction 4x the data gives a clearly larger network; with it, it does not
    assert plain[1]["edges"] > 1.5 * plain[0]["edges"]
    assert frac[1]["edges"] < plain[1]["edges"] / 2
    assert frac[1]["edges"] <= 1.5 * frac[0]["edges"]  # sublinear: 4x the data, at most 1.5x the edges


@pytest.mark.parametrize("class_split", [False, True])
def test_edge_cap_holds_and_binds(class_split: bool) -> None:
    x = _mixture(1600, 2)
    x[:, -1] = x[:, -1] % 3  # the class column for class_split
    opts = dict(min_instances=10, class_split=class_split)
    free = learn_spn(x, [3] * 12, LearnSPNConfig(kmeans_n_init=1, **opts), class_var=11).stats
    cap = free["edges"] // 3
    capped = learn_spn(x, [3] * 12, LearnSPNConfig(kmeans_n_init=1, max_edges=cap, **opts), class_var=11)
    capped.graph.validate(require_normalized=True)
    st = capped.stats
    assert st["edges"] <= cap < free["edges"]
    assert st["size_capped"] > 0 and st["sums"] > 0  # the budget was used, not everything factorized
    assert st["edges"] >= 0.5 * cap  # largest-first expansion spends most of the budget


def test_sum_cap() -> None:
    x = _mixture(1600, 3)
    free = _learn(x, min_instances=10)
    st = _learn(x, min_instances=10, max_sum_nodes=3)
    assert free["sums"] > 3 and st["sums"] == 3 and st["edges"] < free["edges"]


def test_no_cap_is_the_learners_own_order() -> None:
    x = _mixture(600, 4)
    cfg = LearnSPNConfig(min_instances=20, kmeans_n_init=1)
    loose = LearnSPNConfig(min_instances=20, kmeans_n_init=1, min_instances_fraction=0.01)  # 6 < 20: no effect
    a, b = learn_spn(x, [3] * 12, cfg), learn_spn(x, [3] * 12, loose)
    assert a.graph.to_dict() == b.graph.to_dict()


def test_cap_below_the_factorized_model_is_an_error() -> None:
    with pytest.raises(StructureInputError, match="max_edges=5 is below the 12 edges"):
        learn_spn(_mixture(100, 5), [3] * 12, LearnSPNConfig(max_edges=5))


@pytest.mark.parametrize("field,value", [("min_instances_fraction", 1.0), ("min_instances_fraction", -0.1),
                                         ("max_edges", 0), ("max_sum_nodes", 2.5), ("max_edges", True)])
def test_bad_options_name_the_field(field: str, value) -> None:
    with pytest.raises(ValueError, match=f"LearnSPNConfig.{field}"):
        LearnSPNConfig(**{field: value})


def test_config_group_accepts_and_checks_the_fields() -> None:
    base = {"structure": {"name": "learnspn", "min_instances": 100, "min_instances_fraction": 0.01,
                          "max_edges": 100000, "max_sum_nodes": None}}
    name, conf = structure_config(base)
    assert name == "learnspn" and conf.max_edges == 100000 and conf.min_instances_fraction == 0.01
    with pytest.raises(ConfigError, match="min_instances_fraction"):
        structure_config({"structure": {**base["structure"], "min_instances_fraction": 2}})
