"""Run a sweep described in a TOML file: its shards on a local process pool or a Dask cluster, then merged tables.

    python experiments/sweep.py SWEEP.toml [--out results/sweep/NAME] [--backend local|dask] [--workers N]
                                [--scheduler tcp://host:8786]

The sweep file names a base profile, the fields to vary and their values (or preset = "ablation"), the conditions,
the agents per cell and the experience levels (format: torchtool/sweep_plan.py; examples in experiments/sweeps/).
Each shard (a group of agents of one condition in one cell) is one batched process writing its own tables; a shard
whose complete outputs exist is skipped, so after a crash, a killed worker or a lost node the same command runs only
what is missing. When every shard is complete, writes into --out: phase1.parquet, phase2.parquet, attempts.parquet,
interests.parquet, summary.csv, summary.md (cell, name and swept fields as columns), cells.csv and manifest.json.
Exit status 0 when the sweep is complete, 1 when shards failed (listed in failed.json; run again to retry them).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from _common import (
    Parser,
    add_sweep_arguments,
    check_sweep_arguments,
    check_sweep_fits,
    execute_sweep,
    held_folder,
    provenance,
    write_json,
)

from torchtool import sweep, sweep_plan
from torchtool.shard import MARKER, folder


def build_parser() -> Parser:
    parser = Parser(prog="sweep.py", description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="the sweep file (TOML)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: results/sweep/<file name>)")
    add_sweep_arguments(parser)
    return parser


def measured(out: Path, keys: list[str]) -> dict:
    """Shard seconds recorded by the shards this call ran."""
    seconds = []
    for key in keys:
        try:
            seconds.append(json.loads((folder(out, key) / MARKER).read_text())["seconds"])
        except (OSError, ValueError, KeyError):
            pass
    return {"shards": len(seconds), "shard_seconds": round(sum(seconds), 1)}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_sweep_arguments(parser, args)
    try:
        spec = sweep_plan.load(args.sweep)
    except sweep_plan.SweepError as error:
        print(f"sweep.py: error: {error}", file=sys.stderr)
        return 2
    check_sweep_fits(parser, spec, args)
    out = args.out if args.out is not None else Path("results/sweep") / args.sweep.stem
    print(f"sweep {args.sweep}: {sweep.describe_cost(spec)}; output {out}", flush=True)
    if args.dry_run:
        return 0
    with held_folder(parser, out) as lock:  # the shards, the merged tables and the manifest
        return run(spec, out, args, argv, lock, source=args.sweep.read_text())


def run(spec: sweep_plan.SweepSpec, out: Path, args, argv, lock, source: str | None = None) -> int:
    """Execute the sweep in ``out`` (held: ``lock``) and write its manifest; the exit status (0 complete, 1 shards
    failed, 2 unusable)."""
    start = time.perf_counter()
    report, status = execute_sweep("sweep", spec, out, args, lock)
    if report is None or status != 0:
        return status
    wall = time.perf_counter() - start
    ran = measured(out, report.ran)
    manifest = {
        **provenance("sweep.py", argv),
        "sweep_file": source,
        "cost": sweep.cost(spec),
        "backend": args.backend,
        "workers": args.workers,
        "wall_seconds_this_call": round(wall, 1),
        "this_call": {"skipped": report.skipped, "ran": len(report.ran), **ran},
        "outputs": [f"{name}.parquet" for name in sweep.SORT] + ["summary.csv", "summary.md", "cells.csv"],
    }
    write_json(manifest, out / "manifest.json")
    print(f"sweep: complete; merged tables in {out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
