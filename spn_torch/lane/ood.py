"""Out-of-distribution detection: flag frames the policy was not trained for.

An SPN policy models the joint P(frame, action), so ``log P(frame)`` (the action summed out,
:meth:`SPNPolicy.log_evidence`) is an exact likelihood of the frame, in one pass linear in
the network size. Frames far from the training distribution (another floor, darkness, a hand
over the camera, no track in view) get a low score. A threshold is calibrated as a low
quantile of in-distribution scores and travels with the policy in its metadata
(:func:`calibrate_ood`). What a flagged frame does (slow down or stop, after a patience of
consecutive frames) is part of the one decision rule of the robot and the simulator,
:func:`deploy.decision.decide`.
The usual baseline for a neural policy is the max-softmax score (:func:`max_softmax_scores`).

Score convention everywhere: higher = more familiar (in-distribution).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Dict, Mapping

import numpy as np
import torch

from spn_torch.lane.render import Appearance, Renderer, make_dataset, random_track

OOD_SCORE_NAME = "log_evidence"


def _batched(fn: Callable[[torch.Tensor], torch.Tensor], frames: np.ndarray, batch: int) -> np.ndarray:
    """Apply ``fn`` to uint8 frames ``(n, 45, 80, 3)`` in chunks; concatenated numpy output."""
    outs = []
    with torch.inference_mode():
        for i in range(0, len(frames), batch):
            outs.append(fn(torch.from_numpy(np.ascontiguousarray(frames[i : i + batch]))).double().numpy())
    return np.concatenate(outs) if outs else np.zeros(0)


def log_evidence_scores(policy: Any, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """``log P(frame)`` ``(n,)`` of an SPN policy (eager or TorchScript) on frames ``(n, 45, 80, 3)``."""
    if not hasattr(policy, "log_evidence"):
        raise TypeError("log_evidence_scores: the policy has no log_evidence method (not an SPN policy)")
    return _batched(policy.log_evidence, frames, batch)


def evidence_part_scores(policy: Any, frames: np.ndarray, part: int, batch: int = 256) -> np.ndarray:
    """One factor of ``log P(frame)`` ``(n,)``: ``part`` 0 the pixel network's log P(pixels), 1 the
    appearance model's log-density (``policy.log_evidence_parts``; 0 for a policy without one)."""
    if not hasattr(policy, "log_evidence_parts"):
        raise TypeError("evidence_part_scores: the policy has no log_evidence_parts method")
    if part not in (0, 1):
        raise ValueError(f"part must be 0 (pixels) or 1 (appearance), got {part}")
    return _batched(lambda x: policy.log_evidence_parts(x)[part], frames, batch)


def max_softmax_scores(policy: Any, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """The max-softmax baseline: ``max_y P(y | frame)`` ``(n,)`` of any policy."""
    return _batched(lambda x: policy(x).max(1).values, frames, batch)


def ood_scores(policy: Any, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """The policy's own OOD score ``(n,)``: log-evidence for SPN policies, max-softmax otherwise."""
    if hasattr(policy, "log_evidence"):
        return log_evidence_scores(policy, frames, batch)
    return max_softmax_scores(policy, frames, batch)


def roc_auc(in_scores: np.ndarray, out_scores: np.ndarray) -> float:
    """Area under the ROC curve of flagging ``out`` frames by a low score.

    Equals P(score_in > score_out) + 0.5 P(tie) (Mann-Whitney U / (n_in n_out)); 1 is a perfect
    detector, 0.5 chance. ``in_scores`` ``(n_in,)``, ``out_scores`` ``(n_out,)``.
    """
    a = np.asarray(in_scores, dtype=np.float64).ravel()
    b = np.asarray(out_scores, dtype=np.float64).ravel()
    if len(a) == 0 or len(b) == 0:
        raise ValueError(f"roc_auc needs scores on both sides, got {len(a)} in and {len(b)} out")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("roc_auc: scores must be finite")
    from scipy.stats import rankdata  # here, not at import: scipy.stats costs train.py a second at start-up

    ranks = rankdata(np.concatenate([a, b]))
    u = ranks[: len(a)].sum() - len(a) * (len(a) + 1) / 2
    return float(u / (len(a) * len(b)))


def calibrate_threshold(scores_in: np.ndarray, quantile: float = 0.01) -> float:
    """Threshold below which a frame is flagged: the ``quantile`` of in-distribution scores."""
    if not 0.0 <= quantile < 1.0:
        raise ValueError(f"quantile must be in [0, 1), got {quantile}")
    scores_in = np.asarray(scores_in, dtype=np.float64)
    if scores_in.size == 0:
        raise ValueError("calibrate_threshold: no in-distribution scores")
    return float(np.quantile(scores_in, quantile))


def calibrate_ood(policy: Any, frames: np.ndarray, quantile: float = 0.01) -> Dict[str, Any]:
    """Metadata fields for ``policy.pt`` from in-distribution (training/validation) frames.

    Returns ``{"ood_score", "ood_threshold", "ood_quantile", "ood_calibration_frames",
    "ood_score_median"}``; ``ood_score`` names the method to call (``log_evidence`` for SPNs,
    ``max_softmax`` for networks).
    """
    scores = ood_scores(policy, frames)
    return {
        "ood_score": OOD_SCORE_NAME if hasattr(policy, "log_evidence") else "max_softmax",
        "ood_threshold": calibrate_threshold(scores, quantile),
        "ood_quantile": float(quantile),
        "ood_calibration_frames": int(len(scores)),
        "ood_score_median": float(np.median(scores)),
    }


# ------------------------------------------------------------------ shifted frames
def add_hand(frames: np.ndarray, rng: np.random.Generator, grain: bool = False) -> np.ndarray:
    """Paste a skin-coloured, softly shaded blob (a hand near the lens) over 25-60 % of each frame.

    The blob is noise-free; ``grain=True`` adds sensor noise to it (standard deviation drawn per
    frame from 0.5-6, the training worlds' ``noise_sigma`` range, weighted by the blob's opacity),
    as a camera would record a real hand (the ``hand_grain`` shift)."""
    n = len(frames)
    yy, xx = np.mgrid[0:45, 0:80].astype(np.float32)
    side = rng.integers(0, 3, n)  # 0 from the bottom, 1 from the left, 2 from the right
    cx = np.where(side == 0, rng.uniform(20, 60, n), np.where(side == 1, rng.uniform(-5, 15, n), rng.uniform(65, 85, n)))
    cy = np.where(side == 0, rng.uniform(40, 55, n), rng.uniform(15, 40, n))
    rx, ry = rng.uniform(25, 45, n), rng.uniform(18, 30, n)
    r2 = ((xx[None] - cx[:, None, None]) / rx[:, None, None]) ** 2 + ((yy[None] - cy[:, None, None]) / ry[:, None, None]) ** 2
    alpha = np.clip((1.0 - r2) * 6.0, 0.0, 1.0)[..., None]
    skin = np.array([105.0, 135.0, 185.0], np.float32) * rng.uniform(0.6, 1.2, (n, 1, 1, 1))
    skin = skin * (1.0 - 0.25 * np.clip(r2, 0, 1))[..., None]  # darker towards the edge
    out = frames.astype(np.float32) * (1 - alpha) + skin * alpha
    if grain:  # drawn after the blob, so the noise-free shift is the same frames as without
        sigma = rng.uniform(0.5, 6.0, n).astype(np.float32)[:, None, None, None]
        out = out + rng.standard_normal(out.shape, dtype=np.float32) * sigma * alpha
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def no_track_frames(n: int, seed: int) -> np.ndarray:
    """Frames of bare floor: the camera far from any track (a robot that left the lane)."""
    rng = np.random.default_rng(seed)
    renderer = Renderer(random_track(rng))
    poses = np.stack([np.full(n, 50.0), np.full(n, 50.0), rng.uniform(-np.pi, np.pi, n)], 1)
    return renderer.render_batch(poses, rng)


SHIFTS: Dict[str, Callable[[int, int], np.ndarray]] = {
    "grey_floor": lambda n, s: make_dataset(n, s, n_tracks=4, overrides={"floor_bgr": (95.0, 95.0, 95.0)})[0],
    "blue_floor": lambda n, s: make_dataset(n, s, n_tracks=4, overrides={"floor_bgr": (150.0, 95.0, 45.0)})[0],
    "dark": lambda n, s: make_dataset(n, s, n_tracks=4, overrides={"light": 0.25})[0],
    "overexposed": lambda n, s: make_dataset(n, s, n_tracks=4, overrides={"light": 2.2})[0],
    "heavy_noise": lambda n, s: make_dataset(n, s, n_tracks=4, overrides={"noise_sigma": 30.0})[0],
    "hand": lambda n, s: add_hand(make_dataset(n, s, n_tracks=4)[0], np.random.default_rng(s + 7)),
    "hand_grain": lambda n, s: add_hand(make_dataset(n, s, n_tracks=4)[0], np.random.default_rng(s + 7), grain=True),
    "no_track": no_track_frames,
}


def shifted_frames(name: str, n: int, seed: int = 100) -> np.ndarray:
    """``n`` frames ``(n, 45, 80, 3)`` uint8 BGR of the named shift (see :data:`SHIFTS`)."""
    if name not in SHIFTS:
        raise ValueError(f"unknown shift {name!r}; known: {', '.join(SHIFTS)}")
    return SHIFTS[name](int(n), int(seed))


def load_real_frames(shared_dir: str | Path) -> np.ndarray:
    """The real robot frames under ``shared_dir/data`` (robot_frames PNGs + the pi_car recording).

    Returns uint8 ``(n, 45, 80, 3)`` BGR (``n = 0`` when none are found).
    """
    import cv2

    from spn_torch.lane.data import load_pi_car_recording
    from spn_torch.lane.preprocess import resize_frame

    root = Path(shared_dir) / "data"
    frames = []
    for png in sorted((root / "robot_frames").glob("*.png")):
        img = cv2.imread(str(png), cv2.IMREAD_COLOR)
        if img is not None:
            frames.append(resize_frame(img))
    rec = root / "pi_car_recording"
    if rec.is_dir():
        rec_frames, _, _ = load_pi_car_recording(rec)
        frames.extend(list(rec_frames))
    return np.stack(frames) if frames else np.zeros((0, 45, 80, 3), np.uint8)


def ood_table(scorers: Mapping[str, Callable[[np.ndarray], np.ndarray]], in_frames: np.ndarray,
              out_sets: Mapping[str, np.ndarray], progress: bool = False) -> Dict[str, Dict[str, float]]:
    """AUC per (shift, scorer): ``{shift: {scorer: auc}}``; scorers map frames to scores ``(n,)``
    (``progress``: a bar over the frame sets on stderr)."""
    from spn_torch.lane.progress import bar

    sets = bar(None, "OOD scores", "set", progress, total=1 + len(out_sets))
    base = {name: fn(in_frames) for name, fn in scorers.items()}
    sets.update(1)
    table: Dict[str, Dict[str, float]] = {}
    for shift, frames in out_sets.items():
        sets.set_postfix_str(shift)
        if len(frames):
            table[shift] = {name: roc_auc(base[name], fn(frames)) for name, fn in scorers.items()}
        sets.update(1)
    sets.close()
    return table
