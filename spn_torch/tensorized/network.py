"""The tensorized (convolutional) SPN: dense pixel leaves, patch products, region sums, class root.

Rows are ``(batch, num_vars)`` with ``num_vars = height * width + 1``: the pixel levels in
row-major order, then the class (``class_var = height * width``). Negative or NaN entries (or
a ``missing`` mask) are unobserved and summed out, so every query of :class:`CompiledSPN`
works the same way: :meth:`forward` (log S), :meth:`log_max`, :meth:`class_log_joint`,
:meth:`class_log_posterior`, :meth:`mpe`, :meth:`sample`, and the leaf view used by the
pixel-sensitivity maps (:meth:`leaf_values`, :meth:`propagate`, ``categorical.var``).

Layout inside: leaves ``(batch, H, W, K)``; stage ``i`` multiplies patches of its input grid
and mixes the products with ``channels[i]`` sums per region; the last stage has one sum per
class per region, one product over the last grid gives ``log S_c(x)`` ``(batch, C)``, and the
root adds ``log P(c)`` and the class indicators. Upward passes take a
:class:`~spn_torch.semiring.Semiring` (``SUM_PRODUCT`` / ``MAX_PRODUCT``), as
:class:`CompiledSPN`'s do; eager callers passing anything else (an old ``use_max`` bool, a
bare int) get a ``ValueError``. MPE and sampling run the upward pass (max-product for MPE,
sum-product for sampling) and then :meth:`backtrack`, a top-down pass that follows one child
per active sum: the best one, or with ``sample=True`` a drawn one (exact, batched, no autograd,
so it also runs under ``torch.inference_mode``).
"""


from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

from spn_torch.layers.class_root import ClassRootLayer
from spn_torch.layers.dense_reduce import choose_last
from spn_torch.layers.patch_product import PatchProductLayer
from spn_torch.layers.pixel_leaf import PixelCategoricalLayer
from spn_torch.layers.region_sum import RegionSumLayer
from spn_torch.logspace import LOG_ZERO
from spn_torch.semiring import Semiring, require_semiring
from spn_torch.tensorized.fused import build_fused

LOOKUP_CONFIGS: int = 4096  # a frozen network tabulates its first stage up to this many patch configurations


class ConvStage(nn.Module):
    """One merge stage: a :class:`PatchProductLayer` followed by a :class:`RegionSumLayer`."""

    def __init__(self, product: PatchProductLayer, region_sum: RegionSumLayer) -> None:
        super().__init__()
        assert product.out_height == region_sum.height and product.out_width == region_sum.width, "stage grids disagree"
        assert product.channels == region_sum.in_channels, "stage channels disagree"
        self.product = product
        self.sum = region_sum


class LeafVariables(nn.Module):
    """The variable of each leaf in :meth:`TensorizedSPN.leaf_values` order (``var`` ``(num_leaves,)``)."""

    def __init__(self, var: Tensor) -> None:
        super().__init__()
        self.num_leaves: int = int(var.numel())
        self.register_buffer("var", var.long())


class TensorizedSPN(nn.Module):
    """A class-conditional SPN made of dense layers over an image (see the module docstring).

    Args:
        leaf: the per-pixel leaves ``(H, W, levels, K)``.
        stages: merge stages bottom up; the last one's sums are one per class.
        root: the class root.
        config: JSON-ready description (the structure config), kept in :attr:`config_json`.
    """

    frozen_params: List[Tensor]
    frozen_linear: List[Tensor]
    frozen_lookup: List[Tensor]
    frozen_fused: List[Tensor]
    fused_slots: List[int]
    fused_bags: List[int]

    def __init__(self, leaf: PixelCategoricalLayer, stages: List[ConvStage], root: ClassRootLayer, config: str = "{}") -> None:
        super().__init__()
        assert len(stages) >= 1, "a tensorized SPN needs at least one merge stage"
        assert stages[0].product.height == leaf.height and stages[0].product.width == leaf.width
        assert stages[0].product.channels == leaf.components, "the first stage must read the K leaf components"
        for lo, hi in zip(stages[:-1], stages[1:]):
            assert hi.product.height == lo.sum.height and hi.product.width == lo.sum.width, "stage grids must chain"
            assert hi.product.channels == lo.sum.out_channels, "stage channels must chain"
        last = stages[-1].sum
        assert last.out_channels == root.num_classes, "the last stage needs one sum per class"
        self.leaf = leaf
        self.stages = nn.ModuleList(stages)
        self.stages_top_down = nn.ModuleList(list(reversed(stages)))
        self.top = PatchProductLayer(last.height, last.width, root.num_classes, last.height, last.width)
        self.root = root
        self.height: int = leaf.height
        self.width: int = leaf.width
        self.num_pixels: int = leaf.height * leaf.width
        self.num_values: int = leaf.levels
        self.components: int = leaf.components
        self.num_classes: int = root.num_classes
        self.num_vars: int = self.num_pixels + 1
        self.class_var: int = self.num_pixels
        self.num_stages: int = len(stages)
        self.config_json: str = config
        pixel_var = torch.arange(self.num_pixels).repeat_interleave(self.components)
        self.categorical = LeafVariables(torch.cat([pixel_var, torch.full((self.num_classes,), self.class_var)]))
        self.gaussian = LeafVariables(torch.zeros(0, dtype=torch.long))
        self.log_zero: float = LOG_ZERO
        # classification by max-product class scores log max_h P(x, y, h) (networks trained by the
        # hard gradient methods) instead of log P(x, y); log P(x) and every other query stay exact
        self.max_classes: bool = False
        self.frozen: bool = False
        self.frozen_params: List[Tensor] = []
        self.frozen_linear: List[Tensor] = []  # [stage-0 patch table, its rows, linear weights of every stage]
        self.frozen_lookup: List[Tensor] = []  # [stage-0 sums of every patch configuration, rows, level weights]
        # the fused pass (spn_torch/tensorized/fused.py): [pixels, powers, offsets, bag offsets, table, weights of stage 1...]
        self.frozen_fused: List[Tensor] = []
        self.fused_slots: List[int] = []
        self.fused_bags: List[int] = []
        self.fused_patch: int = 0  # pixels per stage-0 patch

    # ------------------------------------------------------------------ parameters
    def log_params(self) -> List[Tensor]:
        """Normalized log-parameters: ``[leaf (H, W, levels, K), stage sums..., log prior (C,)]``.

        After :meth:`freeze` the stored copies are returned (no normalization per call).
        """
        if self.frozen:
            return self.frozen_params
        out = [self.leaf.log_probs()]
        for stage in self.stages:
            out.append(stage.sum.log_weights())
        out.append(self.root.log_prior())
        return out

    @torch.jit.unused
    def freeze(self) -> "TensorizedSPN":
        """Store the normalized parameters once, for inference (call :meth:`unfreeze` to train again),
        with the first stage's tables and, when its patches have at most LOOKUP_CONFIGS
        configurations, the fused single-pass tables (:mod:`spn_torch.tensorized.fused`)."""
        self.frozen = False
        with torch.no_grad():
            params = [p.detach().clone() for p in self.log_params()]
            table = self.leaf.patch_table(params[0], Semiring.SUM_PRODUCT, self.stages[0].product)
            linear = [table.reshape(-1, self.components).contiguous(), self.leaf.patch_rows(self.stages[0].product)]
            for i, stage in enumerate(self.stages):
                linear.append(stage.sum.linear_weights(params[i + 1]))
            lookup = self._lookup_table(table, params[1])
            fused = build_fused(self, lookup, params) if len(lookup) > 0 else None
        self.frozen_params = params
        self.frozen_linear = linear
        self.frozen_lookup = lookup
        if fused is not None:
            self.frozen_fused = [fused.pixels, fused.powers, fused.offsets, fused.bag_offsets, fused.table] + fused.weights
            self.fused_slots = fused.slots
            self.fused_bags = fused.bags
            self.fused_patch = int(fused.powers.shape[0])
        self.frozen = True
        return self

    @torch.jit.unused
    def _lookup_table(self, table: Tensor, log_weights: Tensor) -> List[Tensor]:
        """``[values (patches * configs, K_out), first row of each patch (patches,), level weights
        (patch_h * patch_w,)]``: the first stage's sums for every configuration of a patch's pixel
        levels, when there are at most LOOKUP_CONFIGS of them (else ``[]``)."""
        product = self.stages[0].product
        size = product.patch_h * product.patch_w
        configs = self.num_values ** size
        if configs > LOOKUP_CONFIGS:
            return []
        powers = self.num_values ** torch.arange(size)
        digits = (torch.arange(configs).unsqueeze(1) // powers) % self.num_values  # (configs, P)
        n = table.shape[0]
        # table: (patches, P, levels + 1, K); products of every configuration: (configs, patches, K)
        gathered = table[:, torch.arange(size).unsqueeze(0).expand(configs, -1), digits]  # (patches, configs, P, K)
        prods = gathered.sum(2).permute(1, 0, 2).reshape(configs, product.out_height, product.out_width, self.components)
        sums = self.stages[0].sum(prods, Semiring.SUM_PRODUCT, log_weights)  # (configs, h, w, K_out)
        values = sums.reshape(configs, n, -1).permute(1, 0, 2).reshape(n * configs, -1).contiguous()
        return [values, torch.arange(n) * configs, powers]

    @torch.jit.unused
    def unfreeze(self) -> "TensorizedSPN":
        self.frozen = False
        self.frozen_params = []
        self.frozen_linear = []
        self.frozen_lookup = []
        self.frozen_fused = []
        self.fused_slots = []
        self.fused_bags = []
        self.fused_patch = 0
        return self

    # ------------------------------------------------------------------ rows
    def default_missing(self, x: Tensor) -> Tensor:
        """Missing-value mask implied by ``x``: negative values and NaN are unobserved."""
        if x.is_floating_point():
            return (x < 0) | torch.isnan(x)
        return x < 0

    def split_rows(self, x: Tensor, missing: Optional[Tensor]) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(levels (B, H, W) int64, pixel_missing (B, H, W), labels (B,) int64, label_missing (B,))``.

        Raises (``torch._assert``) on a wrong row width or a value outside the levels/classes.
        """
        torch._assert(x.dim() == 2 and x.shape[1] == self.num_vars, "tensorized SPN input must be (batch, H * W + 1)")
        if missing is None:
            missing = self.default_missing(x)
        xl = torch.where(missing, torch.zeros_like(x), x).long()
        batch = x.shape[0]
        levels = xl[:, : self.num_pixels]
        torch._assert(bool((levels < self.num_values).all()) and bool((levels >= 0).all()),
                      "a pixel value is outside 0 .. num_values - 1")
        labels = xl[:, self.class_var]
        torch._assert(bool((labels < self.num_classes).all()) and bool((labels >= 0).all()),
                      "a class value is outside 0 .. num_classes - 1")
        shape = (batch, self.height, self.width)
        return levels.reshape(shape), missing[:, : self.num_pixels].reshape(shape), labels, missing[:, self.class_var]

    def class_leaves(self, labels: Tensor, label_missing: Tensor, dtype: torch.dtype) -> Tensor:
        """Indicator leaves ``(batch, C)``: 0 for the observed class (every class when missing), log 0 else."""
        hit = (torch.arange(self.num_classes, device=labels.device).unsqueeze(0) == labels.unsqueeze(1)) | label_missing.unsqueeze(1)
        zero = torch.zeros(1, dtype=dtype, device=labels.device)
        return torch.where(hit, zero, torch.full_like(zero, self.log_zero))

    # ------------------------------------------------------------------ semiring checks
    @torch.jit.unused
    def _check_semiring(self, semiring: Semiring, where: str) -> None:
        """Eager callers: ``ValueError`` unless ``semiring`` is a :class:`Semiring` (scripted
        methods refuse other types themselves)."""
        require_semiring(semiring, f"TensorizedSPN.{where}")

    @torch.jit.unused
    def _check_sample(self, sample: bool) -> None:
        """Eager callers: ``ValueError`` unless ``sample`` is a bool (a semiring is no top-down choice)."""
        if not isinstance(sample, bool):
            raise ValueError(f"TensorizedSPN.backtrack: sample must be a bool (False: MPE, True: sampling), got {sample!r}")

    # ------------------------------------------------------------------ upward pass
    def class_values(self, levels: Tensor, missing: Optional[Tensor], semiring: Semiring,
                     params: List[Tensor]) -> Tuple[Tensor, List[Tensor]]:
        """``log S_c(x)`` ``(batch, C)`` in ``semiring`` from pixels ``(batch, H, W)``, and each
        stage's sum input (its products ``(batch, h, w, channels)``) plus the top product's input.
        The leaves and the first product run fused (:meth:`PixelCategoricalLayer.patch_values`)."""
        if not torch.jit.is_scripting():
            self._check_semiring(semiring, "class_values")
        fast = self.frozen and semiring == Semiring.SUM_PRODUCT
        table: Optional[Tensor] = self.frozen_linear[0] if fast else None
        rows: Optional[Tensor] = self.frozen_linear[1] if fast else None
        first = self.leaf.patch_values(levels, missing, semiring, params[0], self.stages[0].product, table, rows)
        return self._above(first, semiring, params)

    def class_values_from_leaves(self, leaves: Tensor, semiring: Semiring, params: List[Tensor]) -> Tuple[Tensor, List[Tensor]]:
        """:meth:`class_values` from leaf log-values ``(batch, H, W, K)`` (any values, e.g. perturbed ones)."""
        if not torch.jit.is_scripting():
            self._check_semiring(semiring, "class_values_from_leaves")
        return self._above(self.stages[0].product(leaves), semiring, params)

    def _above(self, first: Tensor, semiring: Semiring, params: List[Tensor]) -> Tuple[Tensor, List[Tensor]]:
        """The stages from the first stage's products ``first`` up."""
        inputs: List[Tensor] = []
        x = first
        fast = self.frozen and semiring == Semiring.SUM_PRODUCT
        for i, stage in enumerate(self.stages):
            p = x if i == 0 else stage.product(x)
            inputs.append(p)
            weights: Optional[Tensor] = self.frozen_linear[i + 2] if fast else None
            x = stage.sum(p, semiring, params[i + 1], weights)
        inputs.append(x)
        return self.top(x).reshape(x.shape[0], self.num_classes), inputs

    def _fused_class_values(self, levels: Tensor) -> Tensor:
        """``log S_c(x)`` ``(batch, C)`` of fully observed pixels ``(batch, H, W)`` through the fused
        tables of :meth:`freeze` (:mod:`spn_torch.tensorized.fused`): the configuration code of
        every stage-0 slot, one ``embedding_bag`` that reads the slots' rows and adds those of each
        product above, then per stage a max shift, one (batched) matmul with the linear weights
        and the log, values slot-major ``(slots, batch, K)`` (the layout ``bmm`` reads)."""
        f = self.frozen_fused
        batch = levels.shape[0]
        if batch == 1:
            return self._fused_single(levels)
        # gather with an expanded index: along dim 1 of a batch a third faster than index_select (1.9 ms
        # of 5.5 for 256 frames, CPU time at load 9)
        codes = torch.gather(levels.reshape(batch, self.num_pixels), 1, f[0].expand(batch, -1)).view(batch, -1, self.fused_patch)
        rows = torch.matmul(codes, f[1]).add_(f[2]).view(-1)  # (batch * slots_0,)
        bags = torch.arange(batch * self.fused_slots[1], device=rows.device) * self.fused_bags[0]
        x = torch.embedding_bag(f[4], rows, bags, False, 0)[0]  # mode 0: sum
        x = x.view(batch, self.fused_slots[1], -1).transpose(0, 1)  # slot-major (slots, batch, K)
        for i in range(1, self.num_stages):
            w = f[4 + i]
            m = x.amax(dim=2, keepdim=True)
            e = x.sub_(m).exp_()  # in place: x is this pass's own buffer (fewer large allocations in a batch)
            y = torch.matmul(e, w) if w.dim() == 2 else torch.bmm(e, w)  # >= 1e-30: finite log
            x = y.log_().add_(m)
            if self.fused_bags[i] > 1:  # the product above (one child: nothing to multiply)
                x = x.view(self.fused_slots[i + 1], self.fused_bags[i], batch, -1).sum(1)
        return x.view(batch, self.num_classes)

    def _fused_single(self, levels: Tensor) -> Tensor:
        """:meth:`_fused_class_values` of one frame ``(1, H, W)`` -> ``(1, C)``: the same tables and
        operations on values ``(slots, K)`` for a shared stage (``mm``) and ``(slots, 1, K)`` for a
        per-slot one (``bmm``), each product's ``view`` giving the shape the stage above reads (a
        flat gather and one ``addmv`` for the table rows: the fewest and cheapest kernels for one
        frame; ``matmul`` on 3-D values reshapes and dispatches twice)."""
        f = self.frozen_fused
        codes = levels.reshape(-1).index_select(0, f[0]).view(-1, self.fused_patch)
        rows = torch.addmv(f[2], codes, f[1])  # (slots_0,): the table row of every stage-0 slot
        x = torch.embedding_bag(f[4], rows, f[3], False, 0)[0]  # (slots_1, K), mode 0: sum
        for i in range(1, self.num_stages):
            w = f[4 + i]
            if w.dim() != x.dim():  # only where no product above shaped the values (stage 1, unit bags)
                x = x.unsqueeze(1) if w.dim() == 3 else x.squeeze(1)
            m = x.amax(dim=-1, keepdim=True)
            e = x.sub_(m).exp_()
            y = torch.mm(e, w) if w.dim() == 2 else torch.bmm(e, w)
            x = y.log_().add_(m)
            if self.fused_bags[i] > 1:
                if i + 1 < self.num_stages and f[5 + i].dim() == 3:  # a per-slot stage above: (slots, 1, K)
                    x = x.view(self.fused_slots[i + 1], self.fused_bags[i], 1, -1).sum(1)
                else:
                    x = x.view(self.fused_slots[i + 1], self.fused_bags[i], -1).sum(1)
        return x.view(1, self.num_classes)  # (1, C) (a view of (1, 1, C) after a last per-slot stage)

    def joint_from_levels(self, levels: Tensor, missing: Optional[Tensor], semiring: Semiring) -> Tensor:
        """log P(x, y = c) ``(batch, C)`` from pixel levels ``(batch, H, W)`` (``missing`` summed out,
        or maxed out in ``Semiring.MAX_PRODUCT``, which gives log max_h P(x, y = c, h); None: all
        observed): the training entry point, without building rows. A frozen network answers
        fully observed sum-product queries through its fused tables when it has them
        (:meth:`_fused_class_values`)."""
        if not torch.jit.is_scripting():
            self._check_semiring(semiring, "joint_from_levels")
        params = self.log_params()
        if self.frozen and semiring == Semiring.SUM_PRODUCT and missing is None and len(self.frozen_fused) > 0:
            return self._fused_class_values(levels) + params[-1]
        cv, _ = self.class_values(levels, missing, semiring, params)
        return cv + params[-1]

    def class_scores_from_levels(self, levels: Tensor, missing: Optional[Tensor]) -> Tensor:
        """The class scores ``(batch, C)`` the network classifies with: log P(x, y) or, with
        :attr:`max_classes`, the max-product value log max_h P(x, y, h)."""
        return self.joint_from_levels(levels, missing, Semiring.MAX_PRODUCT if self.max_classes else Semiring.SUM_PRODUCT)

    def _root(self, x: Tensor, missing: Optional[Tensor], semiring: Semiring) -> Tensor:
        levels, pmiss, labels, lmiss = self.split_rows(x, missing)
        params = self.log_params()
        cv, _ = self.class_values(levels, pmiss, semiring, params)
        return self.root(cv, self.class_leaves(labels, lmiss, cv.dtype), semiring, params[-1])

    # ------------------------------------------------------------------ queries
    def forward(self, x: Tensor, missing: Optional[Tensor] = None) -> Tensor:
        """log S(x), ``(batch, num_vars) -> (batch,)``; missing variables are summed out."""
        return self._root(x, missing, Semiring.SUM_PRODUCT)

    @torch.jit.export
    def log_max(self, x: Tensor, missing: Optional[Tensor] = None) -> Tensor:
        """log of the max-product value ``(batch,)``: the MPE probability of the missing variables."""
        return self._root(x, missing, Semiring.MAX_PRODUCT)

    @torch.jit.export
    def class_log_joint(self, x: Tensor, class_var: int, num_classes: int, missing: Optional[Tensor] = None) -> Tensor:
        """log S(x, Y = y) for every class, ``(batch, num_vars) -> (batch, num_classes)`` (class column
        ignored); with :attr:`max_classes` the max-product class scores instead."""
        torch._assert(class_var == self.class_var and num_classes == self.num_classes,
                      "class_var/num_classes do not match the network")
        levels, pmiss, _, _ = self.split_rows(self._without_class(x), self._without_class_mask(x, missing))
        return self.class_scores_from_levels(levels, pmiss)

    @torch.jit.export
    def class_log_posterior(self, x: Tensor, class_var: int, num_classes: int, missing: Optional[Tensor] = None) -> Tensor:
        """log P(Y = y | x) ``(batch, num_classes)``."""
        return torch.log_softmax(self.class_log_joint(x, class_var, num_classes, missing), dim=1)

    def _without_class(self, x: Tensor) -> Tensor:
        out = x.clone()
        out[:, self.class_var] = 0
        return out

    def _without_class_mask(self, x: Tensor, missing: Optional[Tensor]) -> Tensor:
        m = self.default_missing(x) if missing is None else missing.clone()
        m[:, self.class_var] = True
        return m

    # ------------------------------------------------------------------ top-down
    @torch.jit.export
    def backtrack(self, x: Tensor, missing: Optional[Tensor], sample: bool) -> Tuple[Tensor, Tensor, List[Tensor], Tensor]:
        """Induced trees of a batch: ``sample=False`` follows the best child over max-product values
        (MPE), ``sample=True`` draws one over sum-product values (exact sampling).

        Returns:
            ``classes`` ``(batch,)`` the root's child; ``components`` ``(batch, H, W)`` the active
            leaf of every pixel; per stage (bottom up) two tensors ``(batch, h, w)``: the active
            sum of each region and the product it follows (flattened list ``[sum0, child0, sum1,
            ...]``); and the upward root value ``(batch,)`` (in the upward pass's semiring).
        """
        if not torch.jit.is_scripting():
            self._check_sample(sample)
        if missing is None:
            missing = self.default_missing(x)
        levels, pmiss, labels, lmiss = self.split_rows(x, missing)
        up = Semiring.SUM_PRODUCT if sample else Semiring.MAX_PRODUCT
        params = self.log_params()
        cv, inputs = self.class_values(levels, pmiss, up, params)
        cl = self.class_leaves(labels, lmiss, cv.dtype)
        root = self.root(cv, cl, up, params[-1])
        classes = self.root.backtrack(cv, cl, sample, params[-1])
        batch = x.shape[0]
        chosen = self.top.backtrack(classes.view(batch, 1, 1))
        picks: List[Tensor] = []
        j = self.num_stages - 1
        for stage in self.stages_top_down:
            child = stage.sum.backtrack(inputs[j], chosen, sample, params[j + 1])
            picks.insert(0, child)
            picks.insert(0, chosen)
            chosen = stage.product.backtrack(child)
            j -= 1
        return classes, chosen, picks, root

    def _fill(self, x: Tensor, missing: Tensor, classes: Tensor, components: Tensor, sample: bool) -> Tensor:
        """Rows ``(batch, num_vars)`` float: observed entries kept, missing ones from the active leaves
        (their most probable level, or with ``sample`` a drawn one)."""
        lp = self.log_params()[0]  # (H, W, L, K)
        batch = x.shape[0]
        idx = components.view(batch, self.height, self.width, 1, 1).expand(-1, -1, -1, self.num_values, 1)
        chosen = lp.unsqueeze(0).expand(batch, -1, -1, -1, -1).gather(4, idx).squeeze(4)  # (B, H, W, L)
        values = choose_last(chosen, sample).reshape(batch, self.num_pixels)
        filled = torch.cat([values, classes.unsqueeze(1)], 1).to(lp.dtype)
        xf = torch.where(missing, torch.zeros_like(x), x).to(lp.dtype)
        return torch.where(missing, filled, xf)

    @torch.jit.export
    def mpe(self, x: Tensor, missing: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """Most probable completion: ``(rows (batch, num_vars) float, log max-product value (batch,))``."""
        if missing is None:
            missing = self.default_missing(x)
        classes, comps, _, root = self.backtrack(x, missing, False)
        return self._fill(x, missing, classes, comps, False), root

    @torch.jit.export
    def sample(self, x: Tensor, missing: Optional[Tensor] = None) -> Tensor:
        """Exact draws of the missing variables from P(missing | observed): ``(batch, num_vars)`` float.

        Every sum picks a child with probability ``w_j S_j(evidence)`` (sum-product values
        from below) and every active leaf of a missing pixel draws its level.
        """
        if missing is None:
            missing = self.default_missing(x)
        classes, comps, _, _ = self.backtrack(x, missing, True)
        return self._fill(x, missing, classes, comps, True)

    @torch.jit.export
    def mpe_counts(self, x: Tensor, missing: Optional[Tensor] = None, weight: Optional[Tensor] = None) -> List[Tensor]:
        """Hard-EM statistics of the MPE trees of a batch, in :meth:`log_params` order.

        Leaf counts ``(H, W, levels, K)`` (observed pixels only), edge counts of every stage
        (the shape of its weights), class counts ``(C,)``; ``weight`` ``(batch,)`` weighs the rows
        (default 1).
        """
        if missing is None:
            missing = self.default_missing(x)
        classes, comps, picks, root = self.backtrack(x, missing, False)
        levels, pmiss, _, _ = self.split_rows(x, missing)
        batch = x.shape[0]
        w = torch.ones(batch, dtype=root.dtype, device=x.device) if weight is None else weight.to(root.dtype)
        pos = torch.arange(self.num_pixels, device=x.device).view(1, self.height, self.width)
        cell = (pos * self.num_values + levels) * self.components + comps
        leaf_w = torch.where(pmiss, torch.zeros_like(levels, dtype=w.dtype), w.view(batch, 1, 1).expand(-1, self.height, self.width))
        size = self.num_pixels * self.num_values * self.components
        leaf = torch.zeros(size, dtype=w.dtype, device=x.device).index_add_(0, cell.reshape(-1), leaf_w.reshape(-1))
        out = [leaf.view(self.height, self.width, self.num_values, self.components)]
        i = 0
        for stage in self.stages:
            out.append(stage.sum.edge_counts(picks[2 * i], picks[2 * i + 1], w))
            i += 1
        out.append(torch.zeros(self.num_classes, dtype=w.dtype, device=x.device).index_add_(0, classes, w))
        return out

    # ------------------------------------------------------------------ leaf view
    @torch.jit.export
    def leaf_values(self, x: Tensor, missing: Optional[Tensor] = None, semiring: Semiring = Semiring.SUM_PRODUCT) -> Tensor:
        """``(batch, H * W * K + C)`` log-values of all leaves in ``semiring`` (a missing pixel's
        leaf gives 0, or its largest log-probability in max-product): pixel leaves (pixel-major),
        then the class indicators; ``categorical.var`` names each one's variable."""
        if not torch.jit.is_scripting():
            self._check_semiring(semiring, "leaf_values")
        levels, pmiss, labels, lmiss = self.split_rows(x, missing)
        leaves = self.leaf(levels, pmiss, semiring, self.log_params()[0])
        return torch.cat([leaves.reshape(x.shape[0], -1), self.class_leaves(labels, lmiss, leaves.dtype)], 1)

    @torch.jit.export
    def propagate(self, leaves: Tensor, semiring: Semiring = Semiring.SUM_PRODUCT) -> Tensor:
        """The root ``(batch, 1)`` in ``semiring`` (last column, as in :class:`CompiledSPN`) from
        :meth:`leaf_values`; differentiable in ``leaves``."""
        if not torch.jit.is_scripting():
            self._check_semiring(semiring, "propagate")
        params = self.log_params()
        batch = leaves.shape[0]
        n = self.num_pixels * self.components
        pix = leaves[:, :n].reshape(batch, self.height, self.width, self.components)
        cv, _ = self.class_values_from_leaves(pix, semiring, params)
        return self.root(cv, leaves[:, n:], semiring, params[-1]).unsqueeze(1)

    # ------------------------------------------------------------------ sizes
    @torch.jit.unused
    def size_stats(self) -> dict:
        """Nodes, edges, sum weights and leaf-table entries of the network."""
        leaf_entries = self.num_pixels * self.num_values * self.components
        sums = prods = edges = weights = 0
        for stage in self.stages:
            p, s = stage.product, stage.sum
            real = p.height * p.width  # real child regions
            prods += p.out_height * p.out_width * p.channels
            edges += real * p.channels
            regions = s.height * s.width
            sums += regions * s.out_channels
            edges += regions * s.out_channels * s.in_channels
            weights += int(s.logits.numel())
        top_regions = self.top.height * self.top.width
        prods += self.num_classes
        edges += top_regions * self.num_classes + 2 * self.num_classes
        return {
            "sum_nodes": sums + 1, "product_nodes": prods, "leaves": self.num_pixels * self.components + self.num_classes,
            "edges": edges, "sum_weights": weights + self.num_classes, "leaf_entries": leaf_entries,
            "parameters": weights + self.num_classes + leaf_entries, "stages": self.num_stages,
        }
