"""Tables and plots from a sweep's metrics.json files: the paper's Table 2 layout and Table 3.

``collect_runs(sweep_dir)`` reads every cell folder of the sweep at any depth, failed and killed
cells included (:mod:`spn_torch.lane.collect_cells`); :func:`write_sweep_tables` writes
``table2.md``, ``table2.csv``, ``table3.md`` and ``accuracy_vs_latency.png`` into the sweep
folder. :class:`SweepTablesCallback` runs it at the end of a Hydra multirun;
``python -m spn_torch.lane.collect SWEEP_DIR`` runs it on any sweep folder afterwards.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from spn_torch.lane.collect_cells import find_cell_folders, planned_but_missing, read_cell
from spn_torch.lane.preprocess import VALID_METHODS

PREPROCESS_ORDER = list(VALID_METHODS)
PAPER_SYMBOL = {"none": "∅", "binarize": "B", "eq": "E", **{f"q{n}": f"Q{n}" for n in range(2, 8)},
                **{f"q{n}_eq": f"E+Q{n}" for n in range(2, 8)}}


def collect_runs(sweep_dir: str | Path) -> list[dict[str, Any]]:
    """One row per cell of the sweep folder, at any depth and wherever it ran (joblib, submitit,
    Ray): model, structure, weights, preprocess, accuracy, ms/frame, status, the reason a failed
    cell failed, its overrides and scheduler job id. A cell that failed, was killed (no
    ``metrics.json`` or one still saying ``running``) or never started (planned in
    ``multirun.yaml``, no folder) is a row with status ``failed``, never dropped
    (:mod:`spn_torch.lane.collect_cells`)."""
    sweep_dir = Path(sweep_dir)
    folders = find_cell_folders(sweep_dir)
    rows = []
    for folder in folders:
        cell = read_cell(folder)
        m, cfg = cell["metrics"], cell["config"]
        model = cfg.get("model", {}).get("name", "?")
        rows.append({
            "run": folder.relative_to(sweep_dir).as_posix() if folder != sweep_dir else folder.name,
            "status": cell["status"],
            "model": model,
            "structure": cfg.get("structure", {}).get("name", "") if model == "spn" else model,
            "weights": cfg.get("weights", {}).get("method", "") if model == "spn" else "",
            "preprocess": cfg.get("preprocess", {}).get("method", ""),
            "accuracy": m.get("accuracy"),
            "ms_per_frame": m.get("ms_per_frame"),
            "edges": m.get("edges"),
            "parameters": m.get("parameters"),
            "total_seconds": m.get("total_seconds"),
            "error": cell["reason"],
            "overrides": " ".join(cell["overrides"]),
            "job_id": cell["job_id"],
        })
    for miss in planned_but_missing(sweep_dir, folders):
        given = dict(str(o).partition("=")[::2] for o in miss["overrides"])
        model = given.get("model", "spn")
        rel = miss["sweep"].relative_to(sweep_dir).as_posix()
        rows.append({
            "run": f"{'' if rel == '.' else rel + '/'}#{miss['job_num']}", "status": "failed", "model": model,
            "structure": given.get("structure", "?") if model == "spn" else model,
            "weights": given.get("weights", "?") if model == "spn" else "", "preprocess": given.get("preprocess", "?"),
            "accuracy": None, "ms_per_frame": None, "edges": None, "parameters": None, "total_seconds": None,
            "error": f"never started: job #{miss['job_num']} of the sweep has no cell folder (cancelled, still queued, "
                     "or its node failed before Hydra started it)",
            "overrides": " ".join(miss["overrides"]), "job_id": "",
        })
    return rows


def _cell(row: dict[str, Any] | None) -> str:
    if row is None:
        return ""
    if row["status"] != "ok":
        return "failed"
    return f"{100 * row['accuracy']:.1f} / {row['ms_per_frame']:.2f}"


def table2_markdown(rows: list[dict[str, Any]]) -> str:
    """Rows: preprocessing; columns: (structure, weights); cells: accuracy % / ms per frame."""
    spn = [r for r in rows if r["model"] == "spn"]
    cols = sorted({(r["structure"], r["weights"]) for r in spn})
    pres = [p for p in PREPROCESS_ORDER if any(r["preprocess"] == p for r in spn)]
    index = {(r["structure"], r["weights"], r["preprocess"]): r for r in spn if r["status"] != "ok"}
    index.update({(r["structure"], r["weights"], r["preprocess"]): r for r in spn if r["status"] == "ok"})
    head = "| preprocessing | " + " | ".join(f"{s} {w}" for s, w in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 1)]
    for p in pres:
        lines.append(f"| {PAPER_SYMBOL.get(p, p)} | " + " | ".join(_cell(index.get((s, w, p))) for s, w in cols) + " |")
    lines.append("")
    lines.append("Cells: test accuracy (%) / milliseconds per frame of the exported policy on one thread.")
    return "\n".join(lines)


def table3_markdown(rows: list[dict[str, Any]]) -> str:
    """Every successful run, best accuracy first: model, preprocessing, accuracy, ms/frame, size."""
    ok = sorted((r for r in rows if r["status"] == "ok"), key=lambda r: -r["accuracy"])
    lines = ["| model | weights | preprocessing | accuracy % | ms/frame | edges | parameters |", "|---|---|---|---|---|---|---|"]
    for r in ok:
        lines.append(
            f"| {r['structure']} | {r['weights']} | {PAPER_SYMBOL.get(r['preprocess'], r['preprocess'])} | "
            f"{100 * r['accuracy']:.1f} | {r['ms_per_frame']:.3f} | {r['edges'] or ''} | {r['parameters'] or ''} |"
        )
    return "\n".join(lines)


def scatter_plot(rows: list[dict[str, Any]], path: Path, title: str = "Table 2: accuracy against latency") -> None:
    """Accuracy against latency, one marker per run, coloured by model (structure and weights)
    and labelled with its preprocessing (the paper's symbols: B, Q4, E+Q3, ...)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    ok = [r for r in rows if r["status"] == "ok"]
    fig, ax = plt.subplots(figsize=(8, 5.2))
    groups = sorted({(r["structure"], r["weights"]) for r in ok})
    for g in groups:
        sel = [r for r in ok if (r["structure"], r["weights"]) == g]
        xs, ys = [r["ms_per_frame"] for r in sel], [100 * r["accuracy"] for r in sel]
        dots = ax.scatter(xs, ys, s=22, label=_model_label(*g))
        for r, x, y in zip(sel, xs, ys):
            ax.annotate(PAPER_SYMBOL.get(r["preprocess"], r["preprocess"]), (x, y), xytext=(3, 2),
                        textcoords="offset points", fontsize=6.5, color=dots.get_facecolor()[0])
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "2468" else ""))
    ax.tick_params(axis="x", which="minor", labelsize=7)
    ax.set_xlabel("milliseconds per frame of the exported policy (one thread, log scale)")
    ax.set_ylabel("test accuracy (%)")
    ax.set_title(f"{title}\n(labels: preprocessing; \u2205 raw, B binarized, Qn n-bit quantized, E equalized)",
                 fontsize=10)
    ax.grid(alpha=0.3, which="both")
    if groups:
        ax.legend(fontsize=8, title="model", title_fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _model_label(structure: str, weights: str) -> str:
    names = {"learnspn": "LearnSPN", "learnspn_dbscan": "LearnSPN (DBSCAN)", "clusterarch": "clustering arch.",
             "dfn": "DFN", "cnn": "CNN"}
    return " ".join(filter(None, (names.get(structure, structure), weights)))


def failed_markdown(rows: list[dict[str, Any]]) -> str:
    """The failed cells, each with its reason (empty when every cell succeeded)."""
    failed = [r for r in rows if r["status"] != "ok"]
    if not failed:
        return ""
    lines = [f"Failed cells ({len(failed)} of {len(rows)}):", "", "| cell | model | preprocessing | reason |", "|---|---|---|---|"]
    for r in failed:
        reason = str(r["error"]).replace("|", "/").replace("\n", " ")
        lines.append(f"| {r['run']} | {_model_label(r['structure'], r['weights'])} | {r['preprocess']} | {reason} |")
    return "\n".join(lines)


def write_sweep_tables(sweep_dir: str | Path, out_dir: str | Path | None = None,
                       rows: list[dict[str, Any]] | None = None) -> list[Path]:
    """Write table2.md (with the failed cells and their reasons), table2.csv (every cell),
    table3.md and accuracy_vs_latency.png into ``out_dir`` (default: the sweep folder); returns the paths."""
    sweep_dir = Path(sweep_dir)
    out_dir = Path(out_dir) if out_dir is not None else sweep_dir
    rows = collect_runs(sweep_dir) if rows is None else rows
    out: list[Path] = []
    if not rows:
        return out
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / "table2.csv"
    with csv_path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    failed = failed_markdown(rows)
    (out_dir / "table2.md").write_text(table2_markdown(rows) + "\n" + (f"\n{failed}\n" if failed else ""))
    (out_dir / "table3.md").write_text(table3_markdown(rows) + "\n")
    scatter_plot(rows, out_dir / "accuracy_vs_latency.png")
    out += [csv_path, out_dir / "table2.md", out_dir / "table3.md", out_dir / "accuracy_vs_latency.png"]
    return out


try:  # the callback needs Hydra; the table functions do not
    from hydra.experimental.callback import Callback

    class SweepTablesCallback(Callback):
        """Hydra callback: write the sweep tables when a multirun ends."""

        def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
            for p in write_sweep_tables(config.hydra.sweep.dir):
                print(f"wrote {p}")

except ImportError:  # pragma: no cover
    pass
