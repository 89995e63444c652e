"""The tensorized (convolutional) SPN against brute-force enumeration on tiny images."""

import io
import itertools

import pytest
import torch

from spn_torch.semiring import Semiring
from spn_torch.tensorized import ConvSPNConfig, ConvSPNConfigError, build_convspn, plan_stages

H, W, LEVELS, C = 2, 4, 3, 3
CONFIGS = {
    "aligned_shared": dict(components=2, channels=(3,), patches=((2, 2), (1, 2)), shared_stages=1),
    "shuffled_per_region": dict(components=3, channels=(2,), patches=((1, 2), (2, 2)), shared_stages=0,
                                pairing="shuffled"),
    "padded": dict(components=2, channels=(), patches=((2, 3),), shared_stages=0, padding=True),
}


def tiny(name: str = "aligned_shared", seed: int = 0, h: int = H, w: int = W, levels: int = LEVELS):
    cfg = ConvSPNConfig(init_noise=1.0, leaf_init="uniform", **CONFIGS[name])
    return build_convspn(cfg, h, w, levels, C, seed=seed, dtype=torch.float64)


def all_rows(h: int = H, w: int = W, levels: int = LEVELS) -> torch.Tensor:
    """Every (pixels, class) assignment, ``(levels ** (h * w) * C, h * w + 1)``."""
    pix = torch.tensor(list(itertools.product(range(levels), repeat=h * w)))
    return torch.cat([pix.repeat_interleave(C, 0), torch.arange(C).repeat(len(pix)).unsqueeze(1)], 1)


def completions(row: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """The rows of ``rows`` that agree with ``row`` wherever ``row`` is observed (>= 0)."""
    seen = row >= 0
    return rows[(rows[:, seen] == row[seen]).all(1)]


ROWS = all_rows()


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_joint_is_normalized(name):
    net = tiny(name)
    assert torch.logsumexp(net(ROWS), 0).item() == pytest.approx(0.0, abs=1e-9)
    assert net(torch.full((1, H * W + 1), -1)).item() == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_marginals_and_class_posterior_match_enumeration(name):
    net = tiny(name, seed=3)
    gen = torch.Generator().manual_seed(1)
    for _ in range(4):
        row = torch.randint(0, LEVELS, (H * W + 1,), generator=gen)
        row[-1] = int(torch.randint(0, C, (1,), generator=gen))
        row[torch.rand(H * W + 1, generator=gen) < 0.4] = -1
        expected = torch.logsumexp(net(completions(row, ROWS)), 0)
        assert net(row.unsqueeze(0)).item() == pytest.approx(expected.item(), abs=1e-9)
        joint = torch.stack([torch.logsumexp(net(completions(torch.cat([row[:-1], torch.tensor([c])]), ROWS)), 0)
                             for c in range(C)])
        post = net.class_log_posterior(row.unsqueeze(0), H * W, C)[0]
        assert torch.allclose(post, torch.log_softmax(joint, 0), atol=1e-9)
        assert torch.allclose(net.class_log_joint(row.unsqueeze(0), H * W, C)[0], joint, atol=1e-9)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_mpe_is_the_best_completion_under_max_product(name):
    net = tiny(name, seed=5)
    gen = torch.Generator().manual_seed(2)
    for _ in range(4):
        row = torch.randint(0, LEVELS, (H * W + 1,), generator=gen)
        row[-1] = int(torch.randint(0, C, (1,), generator=gen))
        row[torch.rand(H * W + 1, generator=gen) < 0.5] = -1
        best = net.log_max(completions(row, ROWS)).max()
        completed, value = net.mpe(row.unsqueeze(0))
        assert value.item() == pytest.approx(best.item(), abs=1e-9)
        assert net.log_max(completed.long()).item() == pytest.approx(best.item(), abs=1e-9)
        seen = row >= 0
        assert torch.equal(completed[0, seen].long(), row[seen])
        assert net.log_max(row.unsqueeze(0)).item() == pytest.approx(best.item(), abs=1e-9)


def test_sampling_frequencies_match_the_distribution():
    cfg = ConvSPNConfig(components=3, channels=(), patches=((2, 2),), shared_stages=1, init_noise=1.0, leaf_init="uniform")
    net = build_convspn(cfg, 2, 2, 2, C, seed=7, dtype=torch.float64)
    rows = all_rows(2, 2, 2)
    exact = torch.exp(net(rows))
    torch.manual_seed(0)
    n = 40_000
    draws = net.sample(torch.full((n, 5), -1)).long()
    code = (draws[:, :4] * torch.tensor([8, 4, 2, 1])).sum(1) * C + draws[:, 4]
    freq = torch.bincount(code, minlength=len(rows)).double() / n
    assert 0.5 * (freq - exact).abs().sum().item() < 0.02
    # conditional: pixel 0 = 1 and the class observed; draws keep the evidence
    x = torch.full((n, 5), -1)
    x[:, 0], x[:, 4] = 1, 2
    draws = net.sample(x).long()
    assert bool((draws[:, 0] == 1).all()) and bool((draws[:, 4] == 2).all())
    sub = completions(x[0], rows)
    cond = torch.softmax(net(sub), 0)
    code = (draws[:, 1:4] * torch.tensor([4, 2, 1])).sum(1)
    sub_code = (sub[:, 1:4] * torch.tensor([4, 2, 1])).sum(1)
    freq = torch.bincount(code, minlength=8).double()[sub_code] / n
    assert 0.5 * (freq - cond).abs().sum().item() < 0.02


def test_fused_first_stage_equals_explicit_leaves():
    for name in sorted(CONFIGS):
        net = tiny(name, seed=11)
        levels = torch.randint(0, LEVELS, (6, H, W))
        missing = torch.rand(6, H, W) < 0.3
        params = net.log_params()
        for semiring in (Semiring.SUM_PRODUCT, Semiring.MAX_PRODUCT):
            fused, _ = net.class_values(levels, missing, semiring, params)
            leaves = net.leaf(levels, missing, semiring, params[0])
            explicit, _ = net.class_values_from_leaves(leaves, semiring, params)
            assert torch.allclose(fused, explicit, atol=1e-10)


def test_torchscript_matches_eager_and_round_trips():
    net = tiny("shuffled_per_region", seed=2)
    rows = ROWS[::97].clone()
    rows[::3, 1] = -1
    scripted = torch.jit.script(net)
    buf = io.BytesIO()
    torch.jit.save(scripted, buf)
    buf.seek(0)
    loaded = torch.jit.load(buf)
    for mod in (scripted, loaded):
        assert torch.allclose(mod(rows), net(rows))
        assert torch.allclose(mod.log_max(rows), net.log_max(rows))
        assert torch.allclose(mod.class_log_posterior(rows, H * W, C), net.class_log_posterior(rows, H * W, C))
        assert torch.equal(mod.mpe(rows)[0], net.mpe(rows)[0])
    frozen = tiny("shuffled_per_region", seed=2).freeze()
    assert torch.allclose(torch.jit.script(frozen)(rows), net(rows))


def test_leaf_view_takes_the_semiring_like_the_compiled_engine():
    net = tiny("shuffled_per_region", seed=2)
    rows = ROWS[::97].clone()
    rows[::3, 1] = -1
    scripted = torch.jit.script(net)
    for mod in (net, scripted):
        leaves = mod.leaf_values(rows)  # default: sum-product, missing from the negative entries
        assert torch.allclose(mod.propagate(leaves)[:, -1], net(rows), atol=1e-12)
        best = mod.leaf_values(rows, None, Semiring.MAX_PRODUCT)
        assert not torch.allclose(best, leaves)  # missing pixels give their best log-probability, not 0
        assert torch.allclose(mod.propagate(best, Semiring.MAX_PRODUCT)[:, -1], net.log_max(rows), atol=1e-12)


def test_bools_and_ints_are_refused_as_semiring():
    net = tiny("aligned_shared", seed=1)
    rows = ROWS[:4]
    levels = rows[:, : H * W].reshape(-1, H, W)
    leaves = net.leaf_values(rows)
    calls = {
        "leaf_values": lambda s: net.leaf_values(rows, None, s),
        "propagate": lambda s: net.propagate(leaves, s),
        "joint_from_levels": lambda s: net.joint_from_levels(levels, None, s),
        "class_values": lambda s: net.class_values(levels, None, s, net.log_params()),
    }
    for where, call in calls.items():
        for bad in (True, False, 0, 1, "max"):
            with pytest.raises(ValueError, match=f"TensorizedSPN.{where}: semiring must be Semiring.SUM_PRODUCT"):
                call(bad)
    with pytest.raises(ValueError, match="old use_max=True"):
        net.leaf_values(rows, None, True)
    # sampling is the top-down pass's own flag, not a semiring
    with pytest.raises(ValueError, match="sample must be a bool"):
        net.backtrack(rows, None, Semiring.MAX_PRODUCT)
    scripted = torch.jit.script(net)
    with pytest.raises(RuntimeError, match="Expected a value of type .*Semiring"):  # TorchScript checks the type
        scripted.leaf_values(rows, None, True)


def test_gradients_of_leaf_and_sum_parameters():
    net = tiny("aligned_shared", seed=4)
    rows = ROWS[::997][:6]
    names = ["leaf.logits", "stages.0.sum.logits", "stages.1.sum.logits", "root.logits"]
    params = dict(net.named_parameters())
    assert sorted(params) == sorted(names)

    def cll(*tensors):
        for name, t in zip(names, tensors):
            setattr_param(net, name, t)
        return net.class_log_posterior(rows, H * W, C).gather(1, rows[:, -1:]).sum() + net(rows).sum() * 0.1

    inputs = [params[n].detach().clone().requires_grad_(True) for n in names]
    assert torch.autograd.gradcheck(cll, inputs, eps=1e-6, atol=1e-5)


def setattr_param(net, name, tensor):
    """Replace the parameter ``name`` by a plain tensor (for gradcheck's functional call)."""
    *path, last = name.split(".")
    mod = net
    for p in path:
        mod = getattr(mod, p) if not p.isdigit() else mod[int(p)]
    delattr(mod, last) if last in mod._parameters else None
    setattr(mod, last, tensor)


def test_hard_em_counts_and_m_step_by_hand():
    """1x2 image, 2 levels, K = 2 components, one stage (the 1x2 patch, one sum per class).

    Leaves: component 0 gives level 0 with 0.8 (pixel 0) and 0.7 (pixel 1), component 1 gives
    level 1 with 0.9 at both pixels. Class sums: class 0 (0.6, 0.4), class 1 (0.3, 0.7),
    class 2 (0.5, 0.5); prior uniform.
    Row (0, 0, y=0): products 0.8 * 0.7 = 0.56 vs 0.1 * 0.1 = 0.01 -> child 0.
    Row (1, 1, y=1): 0.2 * 0.3 = 0.06 vs 0.81 -> child 1.
    Row (0, 1, y=2): 0.8 * 0.3 = 0.24 vs 0.1 * 0.9 = 0.09 -> child 0.
    """
    from spn_torch.learning import WeightLearningConfig
    from spn_torch.learning.tensorized import TensorizedHardEM, TensorizedModel

    from convspn_hand import HAND_ROWS, hand_convspn

    net, w = hand_convspn()
    rows = HAND_ROWS
    leaf, edges, prior = net.mpe_counts(rows)
    expected_leaf = torch.zeros(1, 2, 2, 2, dtype=torch.float64)
    expected_leaf[0, 0, 0, 0] = 2  # pixel 0 level 0 by component 0: rows 1 and 3
    expected_leaf[0, 1, 0, 0] = 1  # pixel 1 level 0 by component 0: row 1
    expected_leaf[0, 0, 1, 1] = 1  # pixel 0 level 1 by component 1: row 2
    expected_leaf[0, 1, 1, 1] = 1  # row 2
    expected_leaf[0, 1, 1, 0] = 1  # pixel 1 level 1 by component 0: row 3
    assert torch.equal(leaf, expected_leaf)
    assert torch.equal(edges[0, 0], torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]], dtype=torch.float64))
    assert torch.equal(prior, torch.ones(3, dtype=torch.float64))

    model = TensorizedModel(net, 2, 3)
    em = TensorizedHardEM(model, WeightLearningConfig(method="em", smoothing=1.0, learn_leaves=True))
    em.step(model.prepare(rows))
    em.end_epoch()
    got = torch.exp(net.stages[0].sum.log_weights())[0, 0]
    assert torch.allclose(got, torch.tensor([[2 / 3, 1 / 3], [1 / 3, 2 / 3], [2 / 3, 1 / 3]], dtype=torch.float64))
    leaf_p = torch.exp(net.leaf.log_probs())[0, 0]  # pixel 0: (level, K); component 0 saw level 0 twice
    assert torch.allclose(leaf_p[:, 0], torch.tensor([3 / 4, 1 / 4], dtype=torch.float64))


def test_bad_hyperparameters_are_named_errors():
    with pytest.raises(ConvSPNConfigError, match="'components'"):
        ConvSPNConfig(components=0)
    with pytest.raises(ConvSPNConfigError, match="'channels'"):
        ConvSPNConfig(channels=(4, 4), patches=((2, 2), (2, 2)))
    with pytest.raises(ConvSPNConfigError, match="'patches\\[1\\]'"):
        ConvSPNConfig(patches=((2, 2), (0, 2)), channels=4)
    with pytest.raises(ConvSPNConfigError, match="'pairing'"):
        ConvSPNConfig(pairing="diagonal")
    with pytest.raises(ConvSPNConfigError, match=r"patches\[0\] = \[2, 2\] does not tile the 45x80"):
        plan_stages(ConvSPNConfig(padding=False), 45, 80, 3)
    plan_stages(ConvSPNConfig(padding=False, patches=((3, 2), (3, 2), (5, 4)), channels=4), 45, 80, 3)
    with pytest.raises(ConvSPNConfigError, match="cannot take 8 merge stages"):
        plan_stages(ConvSPNConfig(patches=((2, 2),) * 8, channels=4), 45, 80, 3)
    with pytest.raises(ConvSPNConfigError, match="num_values"):
        build_convspn(ConvSPNConfig(), 45, 80, 1, 3)


def test_sensitivity_map_matches_brute_force():
    from spn_torch.lane.insight import sensitivity, sensitivity_bruteforce

    net = tiny("aligned_shared", seed=9)
    pixels = torch.tensor([0, 2, 1, 1, 0, 2, 2, 1])
    fast, y = sensitivity(net, pixels, H * W, C)
    slow, y2 = sensitivity_bruteforce(net, pixels, H * W, C)
    assert y == y2
    assert torch.allclose(fast.double(), slow.double(), atol=1e-5)


def test_frozen_network_answers_the_same():
    """freeze() keeps the normalized parameters, the first stage's patch table and, for few levels,
    the first stage's sums of every patch configuration; every query must agree with the live network."""
    for name in sorted(CONFIGS):
        for levels_n in (2, 3):
            live = tiny(name, seed=13, levels=levels_n)
            frozen = tiny(name, seed=13, levels=levels_n).freeze()
            assert len(frozen.frozen_lookup) == 3  # 2 ** 4, 3 ** 6 configurations at most
            levels = torch.randint(0, levels_n, (7, H, W))
            missing = torch.rand(7, H, W) < 0.3
            for m in (None, missing):
                for semiring in (Semiring.SUM_PRODUCT, Semiring.MAX_PRODUCT):
                    assert torch.allclose(frozen.joint_from_levels(levels, m, semiring), live.joint_from_levels(levels, m, semiring), atol=1e-10)
            scripted = torch.jit.script(frozen)
            assert torch.allclose(scripted.joint_from_levels(levels, None, Semiring.SUM_PRODUCT), live.joint_from_levels(levels, None, Semiring.SUM_PRODUCT), atol=1e-10)


FUSED_CASES = {  # grids padded at the first and at deeper stages, shared and per-region sums, both pairings
    "deep_pad_shared": (dict(components=3, channels=(4, 5), patches=((2, 2), (2, 2), (2, 2)), shared_stages=2), 9, 9),
    "deep_pad_shuffled": (dict(components=3, channels=(4, 2, 3), patches=((2, 2), (2, 2), (2, 2), (2, 2)),
                               shared_stages=4, pairing="shuffled"), 13, 13),
    "wide_patches": (dict(components=2, channels=(3,), patches=((1, 2), (3, 3)), shared_stages=0, pairing="shuffled"), 5, 7),
    "one_stage": (dict(components=4, channels=(), patches=((2, 2),), shared_stages=0), 4, 6),
}


@pytest.mark.parametrize("case", sorted(FUSED_CASES))
def test_fused_frozen_pass_matches_the_layers(case):
    """The fused tables of freeze() (tree-ordered slots, padding slots of value log 1, folded channel
    permutations, per-slot weights) give the layer-by-layer values, for one frame and for a batch."""
    fields, h, w = FUSED_CASES[case]
    for levels_n in (2, 3):
        cfg = ConvSPNConfig(init_noise=1.0, leaf_init="uniform", **fields)
        live = build_convspn(cfg, h, w, levels_n, C, seed=5, dtype=torch.float64)
        frozen = build_convspn(cfg, h, w, levels_n, C, seed=5, dtype=torch.float64).freeze()
        assert len(frozen.frozen_fused) == 4 + frozen.num_stages
        levels = torch.randint(0, levels_n, (5, h, w))
        want = live.joint_from_levels(levels, None, Semiring.SUM_PRODUCT)
        scripted = torch.jit.script(frozen)
        for net in (frozen, scripted):
            assert torch.allclose(net.joint_from_levels(levels, None, Semiring.SUM_PRODUCT), want, rtol=0, atol=1e-10)
            assert torch.allclose(net.joint_from_levels(levels[2:3], None, Semiring.SUM_PRODUCT), want[2:3], rtol=0, atol=1e-10)
        frozen.unfreeze()
        assert frozen.frozen_fused == [] and torch.allclose(frozen.joint_from_levels(levels, None, Semiring.SUM_PRODUCT), want)
