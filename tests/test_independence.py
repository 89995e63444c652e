"""G-tests and dependency components: agreement with scipy, bounds, planted structure, edge cases."""

import numpy as np
import pytest
import torch
from scipy.stats import chi2_contingency

from gtest_reference import g_statistic_table, g_test, pairwise_g
from spn_torch.structure.independence import DependencyOracle, GTestCounter, chi2_critical, connected_components


def _scipy_g(x: np.ndarray, y: np.ndarray) -> tuple[float, int, float]:
    _, xi = np.unique(x, return_inverse=True)
    _, yi = np.unique(y, return_inverse=True)
    table = np.zeros((xi.max() + 1, yi.max() + 1))
    np.add.at(table, (xi, yi), 1)
    g, p, dof, _ = chi2_contingency(table, correction=False, lambda_="log-likelihood")
    return float(g), int(dof), float(p)


def test_g_by_hand_2x2() -> None:
    # table [[10, 20], [30, 40]]: G = 2 sum O ln(O/E)
    t = np.array([[10.0, 20.0], [30.0, 40.0]])
    e = t.sum(1, keepdims=True) * t.sum(0, keepdims=True) / t.sum()
    expected = 2 * np.sum(t * np.log(t / e))
    g, dof = g_statistic_table(t)
    assert dof == 1 and g == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_g_matches_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 200))
    x = rng.integers(0, int(rng.integers(2, 6)), n)
    y = np.where(rng.random(n) < 0.5, x, rng.integers(0, 4, n))
    g, dof, p = g_test(x, y)
    g2, dof2, p2 = _scipy_g(x, y)
    assert dof == dof2 and g == pytest.approx(g2, rel=1e-9, abs=1e-9) and p == pytest.approx(p2, rel=1e-6, abs=1e-12)


def test_blocked_pairwise_matches_single_pairs() -> None:
    rng = np.random.default_rng(1)
    x = rng.integers(0, 4, (150, 6))
    x[:, 3] = (x[:, 0] + rng.integers(0, 2, 150)) % 4
    x[:, 5] = 2  # constant column
    xt = torch.from_numpy(x)
    g, dof = pairwise_g(xt[:, :3], xt[:, 3:], 4)
    oracle = DependencyOracle(xt, 4, torch.from_numpy(chi2_critical(0.01, 9)), 1 << 20, torch.float64, GTestCounter())
    g_all = oracle.g(torch.arange(3), torch.arange(3, 6))
    g_none = oracle.g(torch.arange(3), None)[:, 3:]
    for i in range(3):
        for j in range(3):
            ref, ref_dof, _ = _scipy_g(x[:, i], x[:, 3 + j]) if j != 2 else (0.0, 0, 1.0)
            assert float(g[i, j]) == pytest.approx(ref, abs=1e-8)
            assert float(g_all[i, j]) == pytest.approx(ref, abs=1e-8)
            assert float(g_none[i, j]) == pytest.approx(ref, abs=1e-8)
            assert int(dof[i, j]) == ref_dof


def test_float32_close_to_float64() -> None:
    rng = np.random.default_rng(2)
    x = torch.from_numpy(rng.integers(0, 16, (500, 20)))
    crit = torch.from_numpy(chi2_critical(0.01, 225))
    o32 = DependencyOracle(x, 16, crit, 1 << 20, torch.float32, GTestCounter())
    o64 = DependencyOracle(x, 16, crit, 1 << 20, torch.float64, GTestCounter())
    a = torch.arange(20)
    assert torch.allclose(o32.g(a, a).double(), o64.g(a, a), atol=0.05)


def test_critical_values_give_the_p_value_rule() -> None:
    crit = chi2_critical(0.01, 10)
    assert np.isinf(crit[0])
    from scipy.stats import chi2

    assert chi2.sf(crit[1:], np.arange(1, 11)) == pytest.approx(np.full(10, 0.01))


def test_entropy_bound_never_drops_a_dependent_pair() -> None:
    rng = np.random.default_rng(3)
    n = 40
    x = rng.integers(0, 8, (n, 30))
    x[:, 1] = x[:, 0]
    x[:, 2] = x[:, 0] // 2
    xt = torch.from_numpy(x)
    crit = torch.from_numpy(chi2_critical(0.01, 49))
    counter = GTestCounter()
    oracle = DependencyOracle(xt, 8, crit, 1 << 20, torch.float64, counter)
    a = torch.arange(30)
    dep = oracle.dependent(a, a)
    g = oracle.g(a, a)
    dof = (oracle.r[a] - 1)[:, None] * (oracle.r[a] - 1)[None, :]
    exact = (g > oracle.critical[dof]) & (dof > 0)
    assert torch.equal(dep, exact) and bool(dep[0, 1]) and bool(dep[0, 2])


def _planted(rng: np.random.Generator, n: int, blocks: list[int], k: int = 3, noise: float = 0.15) -> np.ndarray:
    cols = []
    for size in blocks:
        z = rng.integers(0, k, n)
        for _ in range(size):
            cols.append(np.where(rng.random(n) < noise, rng.integers(0, k, n), z))
    return np.stack(cols, 1)


@pytest.mark.parametrize("block", [1 << 24, 64])
def test_components_recover_planted_blocks(block: int) -> None:
    rng = np.random.default_rng(4)
    x = _planted(rng, 800, [4, 1, 5, 3, 1])
    perm = rng.permutation(x.shape[1])
    xt = torch.from_numpy(x[:, perm])
    comps = connected_components(xt, 3, torch.from_numpy(chi2_critical(0.01, 4)), block=block)
    found = sorted(sorted(perm[c.numpy()].tolist()) for c in comps)
    assert found == [[0, 1, 2, 3], [4], [5, 6, 7, 8, 9], [10, 11, 12], [13]]


def test_constant_and_duplicate_columns() -> None:
    x = np.zeros((50, 4), dtype=np.int64)
    x[:, 1] = np.arange(50) % 2
    x[:, 2] = x[:, 1]  # duplicate column: dependent
    comps = connected_components(torch.from_numpy(x), 2, torch.from_numpy(chi2_critical(0.01, 1)))
    assert [c.tolist() for c in comps] == [[0], [1, 2], [3]]
