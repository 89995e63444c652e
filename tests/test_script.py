"""TorchScript and torch.export give the eager outputs."""

from __future__ import annotations

import io

import numpy as np
import torch

from spn_factory import all_assignments, random_spn
from spn_torch import compile_spn


def _spn():
    rng = np.random.default_rng(2)
    cats = [3, 2, 3, 2, 3]
    graph = random_spn(cats, rng, depth=3, sum_children=(2, 3), share=True, indicator_var=4, leaf_mixtures=False)
    return compile_spn(graph), torch.from_numpy(all_assignments(cats))


def test_scripted_equals_eager_and_survives_save_load() -> None:
    spn, xs = _spn()
    scripted = torch.jit.script(spn)
    buf = io.BytesIO()
    torch.jit.save(scripted, buf)
    buf.seek(0)
    loaded = torch.jit.load(buf)
    with torch.no_grad():
        eager = spn(xs)
        torch.testing.assert_close(loaded(xs), eager, rtol=0, atol=1e-6)
        torch.testing.assert_close(
            loaded.class_log_posterior(xs, 4, 3), spn.class_log_posterior(xs, 4, 3), rtol=0, atol=1e-6
        )
        part = xs.clone()
        part[:, 1] = -1
        a, va = loaded.mpe(part)
        b, vb = spn.mpe(part)
        torch.testing.assert_close(a, b)
        torch.testing.assert_close(va, vb, rtol=0, atol=1e-6)
        for c1, c2 in zip(loaded.mpe_counts(part), spn.mpe_counts(part)):
            torch.testing.assert_close(c1, c2)


class _Posterior(torch.nn.Module):
    def __init__(self, spn):
        super().__init__()
        self.spn = spn

    def forward(self, x):
        return self.spn.class_log_posterior(x, 4, 3)


class _MPE(torch.nn.Module):
    def __init__(self, spn):
        super().__init__()
        self.spn = spn

    def forward(self, x):
        return self.spn.mpe(x)


def test_torch_export_of_forward_posterior_and_mpe() -> None:
    spn, xs = _spn()
    with torch.no_grad():
        ep = torch.export.export(spn, (xs,))
        torch.testing.assert_close(ep.module()(xs), spn(xs), rtol=0, atol=1e-6)
        post = torch.export.export(_Posterior(spn), (xs,))
        torch.testing.assert_close(post.module()(xs), spn.class_log_posterior(xs, 4, 3), rtol=0, atol=1e-6)
        part = xs.clone()
        part[:, 0] = -1
        mpe = torch.export.export(_MPE(spn), (part,))
        got, _ = mpe.module()(part)
        torch.testing.assert_close(got, spn.mpe(part)[0])
