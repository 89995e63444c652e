"""Closed-loop studies: Table 4, the latency sweep, model choice for a device, and DAgger.

Models come from training runs (folders holding ``metrics.json`` and ``policy.pt``, e.g. a
Table 2 sweep). A model's device latency is its measured ``ms_per_frame`` (from training, on
this machine, one thread) times a device factor (``pi3`` = 4.0, from the paper's Table 3), so
the studies are deterministic once the models exist. Every run goes through
:func:`run_safe`: a policy that fails is recorded as failed and the study goes on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from spn_torch.lane.progress import bar, simulate_with_progress
from spn_torch.lane.sim import DEVICE_FACTORS, SimConfig, SimResult, run_safe
from spn_torch.lane.sim_report import write_json, write_line_plot, write_trace_plot
from spn_torch.lane.sim_tracks import PAPER_TRACKS, load_track
from spn_torch.lane.world.expert import expert_actions

REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Model:
    """A trained policy: ``path`` to ``policy.pt``, test ``accuracy``, ``ms_per_frame``."""

    name: str
    path: str
    accuracy: float
    ms_per_frame: float

    def latency(self, factor: float, overhead: float = 0.0) -> float:
        """Simulated decision latency (s) on a device ``factor`` times slower than this machine."""
        return self.ms_per_frame * factor / 1e3 + overhead


def device_factor(spec: str | float) -> float:
    """``pi3`` / ``desktop`` / a number -> the factor."""
    if isinstance(spec, (int, float)):
        return float(spec)
    if spec in DEVICE_FACTORS:
        return DEVICE_FACTORS[spec]
    try:
        return float(spec)
    except ValueError:
        raise ValueError(f"device {spec!r}: expected a number or one of {sorted(DEVICE_FACTORS)}") from None


def collect_models(folders: Sequence[str | Path]) -> tuple[list[Model], list[dict[str, str]]]:
    """Models from run folders or sweep folders (every ``*/metrics.json`` below them).

    Returns ``(models, skipped)``; a run that failed or lacks its policy is skipped with a reason."""
    models, skipped = [], []
    for folder in folders:
        folder = Path(folder)
        paths = [folder / "metrics.json"] if (folder / "metrics.json").exists() else sorted(folder.glob("*/metrics.json"))
        if not paths:
            skipped.append({"path": str(folder), "reason": "no metrics.json here or one level below"})
        for p in paths:
            try:
                m = json.loads(p.read_text())
            except (OSError, ValueError) as exc:
                skipped.append({"path": str(p), "reason": f"unreadable metrics.json ({exc})"})
                continue
            pt = p.parent / "policy.pt"
            if m.get("status") != "ok" or not pt.exists() or m.get("accuracy") is None:
                skipped.append({"path": str(p.parent), "reason": f"status {m.get('status')!r}, policy.pt present: {pt.exists()}"})
                continue
            cfg = m.get("config", {})
            kind = cfg.get("model", {}).get("name")
            parts = ([cfg.get("structure", {}).get("name"), cfg.get("weights", {}).get("method")] if kind == "spn" else [kind])
            name = "/".join(str(x) for x in parts + [cfg.get("preprocess", {}).get("method")] if x) or p.parent.name
            models.append(Model(f"{name}@{p.parent.name}", str(pt), float(m["accuracy"]), float(m["ms_per_frame"])))
    return models, skipped


def policy_names(paths: Sequence[str]) -> dict[str, str]:
    """``{name: path}`` for ``policy.pt`` paths (or ``expert``), each named by its training
    configuration as :func:`collect_models` names it (``learnspn/d/q3_eq@25``: structure, weights,
    preprocessing @ run folder) when its ``metrics.json`` lies beside it, else by its folder."""
    names: dict[str, str] = {}
    for path in paths:
        p = Path(path)
        name = p.parent.name if p.name == "policy.pt" else str(path)
        if p.name == "policy.pt" and (p.parent / "metrics.json").exists():
            models, _ = collect_models([p.parent])
            name = models[0].name if models else name
        names[name if name not in names else f"{name} ({path})"] = path
    return names


def pick_table4_models(models: Sequence[Model]) -> dict[str, tuple[Model, str]]:
    """The paper's three picks from a Table 2 run: ``accurate`` (highest accuracy, slow),
    ``fast`` (lowest ms/frame, less accurate) and ``balanced`` (the knee of the accuracy /
    log-time Pareto front: largest normalized accuracy minus normalized log time). Returns
    ``{role: (model, reason)}``; with fewer than three distinct models some roles coincide."""
    if not models:
        raise ValueError("no models to choose from (no successful runs with policy.pt)")
    front = [m for m in models if not any(o.accuracy >= m.accuracy and o.ms_per_frame <= m.ms_per_frame and
                                          (o.accuracy > m.accuracy or o.ms_per_frame < m.ms_per_frame) for o in models)]
    accurate = max(front, key=lambda m: (m.accuracy, -m.ms_per_frame))
    fast = min(front, key=lambda m: (m.ms_per_frame, -m.accuracy))
    acc = np.array([m.accuracy for m in front])
    lt = np.log(np.array([m.ms_per_frame for m in front]) + 1e-6)
    score = (acc - acc.min()) / max(np.ptp(acc), 1e-9) - (lt - lt.min()) / max(np.ptp(lt), 1e-9)
    middle = [i for i, m in enumerate(front) if m not in (accurate, fast)]
    balanced = front[max(middle, key=lambda i: score[i])] if middle else accurate
    return {
        "accurate": (accurate, f"highest accuracy on the Pareto front ({100 * accurate.accuracy:.1f} %, {accurate.ms_per_frame:.2f} ms)"),
        "balanced": (balanced, "knee of the accuracy / log-time front" if middle else "only two models on the front"),
        "fast": (fast, f"lowest time on the Pareto front ({fast.ms_per_frame:.2f} ms, {100 * fast.accuracy:.1f} %)"),
    }


def _mean_metrics(results: Sequence[SimResult]) -> dict[str, Any]:
    ok = [r for r in results if r.ok]
    return {
        "runs": len(results),
        "failed": len(results) - len(ok),
        "errors": sorted({r.metrics.get("error", "") for r in results if not r.ok}),
        "finished_fraction": float(np.mean([r.metrics["finished"] for r in ok])) if ok else 0.0,
        "in_lane_pct": float(np.mean([r.metrics["in_lane_pct"] for r in ok])) if ok else 0.0,
        "laps": float(np.mean([r.metrics["laps"] for r in ok])) if ok else 0.0,
        "off_lane_events": float(np.mean([r.metrics["off_lane_events"] for r in ok])) if ok else None,
    }


def drive(policy: Any, track_name: str, latency: Any, seeds: Sequence[int], config: SimConfig = SimConfig(),
          progress: bool = False) -> tuple[dict, list[SimResult]]:
    """Run one policy on one track for several seeds; mean metrics and the results
    (``progress``: a bar over each run's decisions on stderr)."""
    track = load_track(track_name)
    results = [simulate_with_progress(track, policy, latency, f"{track_name} seed {s}", progress,
                                      config=replace(config, seed=s)) for s in seeds]
    return _mean_metrics(results), results


def _cell(r: Mapping[str, Any]) -> str:
    if r["failed"] == r["runs"]:
        return "failed: " + "; ".join(r["errors"])[:80]
    f = r["finished_fraction"]
    done = "yes" if f == 1 else "no" if f == 0 else f"{f:.0%}"
    return f"{done} / {r['in_lane_pct']:.1f}"


def table4(models: Mapping[str, Model], out_dir: str | Path, factor: float = DEVICE_FACTORS["pi3"],
           tracks: Sequence[str] = PAPER_TRACKS, seeds: Sequence[int] = (0,), config: SimConfig = SimConfig(),
           progress: bool = False, closed_loop: Any = None) -> dict:
    """The paper's Table 4: each model on each track at ``factor`` x its measured time, plus
    each pick's closed-loop score (:func:`closed_loop_scores`; ``closed_loop``: a
    :class:`~spn_torch.lane.closed_loop.ClosedLoopConfig`, None for the defaults, False: none).

    Writes ``table4.json``, ``table4.md`` and ``trace_<track>.png`` (the models' paths);
    ``progress``: bars over the cells and each run's decisions on stderr."""
    out = Path(out_dir)
    rows, done = [], {}
    cells = bar(None, "table4", "cell", progress, total=len(tracks) * len({m.path for m in models.values()}), leave=True)
    for track_name in tracks:
        traces, labels = [], []
        for role, model in models.items():
            lat = model.latency(factor)
            key = (model.path, track_name)
            if key not in done:  # one model can fill two roles
                cells.set_postfix_str(f"{track_name}: {role}")
                done[key] = drive(model.path, track_name, lat, seeds, config, progress)
                cells.update(1)
            summary, results = done[key]
            rows.append({"role": role, "model": model.name, "accuracy": model.accuracy, "ms_per_frame": model.ms_per_frame,
                         "latency_s": lat, "track": track_name, **summary})
            if results[0].ok:
                traces.append(results[0])
                labels.append(f"{role}: {model.name} ({lat * 1e3:.0f} ms)")
        if traces:
            write_trace_plot(traces, load_track(track_name), out / f"trace_{track_name}.png", labels)
    cells.close()
    scores = closed_loop_scores(models, factor, closed_loop) if closed_loop is not False else {}
    lines = ["| model | accuracy % | ms/frame | latency ms | " + " | ".join(f"{t} finished / in lane %" for t in tracks)
             + (" | closed-loop score" if scores else "") + " |", "|" + "---|" * (4 + len(tracks) + bool(scores))]
    for role, model in models.items():
        cells = []
        for t in tracks:
            r = next(x for x in rows if x["role"] == role and x["track"] == t)
            cells.append(_cell(r))
        lines.append(f"| {role}: {model.name} | {100 * model.accuracy:.1f} | {model.ms_per_frame:.2f} | "
                     f"{model.latency(factor) * 1e3:.0f} | " + " | ".join(cells)
                     + (f" | {_score_cell(scores[role])}" if scores else "") + " |")
    md = "# Table 4 (simulated)\n\n" + "\n".join(lines) + f"\n\nDevice factor {factor:g} x measured ms/frame; seeds {list(seeds)}.\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "table4.md").write_text(md)
    closed = {role: {k: r.get(k) for k in ("status", "error", "score", "latency_s", "paper", "heldout", "overall", "tracks")}
              for role, r in scores.items()}
    write_json(out / "table4.json", {"factor": factor, "seeds": list(seeds), "rows": rows, "closed_loop": closed})
    return {"rows": rows, "markdown": md, "closed_loop": closed}


def _score_cell(r: Mapping[str, Any]) -> str:
    if r.get("score") is None:
        return "failed: " + str(r.get("error"))[:60]
    return f"{r['score']:.3f} ({r['overall']['finished']:.0%} finished)"


def latency_sweep(policies: Mapping[str, Any], latencies: Sequence[float], out_dir: str | Path, track: str = "figure_eight",
                  seeds: Sequence[int] = (0,), config: SimConfig = SimConfig(), progress: bool = False) -> dict:
    """In-lane % against fixed latency for each policy; ``latency_sweep.json`` and ``.png``
    (``progress``: bars over the cells and each run's decisions on stderr)."""
    out = Path(out_dir)
    table: dict[str, list[dict]] = {}
    cells = bar(None, f"latency sweep on {track}", "cell", progress, total=len(policies) * len(latencies), leave=True)
    for name, policy in policies.items():
        table[name] = []
        for lat in latencies:
            cells.set_postfix_str(f"{name} at {1e3 * float(lat):.0f} ms")
            summary, _ = drive(policy, track, float(lat), seeds, config, progress)
            table[name].append({"latency_s": float(lat), **summary})
            cells.update(1)
    cells.close()
    series = {n: ([r["latency_s"] * 1e3 for r in rows], [r["in_lane_pct"] for r in rows]) for n, rows in table.items()}
    write_line_plot(series, out / "latency_sweep.png", "decision latency (ms)", "time in lane (%)",
                    f"Time in lane against decision latency on {track} (seed{'s' if len(seeds) > 1 else ''} "
                    f"{', '.join(map(str, seeds))})")
    result = {"track": track, "seeds": list(seeds), "latencies": [float(x) for x in latencies], "results": table}
    write_json(out / "latency_sweep.json", result)
    lines = ["| policy | " + " | ".join(f"{1e3 * x:.0f} ms" for x in latencies) + " |", "|" + "---|" * (len(latencies) + 1)]
    lines += [f"| {n} | " + " | ".join("failed" if r["failed"] == r["runs"] else f"{r['in_lane_pct']:.1f}" for r in rows) + " |"
              for n, rows in table.items()]
    (out / "latency_sweep.md").write_text(f"# In-lane % against latency ({track})\n\n" + "\n".join(lines) + "\n")
    return result


def choose_model(sweep: Mapping[str, Any], models: Mapping[str, Model], factor: float | None = None,
                 budget: float | None = None) -> dict[str, Any]:
    """Pick the model that drives best on a device.

    Each model's latency is ``factor`` x its ms/frame (``factor`` default 1); with ``budget``
    (seconds) models slower than the budget are excluded. Its expected in-lane % is read off
    its latency-sweep curve (linear interpolation, clamped at the ends). Best in-lane % wins,
    then accuracy. Returns ``{"choice", "why", "candidates"}``."""
    f = 1.0 if factor is None else factor
    cands = []
    for name, model in models.items():
        res = sweep["results"]
        rows = res.get(name) or res.get(model.name) or res.get(Path(model.path).parent.name) or res.get(model.path) or []
        rows = [r for r in rows if r["failed"] < r["runs"]]
        lat = model.latency(f)
        entry = {"model": name, "accuracy": model.accuracy, "latency_s": lat}
        if not rows:
            entry["excluded"] = "no successful runs in the sweep"
        elif budget is not None and lat > budget:
            entry["excluded"] = f"latency {lat * 1e3:.0f} ms over the {budget * 1e3:.0f} ms budget"
        else:
            xs = np.array([r["latency_s"] for r in rows])
            entry["expected_in_lane_pct"] = float(np.interp(lat, xs, [r["in_lane_pct"] for r in rows]))
        cands.append(entry)
    ok = [c for c in cands if "excluded" not in c]
    if not ok:
        return {"choice": None, "why": "no model fits: " + "; ".join(f"{c['model']}: {c['excluded']}" for c in cands),
                "candidates": cands}
    best = max(ok, key=lambda c: (round(c["expected_in_lane_pct"], 1), c["accuracy"]))
    others = ", ".join(f"{c['model']} {c.get('expected_in_lane_pct', float('nan')):.1f} % at {c['latency_s'] * 1e3:.0f} ms"
                       for c in ok if c is not best)
    why = (f"{best['model']} is expected to stay in the lane {best['expected_in_lane_pct']:.1f} % of the time at its "
           f"{best['latency_s'] * 1e3:.0f} ms latency (accuracy {100 * best['accuracy']:.1f} %)"
           + (f"; the others: {others}" if others else "")
           + "".join(f"; {c['model']} excluded ({c['excluded']})" for c in cands if "excluded" in c))
    return {"choice": best["model"], "why": why, "candidates": cands}


def factor_device(factor: float, name: str | None = None):
    """The closed-loop score's :class:`~spn_torch.lane.closed_loop.DeviceConfig` of a device
    ``factor`` times slower than this machine (``simulate.py --device``)."""
    from spn_torch.lane.closed_loop import DeviceConfig

    return DeviceConfig(name=name or f"x{factor:g}", latency_factor=float(factor))


def closed_loop_scores(models: Mapping[str, Model], factor: float, config: Any = None) -> dict[str, dict[str, Any]]:
    """Each model's closed-loop score (:func:`spn_torch.lane.closed_loop.evaluate`, the score
    every training run writes to metrics.json) at ``factor`` x its ms/frame: ``{name: record}``.
    One model filling several roles is driven once."""
    from spn_torch.lane.closed_loop import ClosedLoopConfig, evaluate

    config = config or ClosedLoopConfig()
    device, done = factor_device(factor), {}
    for name, model in models.items():
        if model.path not in done:
            done[model.path] = evaluate(model.path, config, device, model.ms_per_frame)
    return {name: done[model.path] for name, model in models.items()}


def closed_loop_choice(models: Mapping[str, Model], factor: float, budget: float | None = None,
                       config: Any = None) -> dict[str, Any]:
    """Pick the model with the best closed-loop score at ``factor`` x its ms/frame (then the
    larger finished fraction, then accuracy); ``budget`` (s) excludes slower models. Returns
    ``{"choice", "why", "candidates"}`` like :func:`choose_model`."""
    fits = {n: m for n, m in models.items() if budget is None or m.latency(factor) <= budget}
    scores = closed_loop_scores(fits, factor, config)
    cands = []
    for name, model in models.items():
        entry = {"model": name, "accuracy": model.accuracy, "latency_s": model.latency(factor)}
        if name not in fits:
            entry["excluded"] = f"latency {entry['latency_s'] * 1e3:.0f} ms over the {budget * 1e3:.0f} ms budget"
        elif scores[name]["score"] is None:
            entry["excluded"] = f"closed-loop evaluation failed: {scores[name]['error']}"
        else:
            r = scores[name]
            entry.update(closed_loop_score=r["score"], finished=r["overall"]["finished"], closed_loop_status=r["status"],
                         tracks={k: {"finished": v["finished"], "in_lane": v["in_lane"]} for k, v in r["tracks"].items()})
        cands.append(entry)
    ok = [c for c in cands if "excluded" not in c]
    if not ok:
        return {"choice": None, "why": "no model fits: " + "; ".join(f"{c['model']}: {c['excluded']}" for c in cands),
                "candidates": cands}
    best = max(ok, key=lambda c: (round(c["closed_loop_score"], 3), c["finished"], c["accuracy"]))
    others = ", ".join(f"{c['model']} {c['closed_loop_score']:.3f} at {c['latency_s'] * 1e3:.0f} ms" for c in ok if c is not best)
    why = (f"{best['model']} has the best closed-loop score {best['closed_loop_score']:.3f} (finished "
           f"{best['finished']:.0%} of the runs) at its {best['latency_s'] * 1e3:.0f} ms latency (accuracy "
           f"{100 * best['accuracy']:.1f} %)" + (f"; the others: {others}" if others else "")
           + "".join(f"; {c['model']} excluded ({c['excluded']})" for c in cands if "excluded" in c))
    return {"choice": best["model"], "why": why, "candidates": cands}


# --------------------------------------------------------------------------------------
# DAgger
# --------------------------------------------------------------------------------------


def train_config(overrides: Mapping[str, Any] | None = None, **groups: str) -> dict[str, Any]:
    """A resolved training config like ``python train.py``'s, built from ``configs/`` without
    Hydra: ``groups`` picks files (``preprocess="q4"``, ``structure="learnspn"``, ...) and
    ``overrides`` replaces nested fields (``{"data": {"n_train": 300}}``)."""
    from omegaconf import OmegaConf

    root = REPO / "configs"
    base = OmegaConf.to_container(OmegaConf.load(root / "config.yaml"))
    chosen = {"data": "synthetic", "preprocess": "q4", "structure": "learnspn", "weights": "hd", "model": "spn", **groups}
    cfg = {k: v for k, v in base.items() if k not in ("defaults", "hydra")}
    for group, name in chosen.items():
        path = root / group / f"{name}.yaml"
        if not path.exists():
            raise ValueError(f"config group {group}: no file {path}")
        cfg[group] = OmegaConf.to_container(OmegaConf.load(path))
    cfg.update(progress=False, tensorboard=False)
    merged = OmegaConf.merge(OmegaConf.create(cfg), OmegaConf.create(dict(overrides or {})))
    return OmegaConf.to_container(merged, resolve=True)


def collect_states(policy: str, track_name: str, latency: float, seeds: Sequence[int], config: SimConfig) -> tuple[np.ndarray, np.ndarray]:
    """Frames the policy saw while driving, labelled by the expert at the same poses:
    ``(n, 45, 80, 3)`` uint8 and ``(n,)`` int64."""
    track = load_track(track_name)
    frames, poses = [], []
    for s in seeds:
        r = run_safe(track, policy, latency, config=replace(config, seed=s, record_frames=True, record_every=1))
        frames += r.frames
        poses += [i["pose"] for i in r.frame_info]
    if not frames:
        return np.zeros((0, 45, 80, 3), np.uint8), np.zeros(0, np.int64)
    return np.stack(frames), expert_actions(track, np.array(poses))


def dagger(cfg: Mapping[str, Any], out_dir: str | Path, track: str = "mountain", iterations: int = 2, latency: float = 0.0,
           collect_seeds: Sequence[int] = (10, 11), eval_seeds: Sequence[int] = (0, 1), config: SimConfig = SimConfig(appearance="sample"),
           progress: bool = False) -> dict:
    """Dataset aggregation: train, drive on ``track``, label the visited frames with the
    expert, add them to the training set, retrain (``iterations`` times); evaluate each policy.

    Aggregated sets are written with :func:`write_npy_dataset` and trained with ``data=npy``.
    Writes ``dagger.json`` / ``dagger.md`` into ``out_dir``. ``progress``: a line per step and
    bars over each run's decisions on stderr."""
    from spn_torch.lane.progress import Steps

    from spn_torch.lane.data import write_npy_dataset
    from spn_torch.lane.datasets import load_lane_data
    from spn_torch.lane.pipeline import run

    out = Path(out_dir)
    data = load_lane_data(cfg["data"])
    x, y = data.train_frames, data.train_labels
    run_cfg = dict(cfg)
    history = []
    steps = Steps(3 * iterations + 2, "dagger", progress)
    for it in range(iterations + 1):
        run_dir = out / f"iter{it}"
        steps.next(f"iteration {it}: training on {len(y)} frames into {run_dir}")
        metrics = run(run_cfg, run_dir)
        policy = str(run_dir / "policy.pt")
        steps.next(f"iteration {it}: driving {track} with seeds {list(eval_seeds)}")
        summary, results = drive(policy, track, latency, eval_seeds, config, progress)
        history.append({"iteration": it, "n_train": int(len(y)), "accuracy": metrics.get("accuracy"), **summary})
        if results and results[0].ok:
            write_trace_plot([results[0]], load_track(track), run_dir / f"trace_{track}.png")
        if it == iterations:
            break
        steps.next(f"iteration {it}: collecting the frames the policy sees, labelled by the expert")
        fx, fy = collect_states(policy, track, latency, [s + 100 * it for s in collect_seeds], config)
        x, y = np.concatenate([x, fx]), np.concatenate([y, fy])
        data_dir = out / f"data{it + 1}"
        write_npy_dataset(data_dir, {"train": (x, y), "test": (data.test_frames, data.test_labels)})
        run_cfg = {**dict(cfg), "data": {"source": "npy", "dir": str(data_dir), "n_train": None, "n_test": None,
                                         "n_valid": 0, "seed": int(cfg.get("seed", 0))}}
    lines = ["| iteration | training frames | test accuracy % | finished | in lane % |", "|---|---|---|---|---|"]
    lines += [f"| {h['iteration']} | {h['n_train']} | {100 * (h['accuracy'] or 0):.1f} | {h['finished_fraction']:.0%} | "
              f"{h['in_lane_pct']:.1f} |" for h in history]
    md = f"# DAgger on {track} (latency {latency * 1e3:.0f} ms, eval seeds {list(eval_seeds)})\n\n" + "\n".join(lines) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "dagger.md").write_text(md)
    write_json(out / "dagger.json", {"track": track, "latency_s": latency, "history": history})
    return {"history": history, "markdown": md}
