"""Training at the full data set's size (issue 15, item 3): render, write npy, run the main job.

    python benchmarks/bench_scale.py [--frames 56172] [--test-frames 5000] [--out bench_scale_out]
        [--set augment.copies=0 --set structure=learnspn ...] [--reuse] [--chunk 2000]

1. **render** (a child process): ``--frames`` training and ``--test-frames`` test frames from the
   project's renderer (:func:`spn_torch.lane.render.make_dataset`, the default config's
   ``data.world`` and ``data.tracks``), in chunks of ``--chunk`` frames (each chunk its own
   seed, so its own ``tracks`` procedural tracks; test seeds are disjoint from training seeds),
   written straight into a preallocated ``np.lib.format.open_memmap`` file, so the frames are
   never held twice; the test split goes through :func:`spn_torch.lane.data.write_npy_dataset`.
   The folder ``<out>/data_<frames>_<test-frames>`` is the npy layout of docs/data.md and is read
   back with :func:`~spn_torch.lane.data.load_npy_split` (checks shape, dtype, labels).
   ``--reuse`` keeps a folder whose ``render.json`` says it holds the same counts, chunk and seed.
2. **train** (a child process): the main job, :func:`spn_torch.lane.pipeline.run`, with the default
   config composed by Hydra's compose API plus ``data=npy data.dir=<folder> data.n_train=null
   data.n_test=null`` and the ``--set`` overrides (applied last, so they win), into
   ``<out>/run_<frames>_<tag>``.
3. **report**: seconds per stage (``metrics.json``: data, preprocess, structure, compile, weights,
   the rest = calibration + export + latency + closed loop), the peak resident memory of each
   child (``resource.getrusage(RUSAGE_SELF).ru_maxrss`` taken in the child at its end, and
   ``RUSAGE_CHILDREN`` for processes it started), edges, sum nodes, test accuracy and ms/frame;
   the CPU seconds of the train child (``ru_utime + ru_stime``: on a shared machine wall time
   overstates the work), the weight learning's stop reason, kept epoch and rows trained;
   one markdown row is printed and appended to ``<out>/scale.md``.

Run it with ``nice`` and ``timeout`` on a shared machine; a child killed by the timeout or the OOM
killer is reported with its exit status (the row says ``failed``), the rendered data stay.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

HEADER = ("| date | frames (train/test) | overrides | data s | preprocess s | structure s | compile s | weights s "
          "| rest s | total s | CPU s (train) | weights stop (best epoch, rows) | peak MB (train) | peak MB (render) | edges | sum nodes | accuracy | ms/frame | status |")
RULE = "|" + "---|" * (HEADER.count("|") - 1)


def _compose(overrides: Sequence[str]) -> dict:
    """The resolved default config (``configs/config.yaml``) with ``overrides``, as a plain dict."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(REPO / "configs"), version_base=None):
        return OmegaConf.to_container(compose("config", overrides=list(overrides)), resolve=True)


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process so far."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return round(ru.ru_utime + ru.ru_stime, 1)


def _peak_mb() -> dict[str, float]:
    """Peak resident set of this process and of its waited-for children, MB (Linux: ru_maxrss in KiB)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return {"peak_mb": round(own, 1), "children_peak_mb": round(kids, 1)}


def data_folder(out: Path, frames: int, test_frames: int) -> Path:
    return out / f"data_{frames}_{test_frames}"


def render(folder: Path, frames: int, test_frames: int, chunk: int, seed: int) -> dict[str, Any]:
    """Render both splits into ``folder`` (npy layout); returns what ``render.json`` records."""
    import numpy as np

    from deploy.spec import ROW_LENGTH
    from spn_torch.lane.data import load_npy_split, write_npy_dataset
    from spn_torch.lane.render import make_dataset

    data_cfg = _compose([])["data"]  # the default synthetic data's world and track count
    world, tracks = data_cfg["world"], int(data_cfg["tracks"])
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def chunks(n: int, split_seed: int):
        for j, start in enumerate(range(0, n, chunk)):
            m = min(chunk, n - start)
            f, y = make_dataset(m, seed=split_seed + j, n_tracks=tracks, world=world)
            yield start, m, f, y

    tmp = folder / "train_data.npy.part"
    arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=(frames, ROW_LENGTH))
    labels = np.empty(frames, np.uint8)
    for start, m, f, y in chunks(frames, 1_000_000 * (seed + 1)):
        arr[start : start + m] = f.reshape(m, ROW_LENGTH)
        labels[start : start + m] = y
        print(f"render: train {start + m}/{frames} ({time.perf_counter() - t0:.0f} s)", flush=True)
    arr.flush()
    del arr
    np.save(folder / "train_labels.npy", labels)
    tmp.replace(folder / "train_data.npy")
    test = np.empty((test_frames, ROW_LENGTH), np.uint8)
    test_labels = np.empty(test_frames, np.int64)
    for start, m, f, y in chunks(test_frames, 1_000_000 * (seed + 1) + 500_000):
        test[start : start + m] = f.reshape(m, ROW_LENGTH)
        test_labels[start : start + m] = y
    write_npy_dataset(folder, {"test": (test, test_labels)})
    seconds = time.perf_counter() - t0
    tr, trl = load_npy_split(folder, "train")  # the loader's own checks on what was written
    te, tel = load_npy_split(folder, "test")
    info = {"frames": frames, "test_frames": test_frames, "chunk": chunk, "seed": seed, "tracks_per_chunk": tracks,
            "render_seconds": round(seconds, 1), "train_class_counts": np.bincount(trl, minlength=3).tolist(),
            "test_class_counts": np.bincount(tel, minlength=3).tolist(), **_peak_mb()}
    assert tr.shape[0] == frames and te.shape[0] == test_frames
    (folder / "render.json").write_text(json.dumps(info, indent=2))
    return info


def train(folder: Path, run_dir: Path, overrides: Sequence[str]) -> dict[str, Any]:
    """The main job on the npy folder; returns metrics.json's figures plus the peak memory."""
    from spn_torch.lane.pipeline import run

    cfg = _compose(["data=npy", f"data.dir={folder}", "data.n_train=null", "data.n_test=null",
                    "progress=false", *overrides])
    m = run(cfg, run_dir)
    keys = ("data_seconds", "preprocess_seconds", "structure_seconds", "compile_seconds", "weight_seconds",
            "total_seconds", "edges", "sum_nodes", "accuracy", "validation_accuracy", "train_accuracy", "ms_per_frame")
    out = {k: m.get(k) for k in keys}
    out["n_train_augmented"] = (m.get("augment") or {}).get("n_train_augmented")
    hist = m.get("weight_history") or {}
    out["weights_stopped"], out["best_epoch"] = hist.get("stopped"), hist.get("best_epoch")
    out["weight_rows"] = sum(hist.get("rows") or [])
    out["cpu_seconds"] = _cpu_seconds()  # the whole child, all threads (the machine may be shared)
    out.update(_peak_mb())
    return out


def _child(args: list[str], timeout: float | None) -> tuple[int, dict | None, float]:
    """Run this script's subcommand in a child; ``(exit status, its json result, wall seconds)``."""
    t0 = time.perf_counter()
    res_file = Path(args[args.index("--result") + 1])
    res_file.parent.mkdir(parents=True, exist_ok=True)
    res_file.unlink(missing_ok=True)
    try:
        rc = subprocess.run([sys.executable, __file__, *args], timeout=timeout).returncode
    except subprocess.TimeoutExpired:
        rc = 124
    wall = time.perf_counter() - t0
    result = json.loads(res_file.read_text()) if res_file.is_file() else None
    return rc, result, wall


def _fmt(v: Any, digits: int = 1) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def row(date: str, frames: int, test_frames: int, overrides: Sequence[str], t: dict | None,
        r: dict | None, status: str) -> str:
    t = t or {}
    stages = ("data_seconds", "preprocess_seconds", "structure_seconds", "compile_seconds", "weight_seconds")
    rest = (t["total_seconds"] - sum(t[k] or 0.0 for k in stages)) if t.get("total_seconds") is not None else None
    peak_train = max(t.get("peak_mb", 0), t.get("children_peak_mb", 0)) if t else None
    peak_render = max(r.get("peak_mb", 0), r.get("children_peak_mb", 0)) if r and "peak_mb" in r else None
    cells = [date, f"{frames}/{test_frames}", "`" + " ".join(overrides) + "`" if overrides else "(default)",
             *(_fmt(t.get(k)) for k in stages), _fmt(rest), _fmt(t.get("total_seconds")), _fmt(t.get("cpu_seconds")),
             f"{t['weights_stopped']} ({t.get('best_epoch')}, {t.get('weight_rows')})" if t.get("weights_stopped") else "-",
             _fmt(peak_train, 0),
             _fmt(peak_render, 0), _fmt(t.get("edges")), _fmt(t.get("sum_nodes")), _fmt(t.get("accuracy"), 3),
             _fmt(t.get("ms_per_frame"), 3), status]
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=56172, help="training frames (the Moraes-Salvatore set's size)")
    p.add_argument("--test-frames", type=int, default=5000)
    p.add_argument("--out", type=Path, default=Path("bench_scale_out"))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a Hydra override of the main job (repeatable), e.g. --set augment.copies=0")
    p.add_argument("--reuse", action="store_true", help="keep rendered frames of the same counts and seed")
    p.add_argument("--render-only", action="store_true")
    p.add_argument("--chunk", type=int, default=2000, help="frames rendered per make_dataset call")
    p.add_argument("--seed", type=int, default=0, help="render seed")
    p.add_argument("--tag", default=None, help="run folder suffix (default: from the overrides)")
    p.add_argument("--timeout", type=float, default=None, help="seconds per child (render, train)")
    # internal: the child processes
    p.add_argument("--stage", choices=("render", "train"), help=argparse.SUPPRESS)
    p.add_argument("--result", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--run-dir", type=Path, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.frames < 1 or a.test_frames < 1 or a.chunk < 1:
        p.error("--frames, --test-frames and --chunk must be >= 1")
    out = a.out.resolve()
    folder = data_folder(out, a.frames, a.test_frames)
    if a.stage == "render":
        a.result.write_text(json.dumps(render(folder, a.frames, a.test_frames, a.chunk, a.seed)))
        return
    if a.stage == "train":
        a.result.write_text(json.dumps(train(folder, a.run_dir, a.set)))
        return

    out.mkdir(parents=True, exist_ok=True)
    date = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    meta = folder / "render.json"
    r = json.loads(meta.read_text()) if a.reuse and meta.is_file() else None
    if r is not None and (r["frames"], r["test_frames"], r["seed"], r["chunk"]) != (a.frames, a.test_frames, a.seed, a.chunk):
        r = None
    status = "ok"
    if r is None:
        rc, r, wall = _child(["--stage", "render", "--frames", str(a.frames), "--test-frames", str(a.test_frames),
                              "--out", str(out), "--chunk", str(a.chunk), "--seed", str(a.seed),
                              "--result", str(folder / "render_result.json")], a.timeout)
        print(f"render: exit {rc}, {wall:.0f} s, {r}", flush=True)
        if rc != 0:
            status = f"render failed (exit {rc})"
    else:
        print(f"render: reusing {folder} ({r['render_seconds']} s when rendered)", flush=True)
        r = {k: v for k, v in r.items() if k != "peak_mb" and k != "children_peak_mb"}  # not this invocation's
    t = None
    if status == "ok" and not a.render_only:
        tag = a.tag or ("_".join(s.replace("=", "-").replace("/", "-") for s in a.set) or "default")
        run_dir = out / f"run_{a.frames}_{tag}"
        rc, t, wall = _child(["--stage", "train", "--frames", str(a.frames), "--test-frames", str(a.test_frames),
                              "--out", str(out), "--run-dir", str(run_dir), "--result", str(run_dir / "bench_result.json"),
                              *(x for s in a.set for x in ("--set", s))], a.timeout)
        print(f"train: exit {rc}, {wall:.0f} s wall, run folder {run_dir}", flush=True)
        if rc != 0:
            status = f"train failed (exit {rc}, {wall:.0f} s)"
    if a.render_only and status == "ok":
        status = "rendered only"
    line = row(date, a.frames, a.test_frames, a.set, t, r, status)
    table = out / "scale.md"
    if not table.is_file():
        table.write_text(f"machine: {platform.node()} ({os.cpu_count()} cores), python {platform.python_version()}\n\n"
                         f"{HEADER}\n{RULE}\n")
    with table.open("a") as fh:
        fh.write(line + "\n")
    print(HEADER, RULE, line, sep="\n")
    if t:
        print(json.dumps(t, indent=1))


if __name__ == "__main__":
    main()
