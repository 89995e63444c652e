"""Soft gradient methods "g" and "d": autograd through the log-space network, update in w-space.

Generative ("g"): objective sum_b log S(x_b, y_b) - log Z; discriminative ("d"): sum_b log P(y_b | x_b)
= log S(x_b, y_b) - log S(x_b), one pass each (``d`` uses
:meth:`CompiledSPN.class_log_posterior`, which expands the batch over the classes). Autograd gives d obj / d log w;
the paper's update is in w-space, so the "sgd" step uses d obj / d w = (d obj / d log w) / w.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, List, Optional, Tuple, Union

import torch
from torch import Tensor

from spn_torch.learning.config import WeightLearningConfig
from spn_torch.learning.evaluate import labels_of
from spn_torch.learning.weights import all_weights, gradient_step, layer_weights, write_weights
from spn_torch.logspace import LOG_ZERO
from spn_torch.network import CompiledSPN

if TYPE_CHECKING:
    from spn_torch.learning.model import FullModel, ReducedModel

MIN_LOG_STD: float = -9.0  # Gaussian std floor exp(-9) ~ 1.2e-4


def soft_objective(spn: CompiledSPN, x: Tensor, class_var: int, num_classes: int, discriminative: bool) -> Tensor:
    """Per-row objective ``(batch,)``: log P(x, y) (generative) or log P(y | x) (discriminative).

    The generative objective is log S(x, y) - log Z with Z = S(all missing), computed in the
    same pass (one extra row). At normalized weights Z = 1, so it equals the paper's log S(x, y);
    its gradient differs from d log S / d w by a constant per sum node, which makes the
    maximum-likelihood weights a fixed point of the renormalized update and keeps the weights
    from growing without bound when ``renormalize`` is False.
    """
    if not discriminative:
        labels_of(x, class_var, num_classes)
        rows = torch.cat([x, torch.full((1, x.shape[1]), -1, dtype=x.dtype, device=x.device)])
        out = spn(rows)
        return out[:-1] - out[-1]
    y = labels_of(x, class_var, num_classes)
    return spn.class_log_posterior(x, class_var, num_classes).gather(1, y.unsqueeze(1)).squeeze(1)


def sum_weight_gradients(
    spn: CompiledSPN, x: Tensor, class_var: int, num_classes: int, discriminative: bool
) -> Tuple[float, List[Tensor]]:
    """Batch objective (summed over rows) and its w-space gradient per sum layer.

    Returns:
        the objective value and, per sum layer, ``(num_nodes, max_children)`` d obj / d w_nj
        (0 at padding).
    """
    layers = spn.sum_layers()
    with torch.enable_grad():
        obj = soft_objective(spn, x, class_var, num_classes, discriminative).sum()
        grads = torch.autograd.grad(obj, [m.log_weights for m in layers])
    out = []
    for layer, g in zip(layers, grads):
        w = layer_weights(layer)
        out.append(torch.where(layer.mask, g / w.clamp(min=torch.finfo(w.dtype).tiny), torch.zeros_like(g)))
    return float(obj.detach()), out


class SoftLearner:
    """One soft-gradient update per mini-batch (sum weights, optionally leaves).

    With ``config.learn_leaves`` the categorical tables (entries above log 0 of leaves with at
    least two such entries, so indicators stay fixed) take a gradient step on their softmax
    logits (the log-probabilities; "sgd") and are renormalized;
    Gaussian means and log standard deviations take a plain gradient step. ``close()`` restores
    the leaves' ``requires_grad`` flags.
    """

    def __init__(self, model: Union["FullModel", "ReducedModel"], config: WeightLearningConfig) -> None:
        self.model, self.cfg = model, config
        self.spn = spn = model.net
        self.disc = config.discriminative
        self.layers = spn.sum_layers()
        self.leaves: List[torch.nn.Parameter] = []
        self._flags: List[bool] = []
        cat = spn.categorical.log_probs
        self.cat_mask: Optional[Tensor] = None
        if config.learn_leaves:
            assert model.net is getattr(model, "spn", None), "learn_leaves needs the full network"
            live = cat.detach() > 0.5 * LOG_ZERO
            self.cat_mask = live & (live.sum(1, keepdim=True) >= 2)
            self.cat_fixed = cat.detach().clone()
            for p in (cat, spn.gaussian.mean, spn.gaussian.log_std):
                if p.numel() > 0:
                    self._flags.append(p.requires_grad)
                    p.requires_grad_(True)
                    self.leaves.append(p)
        self.opt: Optional[torch.optim.Optimizer] = None
        if config.optimizer == "adam":
            self.opt = torch.optim.Adam([m.log_weights for m in self.layers] + self.leaves, lr=config.lr)

    def end_epoch(self) -> None:
        """Nothing happens between epochs."""

    def close(self) -> None:
        """Restore the leaf parameters' ``requires_grad`` flags."""
        for p, flag in zip(self.leaves, self._flags):
            p.requires_grad_(flag)

    def step(self, x: Any) -> float:
        """Update on a batch of the model's data; returns the batch objective before the update."""
        cfg = self.cfg
        params = [m.log_weights for m in self.layers] + self.leaves
        with torch.enable_grad():
            obj = self.model.objective(x, self.disc).sum()
            loss = -obj
            if cfg.l2 > 0 and self.opt is not None:
                loss = loss + cfg.l2 * sum(torch.exp(m.masked_log_weights()).pow(2).sum() for m in self.layers)
            grads = list(torch.autograd.grad(loss, params))
        cat = self.spn.categorical.log_probs
        for i, p in enumerate(params):
            if p is cat:
                grads[i] = self._logit_grad(grads[i])
        if self.opt is not None:
            for p, g in zip(params, grads):
                p.grad = g
            self.opt.step()
            self.opt.zero_grad(set_to_none=True)
            write_weights(self.spn, all_weights(self.spn), cfg.min_weight, cfg.renormalize)
        else:
            nw = len(self.layers)
            grads_w = [
                torch.where(m.mask, -g / layer_weights(m), torch.zeros_like(g)) for m, g in zip(self.layers, grads[:nw])
            ]
            gradient_step(self.spn, grads_w, cfg.lr, cfg.l2, cfg.min_weight, cfg.renormalize)
            self._leaf_sgd([-g for g in grads[nw:]])
        self._fix_leaves()
        return float(obj.detach())

    @torch.no_grad()
    def _leaf_sgd(self, ascent: List[Tensor]) -> None:
        lr = self.cfg.lr
        for p, g in zip(self.leaves, ascent):
            p.add_(lr * g)

    @torch.no_grad()
    def _logit_grad(self, g: Tensor) -> Tensor:
        """Gradient of a categorical table as softmax logits: m * (g - p * sum_v m g) per leaf.

        The raw gradient of the log-probabilities is positive for every observed value (leaves
        of missing variables give 1 whatever their table), so without this projection a step
        followed by renormalization would hardly move the table.
        """
        m = self.cat_mask
        g = torch.where(m, g, torch.zeros_like(g))
        prob = torch.where(m, torch.exp(self.spn.categorical.log_probs), torch.zeros_like(g))
        return g - prob * g.sum(dim=1, keepdim=True)

    @torch.no_grad()
    def _fix_leaves(self) -> None:
        """Renormalize learnable categorical rows, keep the rest of the table, floor the Gaussian std."""
        if not self.leaves:
            return
        cat = self.spn.categorical.log_probs
        if self.cat_mask is not None and cat.numel() > 0:
            m = self.cat_mask
            lp = torch.where(m, cat.clamp(min=float(torch.log(torch.tensor(self.cfg.min_weight)))), torch.full_like(cat, float("-inf")))
            lp = lp - torch.logsumexp(lp, dim=1, keepdim=True).nan_to_num(neginf=0.0)
            cat.copy_(torch.where(m, lp, self.cat_fixed))
        if self.spn.gaussian.log_std.numel() > 0:
            self.spn.gaussian.log_std.clamp_(min=MIN_LOG_STD)
