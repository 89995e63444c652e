"""The lane-following policy: preprocessing + classifier, exported as TorchScript (and arrays).

A policy maps uint8 frames ``(batch, 45, 80, 3)`` BGR to action probabilities ``(batch, 3)``
(P(UP), P(LEFT), P(RIGHT)). The exported ``policy.pt`` needs only ``torch`` to load: it carries
its preprocessing and its metadata (JSON in the attribute ``metadata`` and in the archive's
extra file ``metadata.json``). For SPN policies ``policy.npz`` holds the same network as plain
arrays for the numpy runtime in ``deploy/`` (node-graph networks: ``spn_torch.export``;
tensorized ones: ``spn_torch.tensorized.export``), with the calibration ``temperature`` and,
when the policy has one, the evidence temperature map (``temperature_map``: log T(x) = log_t0 +
slope * (max_y log S(x, y) - ref), clipped; docs/pipeline.md "Calibration").
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Dict, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from deploy import spec
from deploy.spec import NUM_PIXELS
from deploy.spec import SCHEMA as POLICY_SCHEMA
from spn_torch.export import spn_arrays
from spn_torch.lane.frame_stats import FrameAppearance
from spn_torch.lane.preprocess import Preprocess
from spn_torch.semiring import Semiring
from spn_torch.tensorized.export import tensorized_arrays
from spn_torch.tensorized.network import TensorizedSPN

ACTIONS = list(spec.ACTIONS)  # JSON lists in the metadata
INPUT_SHAPE = list(spec.INPUT_SHAPE)


def policy_metadata(preprocess: Preprocess, model: str, train_config: Dict[str, Any] | None = None, **extra: Any) -> Dict[str, Any]:
    """The metadata every exported policy carries (see docs/pipeline.md)."""
    meta: Dict[str, Any] = {
        "schema": POLICY_SCHEMA,
        "actions": ACTIONS,
        "input_shape": INPUT_SHAPE,
        "input_dtype": spec.INPUT_DTYPE,
        "channel_order": spec.CHANNEL_ORDER,
        "preprocess": preprocess.method,
        "num_levels": int(preprocess.num_levels),
        "legacy_gray": bool(preprocess.legacy_gray),
        "model": model,
        "train_config": train_config or {},
    }
    meta.update(extra)
    return meta


def _check_frames(frames: Tensor) -> None:
    if frames.dtype != torch.uint8:
        raise ValueError("policy input must be a uint8 tensor (batch, 45, 80, 3) in BGR order")
    if frames.dim() != 4 or frames.shape[1] != 45 or frames.shape[2] != 80 or frames.shape[3] != 3:
        raise ValueError("policy input must have shape (batch, 45, 80, 3) in BGR order")


class SPNPolicy(nn.Module):
    """P(action | frame) from a joint SPN over 3,600 pixel levels and the class (last variable).

    Args:
        preprocess: the frame -> levels module used in training.
        spn: a network over ``3601`` variables, the class being variable 3600: a
            :class:`~spn_torch.network.CompiledSPN` or a
            :class:`~spn_torch.tensorized.TensorizedSPN` (anything with their query methods).
        metadata: JSON-ready dict (see :func:`policy_metadata`).
        temperature: the calibration temperature T: probabilities are
            ``softmax(log S(x, y) / T)`` (1: the SPN's own posterior). ``log_evidence`` is not
            affected.
        appearance: a density over the raw frame's appearance
            (:class:`~spn_torch.lane.frame_stats.FrameAppearance`), a factor of the frame model
            beside the pixel network: ``log_evidence`` is ``log P(pixels) + log p(appearance)``.
            It does not depend on the action, so the class probabilities do not see it. None:
            no appearance model (``log_evidence`` is the pixel network's alone).

    The temperature may depend on the frame (:meth:`set_temperature_map`): ``log T(x) =
    log_t0 + slope * (f(x) - ref)`` clipped to ``[log_t_lo, log_t_hi]``, ``f(x) = max_y s(x, y)``
    the top class score (log P(pixels) + log max_y P(y | x) for a sum-product network, within
    log 3 of log P(pixels); the max-product score where the network classifies by it); with
    ``slope`` 0 (the default) every frame gets ``temperature``. ``forward_masked`` always uses
    ``temperature`` (summing out pixels raises the scores, which is not familiarity).
    """

    def __init__(self, preprocess: Preprocess, spn: nn.Module, metadata: Dict[str, Any], temperature: float = 1.0,
                 appearance: FrameAppearance | None = None) -> None:
        super().__init__()
        assert spn.num_vars == NUM_PIXELS + 1, f"SPN has {spn.num_vars} variables, expected {NUM_PIXELS + 1}"
        _check_temperature(temperature)
        self.preprocess = preprocess
        self.spn = spn
        self.class_var: int = NUM_PIXELS
        self.num_classes: int = len(ACTIONS)
        self.temperature: float = float(temperature)
        self.t_log0: float = math.log(self.temperature)
        self.t_slope: float = 0.0
        self.t_ref: float = 0.0
        self.t_lo: float = -1e30
        self.t_hi: float = 1e30
        self.t_neg_slope: float = 0.0  # -slope and -(log_t0 - slope * ref): -log T = t_neg_c + t_neg_slope * top score
        self.register_buffer("t_neg_c", torch.zeros(()))  # a float32 tensor: one fused add per frame, no cast
        self.metadata: str = json.dumps(metadata)
        self.appearance = appearance if appearance is not None else FrameAppearance()

    def _rows(self, frames: Tensor) -> Tensor:
        levels = self.preprocess.discretize(frames)  # every caller has run _check_frames
        return torch.cat([levels, torch.zeros(levels.shape[0], 1, dtype=levels.dtype)], 1)

    def _joint(self, frames: Tensor) -> Tensor:
        """log S(frame, y) ``(batch, 3)``."""
        return self.spn.class_log_joint(self._rows(frames), self.class_var, self.num_classes)

    def _scores(self, frames: Tensor) -> Tuple[Tensor, Tensor]:
        """``(class scores (batch, 3), log P(frame) (batch,))``; for an SPN the scores are the joint."""
        joint = self._joint(frames)
        return joint, torch.logsumexp(joint, dim=1)

    def _with_appearance(self, log_pixels: Tensor, frames: Tensor) -> Tensor:
        """log P(pixels) ``(batch,)`` plus the appearance log-density, summed in float64, in the dtype of ``log_pixels``."""
        if not self.appearance.enabled:
            return log_pixels
        return (log_pixels.to(torch.float64) + self.appearance(frames)).to(log_pixels.dtype)

    def set_temperature_map(self, log_t0: float, slope: float, ref: float, log_t_lo: float, log_t_hi: float) -> None:
        """Make the temperature a function of the frame's top class score (see the class docstring);
        ``temperature`` stays the one used by ``forward_masked``."""
        values = (log_t0, slope, ref, log_t_lo, log_t_hi)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values) or not log_t_lo <= log_t_hi:
            raise ValueError(f"temperature map fields must be finite with log_t_lo <= log_t_hi, got {values}")
        self.t_log0, self.t_slope, self.t_ref = float(log_t0), float(slope), float(ref)
        self.t_lo, self.t_hi = float(log_t_lo), float(log_t_hi)
        self.t_neg_slope = -self.t_slope
        tensors = list(self.spn.parameters()) + list(self.spn.buffers())
        dtype = tensors[0].dtype if tensors else torch.float32  # the class scores' dtype: no cast per frame
        self.t_neg_c = torch.tensor(-(self.t_log0 - self.t_slope * self.t_ref), dtype=dtype)

    def _tempered(self, joint: Tensor) -> Tensor:
        """Calibrated log P(y | frame) ``(batch, 3)`` from the joint (one temperature)."""
        if self.temperature == 1.0:
            return torch.log_softmax(joint, dim=1)
        return torch.log_softmax(joint / self.temperature, dim=1)

    def _scaled(self, scores: Tensor) -> Tensor:
        """Class scores ``(batch, 3)`` divided by the calibration temperature: each frame's own
        T(max_y scores) with a temperature map, else the one ``temperature``."""
        if self.t_slope == 0.0:
            return scores if self.temperature == 1.0 else scores / self.temperature
        # five small ops on every frame the robot sees: 1 / T = exp(clamp(-log T)), -log T affine in the top score
        top = scores.amax(dim=1, keepdim=True)
        inv_t = torch.add(self.t_neg_c, top, alpha=self.t_neg_slope).clamp_(-self.t_hi, -self.t_lo).exp_()
        return scores * inv_t

    def forward(self, frames: Tensor) -> Tensor:
        """uint8 ``(batch, 45, 80, 3)`` BGR -> float ``(batch, 3)`` probabilities."""
        _check_frames(frames)
        return torch.softmax(self._scaled(self._joint(frames)), dim=1)  # the class scores alone: no log P(frame)

    @torch.jit.export
    def log_posterior(self, frames: Tensor) -> Tensor:
        """log P(action | frame), ``(batch, 3)`` (calibrated)."""
        _check_frames(frames)
        return torch.log_softmax(self._scaled(self._joint(frames)), dim=1)

    @torch.jit.export
    def forward_masked(self, frames: Tensor, missing_pixels: Tensor) -> Tensor:
        """Probabilities ``(batch, 3)`` with the pixels where ``missing_pixels`` is True summed out.

        Args:
            frames: uint8 ``(batch, 45, 80, 3)`` BGR.
            missing_pixels: bool ``(batch, 45, 80)``: unknown pixels (dead region, glare,
                occlusion); the SPN marginalizes them exactly instead of guessing them.
        """
        _check_frames(frames)
        rows = self._rows(frames)
        missing = torch.cat(
            [missing_pixels.reshape(frames.shape[0], -1).to(torch.bool),
             torch.zeros(frames.shape[0], 1, dtype=torch.bool)], 1
        )
        return self._tempered(self.spn.class_log_joint(rows, self.class_var, self.num_classes, missing)).exp()

    @torch.jit.export
    def log_evidence(self, frames: Tensor) -> Tensor:
        """log P(frame) with the action summed out, ``(batch,)``: high for familiar frames.

        The pixel network's log P(pixels) plus the appearance model's log-density (0 without one).
        """
        _check_frames(frames)
        return self._with_appearance(self._scores(frames)[1], frames)

    @torch.jit.export
    def log_evidence_parts(self, frames: Tensor) -> Tuple[Tensor, Tensor]:
        """``(log P(pixels) (batch,), log p(appearance) (batch,) float64)``: the two factors of
        :meth:`log_evidence`."""
        _check_frames(frames)
        return self._scores(frames)[1], self.appearance(frames)

    @torch.jit.export
    def probs_and_evidence(self, frames: Tensor) -> Tuple[Tensor, Tensor]:
        """``(probs (batch, 3), log P(frame) (batch,))`` from one pass, for the driver's OOD gate."""
        _check_frames(frames)
        scores, evidence = self._scores(frames)
        return torch.log_softmax(self._scaled(scores), dim=1).exp(), self._with_appearance(evidence, frames)


class TensorizedPolicy(SPNPolicy):
    """:class:`SPNPolicy` of a :class:`~spn_torch.tensorized.TensorizedSPN`: the same contract; the
    fully observed queries feed the preprocessed image straight to the network (no row with a
    class column, no mask)."""

    def _joint(self, frames: Tensor) -> Tensor:
        levels = self.preprocess.discretize(frames).view(frames.shape[0], 45, 80)  # checked by the caller
        return self.spn.class_scores_from_levels(levels, None)

    def _scores(self, frames: Tensor) -> Tuple[Tensor, Tensor]:
        """Class scores and log P(frame); a network classifying by max-product class scores
        (``spn.max_classes``, after hard gradient training) needs a second, sum-product pass."""
        levels = self.preprocess.discretize(frames).view(frames.shape[0], 45, 80)
        joint = self.spn.joint_from_levels(levels, None, Semiring.SUM_PRODUCT)
        if self.spn.max_classes:
            return self.spn.joint_from_levels(levels, None, Semiring.MAX_PRODUCT), torch.logsumexp(joint, dim=1)
        return joint, torch.logsumexp(joint, dim=1)


def _check_temperature(t: float) -> None:
    if not (isinstance(t, (int, float)) and math.isfinite(t) and t > 0):
        raise ValueError(f"temperature must be a finite number > 0, got {t!r}")


class NetPolicy(nn.Module):
    """P(action | frame) from a neural network over preprocessed levels scaled to [0, 1].

    Args:
        preprocess: the frame -> levels module.
        net: maps ``(batch, 1, 45, 80)`` float to ``(batch, 3)`` logits.
        metadata: JSON-ready dict.
        temperature: calibration temperature T (probabilities ``softmax(logits / T)``).
    """

    def __init__(self, preprocess: Preprocess, net: nn.Module, metadata: Dict[str, Any], temperature: float = 1.0) -> None:
        super().__init__()
        _check_temperature(temperature)
        self.preprocess = preprocess
        self.net = net
        self.scale: float = 1.0 / max(1, preprocess.num_levels - 1)
        self.temperature: float = float(temperature)
        self.metadata: str = json.dumps(metadata)

    def inputs(self, frames: Tensor) -> Tensor:
        """``(batch, 1, 45, 80)`` float levels in [0, 1]."""
        return (self.preprocess(frames).to(torch.float32) * self.scale).view(frames.shape[0], 1, 45, 80)

    def forward(self, frames: Tensor) -> Tensor:
        """uint8 ``(batch, 45, 80, 3)`` BGR -> float ``(batch, 3)`` probabilities."""
        _check_frames(frames)
        return torch.softmax(self.net(self.inputs(frames)) / self.temperature, dim=1)

    @torch.jit.export
    def log_posterior(self, frames: Tensor) -> Tensor:
        _check_frames(frames)
        return torch.log_softmax(self.net(self.inputs(frames)) / self.temperature, dim=1)


def export_policy(policy: nn.Module, path: str | Path, write_arrays: bool = True) -> Tuple[Path, Path | None]:
    """Write ``policy.pt`` (TorchScript) and, for SPN policies, ``policy.npz`` beside it.

    Returns the two paths (the second is None for network policies or ``write_arrays=False``).
    """
    path = Path(path)
    policy = policy.eval()
    for param in policy.parameters():  # an exported policy is for inference: outputs need no grad
        param.requires_grad_(False)
    spn = getattr(policy, "spn", None)
    if isinstance(spn, TensorizedSPN):
        spn.freeze()  # normalized parameters stored once, not recomputed per frame
    scripted = torch.jit.script(policy)
    torch.jit.save(scripted, str(path), _extra_files={"metadata.json": policy.metadata})
    npz_path = None
    if write_arrays and isinstance(policy, SPNPolicy):
        npz_path = path.with_suffix(".npz")
        arrays = tensorized_arrays(spn) if isinstance(spn, TensorizedSPN) else spn_arrays(spn)
        arrays.update(
            policy_metadata=np.array(policy.metadata),
            preprocess_method=np.array(policy.preprocess.method),
            legacy_gray=np.array(bool(policy.preprocess.legacy_gray)),
            class_var=np.array(policy.class_var, dtype=np.int64),
            num_classes=np.array(policy.num_classes, dtype=np.int64),
            temperature=np.array(policy.temperature, dtype=np.float64),
        )
        if policy.t_slope != 0.0:  # the evidence temperature map; files without it use `temperature`
            arrays["temperature_map"] = np.array([policy.t_log0, policy.t_slope, policy.t_ref, policy.t_lo, policy.t_hi],
                                                 dtype=np.float64)
        arrays.update(policy.appearance.arrays())  # the appearance model, when the policy has one
        np.savez(npz_path, **arrays)
    return path, npz_path


def update_metadata(policy: nn.Module, **fields: Any) -> None:
    """Add ``fields`` to the policy's JSON metadata (before :func:`export_policy`)."""
    meta = json.loads(policy.metadata)
    meta.update(fields)
    policy.metadata = json.dumps(meta)


def load_policy(path: str | Path) -> Tuple[torch.jit.ScriptModule, Dict[str, Any]]:
    """Load a ``policy.pt`` and its metadata (only torch is needed; this helper is for tools)."""
    extra = {"metadata.json": ""}
    module = torch.jit.load(str(path), _extra_files=extra)
    return module, json.loads(extra["metadata.json"] or module.metadata)
