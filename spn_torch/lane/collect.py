"""Rebuild Table 2 and Table 3 from any sweep folder: ``python -m spn_torch.lane.collect SWEEP_DIR``.

Reads the cells of the folder at any depth, wherever they ran (joblib on this machine, a Slurm
job array or ``submitit_local`` through hydra-submitit-launcher, Ray), prints Table 2 and the
failed cells with their reasons, and writes ``table2.md``, ``table2.csv`` (every cell, its status,
reason, overrides and job id), ``table3.md`` and ``accuracy_vs_latency.png`` into SWEEP_DIR (or
``--out``). Exit status: 0 when the tables were written (``--strict``: 1 if any cell failed),
2 when the folder does not exist or holds no cell. docs/cluster.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from spn_torch.lane.reports import collect_runs, failed_markdown, table2_markdown, write_sweep_tables


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m spn_torch.lane.collect", description=__doc__.splitlines()[0])
    ap.add_argument("sweep_dir", type=Path, help="a sweep folder (multirun/DAY/TIME) or any folder above cells")
    ap.add_argument("--out", type=Path, default=None, help="where the tables go (default: SWEEP_DIR)")
    ap.add_argument("--strict", action="store_true", help="exit with status 1 when any cell failed")
    args = ap.parse_args(argv)
    if not args.sweep_dir.is_dir():
        print(f"collect: {args.sweep_dir} is not a folder", file=sys.stderr)
        return 2
    rows = collect_runs(args.sweep_dir)
    if not rows:
        print(f"collect: no sweep cells under {args.sweep_dir} (a cell is a folder with metrics.json or .hydra/)",
              file=sys.stderr)
        return 2
    failed = sum(r["status"] != "ok" for r in rows)
    print(table2_markdown(rows))
    if failed:
        print("\n" + failed_markdown(rows))
    print(f"\n{len(rows)} cells, {len(rows) - failed} ok, {failed} failed")
    for path in write_sweep_tables(args.sweep_dir, args.out, rows=rows):
        print(f"wrote {path}")
    return 1 if (args.strict and failed) else 0


if __name__ == "__main__":
    sys.exit(main())
