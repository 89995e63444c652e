"""``python -m deploy.convert SESSION... --out DIR``: recordings -> the Moraes-Salvatore npy format.

Writes ``{train,valid,test}_data.npy`` (uint8 ``(n, 10800)``: 45x80x3 BGR rows flattened
row-major) and ``{train,valid,test}_labels.npy`` (int64 ``(n,)``: 0 = UP, 1 = LEFT,
2 = RIGHT). The split is chronological per session (first ``train`` share, then valid, then
test), so near-duplicate neighbouring frames do not leak across splits; ``--shuffle`` mixes
frames first. Each file is written atomically.
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np

from deploy.catalog import read_catalog, write_atomic
from deploy.spec import ROW_LENGTH


def split_indices(n: int, fractions: tuple[float, float, float], rng: np.random.Generator | None) -> list[np.ndarray]:
    """Index arrays for train/valid/test of ``n`` frames (chronological unless ``rng``)."""
    order = rng.permutation(n) if rng is not None else np.arange(n)
    total = sum(fractions)
    a = int(round(n * fractions[0] / total))
    b = a + int(round(n * fractions[1] / total))
    return [order[:a], order[a:b], order[b:]]


def convert(sessions: list[Path], out: Path, fractions=(0.8, 0.1, 0.1), shuffle: bool = False, seed: int = 0) -> dict:
    """Convert ``sessions`` into ``out``; returns ``{split: count}`` and prints each read report."""
    rng = np.random.default_rng(seed) if shuffle else None
    parts: dict[str, list] = {"train": [], "valid": [], "test": []}
    for session in sessions:
        frames, labels, report = read_catalog(session)
        print(report, file=sys.stderr)
        for name, idx in zip(parts, split_indices(len(labels), fractions, rng)):
            parts[name].append((frames[idx].reshape(len(idx), ROW_LENGTH), labels[idx]))
    out.mkdir(parents=True, exist_ok=True)
    counts = {}
    for name, chunks in parts.items():
        data = np.concatenate([c[0] for c in chunks]) if chunks else np.zeros((0, ROW_LENGTH), np.uint8)
        labels = np.concatenate([c[1] for c in chunks]) if chunks else np.zeros(0, np.int64)
        for suffix, arr in (("data", data.astype(np.uint8)), ("labels", labels.astype(np.int64))):
            buf = io.BytesIO()
            np.save(buf, arr)
            write_atomic(out / f"{name}_{suffix}.npy", buf.getvalue())
        counts[name] = int(labels.shape[0])
    return counts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.convert", description=__doc__)
    p.add_argument("sessions", nargs="+", type=Path, help="recording session folders (with catalog.jsonl)")
    p.add_argument("--out", type=Path, required=True, help="output folder for the .npy files")
    p.add_argument("--split", default="0.8,0.1,0.1", help="train,valid,test fractions (default: 0.8,0.1,0.1)")
    p.add_argument("--shuffle", action="store_true", help="shuffle frames before splitting")
    p.add_argument("--seed", type=int, default=0, help="shuffle seed (default: 0)")
    args = p.parse_args(argv)
    fractions = tuple(float(v) for v in args.split.split(","))
    if len(fractions) != 3 or min(fractions) < 0 or sum(fractions) <= 0:
        p.error(f"--split needs three non-negative fractions, got {args.split!r}")
    counts = convert(args.sessions, args.out, fractions, args.shuffle, args.seed)
    print(f"wrote {args.out}: {counts}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
