"""Simulator outputs: JSON and Markdown reports, a GIF/MP4 of the camera view with the
policy's action probabilities overlaid (the paper's Figure 1, left), and a top-down trace.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import cv2
import numpy as np

from spn_torch.lane.sim import ACTION_NAMES, SimResult
from spn_torch.lane.world.track import Track

SUMMARY_KEYS = ("track", "policy", "latency_model", "latency_mean_s", "status", "finished", "in_lane_pct",
                "laps", "distance_m", "off_lane_events", "decisions_per_second", "lap_time_s", "error")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist()) if obj.dtype.kind == "f" else obj.tolist()  # NaN -> null
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON (numpy values converted)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_jsonable(obj), indent=2))
    return path


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 10 else f"{v:.1f}"
    return str(v).replace("|", "/").replace("\n", " ")


def metrics_markdown(rows: Sequence[Mapping[str, Any]], keys: Iterable[str] = SUMMARY_KEYS) -> str:
    """A Markdown table, one row per run's metrics."""
    keys = [k for k in keys if any(k in r for r in rows)]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(_fmt(r.get(k)) for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_run_report(result: SimResult, track: Track, out_dir: str | Path, video: str | None = "run.gif",
                     trace_plot: str | None = "trace.png") -> list[Path]:
    """``report.json`` (metrics + decisions), ``report.md``, the video and the trace plot."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dec = {k: v for k, v in result.decisions.items()}
    paths = [write_json(out / "report.json", {"metrics": result.metrics, "decisions": dec})]
    md = f"# Simulated run: {result.metrics.get('policy')} on {result.metrics.get('track')}\n\n"
    md += metrics_markdown([result.metrics])
    (out / "report.md").write_text(md)
    paths.append(out / "report.md")
    if video and result.frames:
        paths.append(write_video(result, out / video))
    if trace_plot and len(result.trace):
        paths.append(write_trace_plot([result], track, out / trace_plot))
    return paths


# --------------------------------------------------------------------------------------
# Video with overlay
# --------------------------------------------------------------------------------------

_COLORS = ((80, 200, 80), (230, 160, 40), (60, 80, 230))  # BGR for UP, LEFT, RIGHT


def overlay_frame(frame: np.ndarray, probs: Sequence[float], action: int, text: str = "", scale: int = 4) -> np.ndarray:
    """Camera frame ``(45, 80, 3)`` BGR enlarged ``scale`` times with a probability bar per
    action (the chosen one outlined) under it: ``(45*scale + 60, 80*scale, 3)`` uint8 BGR."""
    big = cv2.resize(frame, (frame.shape[1] * scale, frame.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    w = big.shape[1]
    panel = np.full((60, w, 3), 30, np.uint8)
    bw = w // 3
    for a in range(3):
        x0 = a * bw + 6
        h = int(round(float(probs[a]) * 34))
        cv2.rectangle(panel, (x0, 40 - h), (x0 + bw - 12, 40), _COLORS[a], -1)
        if a == action:
            cv2.rectangle(panel, (x0 - 3, 3), (x0 + bw - 9, 43), (255, 255, 255), 2)
        cv2.putText(panel, f"{ACTION_NAMES[a]} {float(probs[a]):.2f}", (x0, 55), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                    (235, 235, 235), 1, cv2.LINE_AA)
    if text:
        cv2.putText(big, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([big, panel], axis=0)


def write_video(result: SimResult, path: str | Path, fps: float | None = None, scale: int = 4) -> Path:
    """GIF (Pillow) or MP4 (OpenCV) of the recorded decision frames with the overlay.

    Needs a run with ``SimConfig(record_frames=True)``; ``fps`` default: the recorded frames'
    own rate in simulated time (real-time playback)."""
    path = Path(path)
    if not result.frames:
        raise ValueError("no recorded frames: run the simulation with SimConfig(record_frames=True)")
    info = result.frame_info
    if fps is None:
        span = info[-1]["t"] - info[0]["t"] if len(info) > 1 else 1.0
        fps = max(1.0, min(30.0, (len(info) - 1) / span if span > 0 else 10.0))
    images = [
        overlay_frame(f, i["probs"], i["action"], f"t={i['t']:.1f}s d={100 * i['d']:+.0f}cm", scale)
        for f, i in zip(result.frames, info)
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        pil = [Image.fromarray(np.ascontiguousarray(im[..., ::-1])).quantize(
            128, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE) for im in images]
        pil[0].save(path, save_all=True, append_images=pil[1:], duration=int(round(1000 / fps)), loop=0)
    elif path.suffix.lower() in (".mp4", ".avi"):
        code = "mp4v" if path.suffix.lower() == ".mp4" else "MJPG"
        h, w = images[0].shape[:2]
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*code), fps, (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"{path}: OpenCV cannot write {code} video here; use a .gif path")
        for im in images:
            writer.write(im)
        writer.release()
    else:
        raise ValueError(f"{path}: video must end in .gif, .mp4 or .avi")
    return path


# --------------------------------------------------------------------------------------
# Top-down trace
# --------------------------------------------------------------------------------------


def distance_grid(track: Track, res: float = 0.015) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid axes ``(nx,)``, ``(ny,)`` and the distance to the centreline ``(ny, nx)``, the
    quantity the renderer's bands and the simulator's lane statistics are defined on."""
    margin = track.lane_width / 2 + track.band_width + 0.2
    lo, hi = track.centerline.min(0) - margin, track.centerline.max(0) + margin
    nx, ny = (np.ceil((hi - lo) / res).astype(int) + 1).tolist()
    pts, _ = track.point_at(np.arange(0.0, track.length, res / 3))
    ij = np.round((pts - lo) / res).astype(int)
    src = np.ones((ny, nx), np.uint8)
    src[ij[:, 1], ij[:, 0]] = 0
    dist = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * res
    return lo[0] + res * np.arange(nx), lo[1] + res * np.arange(ny), dist


def write_trace_plot(results: Sequence[SimResult], track: Track, path: str | Path,
                     labels: Sequence[str] | None = None) -> Path:
    """PNG of the track (bands shaded) with each run's path; off-lane stretches in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    half, outer = track.lane_width / 2, track.lane_width / 2 + track.band_width
    xs, ys, dist = distance_grid(track)
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.contourf(xs, ys, dist, levels=[half, outer], colors=["0.82"])
    ax.plot(track.centerline[:, 0], track.centerline[:, 1], color="0.6", lw=0.5, ls="--")
    for i, r in enumerate(results):
        tr = r.trace
        if not len(tr):
            continue
        name = labels[i] if labels else f"{r.metrics.get('policy')} ({r.metrics.get('latency_model')})"
        line, = ax.plot(tr[:, 1], tr[:, 2], lw=1.2, label=f"{name}: {r.metrics.get('in_lane_pct', 0):.0f}% in lane")
        out = np.abs(tr[:, 4]) >= half
        ax.scatter(tr[out, 1], tr[out, 2], s=2, color="red", zorder=3)
        ax.plot(tr[0, 1], tr[0, 2], "o", color=line.get_color())
        ax.plot(tr[-1, 1], tr[-1, 2], "x", color=line.get_color())
    ax.set_aspect("equal")
    ax.set_title(f"{track.name}: path (o start, x end; red = outside the lane)")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def write_line_plot(series: Mapping[str, tuple[Sequence[float], Sequence[float]]], path: str | Path,
                    xlabel: str, ylabel: str, title: str) -> Path:
    """A PNG with one line per named ``(x, y)`` series (used for the latency sweep)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, (x, y) in series.items():
        ax.plot(x, y, "o-", label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
