"""The ablation study: which differences between the paper's text and the original code change its conclusions?

    python experiments/ablation.py [--quick] [--agents 100] [--backend local|dask] [--scheduler ADDRESS] ...

A sweep preset (torchtool/ablation.py): from the icdl2016 profile, each field of the profile table flipped one at a
time to its paper value, and the reverse from the paper profile; plus the DMP variants of model.md §7 on icdl2016; all
five conditions at the paper's experience levels. The sweep is resumable like experiments/sweep.py (the same
command runs only what is missing). Writes into --out, beside the sweep's merged tables: ablation_success.csv
(change in success per cell, condition, level and problem with 95 % intervals), ablation_findings.csv (the paper's
qualitative findings per cell), ablation_waves.csv, ablation_tool_use.csv (phase-1 tool use), claims.csv and
claims.md (the paper's claims per cell), ablation.md (the report), ablation.png (the figure), sweep.toml (the preset
as run) and manifest.json. --report FOLDER writes the report files again from a finished folder. The full default is
sized for a cluster; its cost is printed first.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from _common import (
    Parser,
    add_sweep_arguments,
    agents_per_condition,
    check_sweep_arguments,
    check_sweep_fits,
    execute_sweep,
    experience_levels,
    held_folder,
    positive_int,
    provenance,
    write_csv,
    write_json,
    write_text,
)

from torchtool import ablation, claims, plots, sweep, sweep_plan
from torchtool.config import Profile

QUICK = {"agents": 4, "experience": [100, 300], "attempts": 20, "shard_agents": 4}


def build_parser() -> Parser:
    parser = Parser(prog="ablation.py", description=__doc__.splitlines()[0])
    parser.add_agents(QUICK["agents"], unit="condition and cell")
    parser.add_experience(QUICK["experience"])
    parser.add_conditions()
    parser.add_argument(
        "--shard-agents",
        type=positive_int,
        default=None,
        help=f"agents per shard (default: {sweep_plan.COUNT_DEFAULTS['shard_agents']}; {QUICK['shard_agents']} with "
        "--quick)",
    )
    parser.add_seed()
    parser.add_output(None, shown="results/ablation, results/ablation-quick", overwrite=False)
    parser.add_quick(QUICK)
    add_sweep_arguments(parser)
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        metavar="FOLDER",
        help="only write the report of a complete sweep folder that has reference cells (e.g. of "
        "experiments/sweeps/dmp_variants.toml), into that folder",
    )
    return parser


def sweep_file(args) -> str:
    """The ablation as a sweep file (written into --out: ``python experiments/sweep.py`` runs the same shards)."""
    lines = [
        'preset = "ablation"',
        f"conditions = {json.dumps([c.value for c in args.conditions])}",
        f"agents = {args.agents}",
        f"experience = {list(args.experience)}",
        f"shard_agents = {args.shard_agents}",
        f"seed = {args.seed}",
        "interests_every = 100",
    ]
    if args.quick:
        lines += ["", "[set]", f'"protocol.attempts" = {QUICK["attempts"]}']
    return "\n".join(lines) + "\n"


def _interval(row, low="low", high="high", value="change") -> str:
    return f"{row[value]:+.2f} [{row[low]:+.2f}, {row[high]:+.2f}]" + (" *" if row.get("significant") else "")


def problem_order(plan: dict) -> list[str]:
    """The problems' names in the order the agents meet them, as every cell of the plan has them (the waves,
    Chen & Siegler's measure and C2 depend on the order: not the alphabet's)."""
    orders = {tuple(p["name"] for p in cell["config"]["protocol"]["problems"]) for cell in plan["cells"]}
    if len(orders) != 1:
        raise ValueError(f"the cells meet the problems in different orders ({sorted(orders)}): report them apart")
    return list(orders.pop())


def report(out: Path) -> str:
    """The analysis of a complete sweep folder with reference cells: tables, figure and the Markdown report."""
    plan = json.loads((out / sweep.PLAN).read_text())
    phase2 = pd.read_parquet(out / "phase2.parquet")
    attempts = pd.read_parquet(out / "attempts.parquet")
    phase1 = pd.read_parquet(out / "phase1.parquet")
    cells = pd.read_csv(out / "cells.csv")
    problems = problem_order(plan)
    top = int(phase2["experience"].max())
    changes = ablation.success_changes(phase2, cells)
    found = ablation.findings(phase2, attempts, problems).merge(cells[["cell", "variant"]], on="cell")
    waves = ablation.waves_changes(attempts, phase2, cells, problems).merge(cells[["cell", "variant"]], on="cell")
    tools = ablation.tool_use(phase1).merge(cells[["cell", "variant"]], on="cell")
    write_csv(changes, out / "ablation_success.csv")
    write_csv(found, out / "ablation_findings.csv")
    write_csv(waves, out / "ablation_waves.csv")
    write_csv(tools, out / "ablation_tool_use.csv")
    plots.save_figure(plots.ablation_figure(changes, top), out / "ablation.png")
    interests = pd.read_parquet(out / "interests.parquet")
    verdicts = claims.report(phase2, attempts, interests, problems, by="variant")
    claims.write_report(
        verdicts,
        out,
        f"Per sweep cell: {plan['agents']} agents per condition, experience levels {plan['experience']}, root seed "
        f"{plan['seed']}.",
    )

    lines = [
        "# Ablation of the paper-vs-code differences\n",
        f"{plan['agents']} agents per condition and cell, experience levels {plan['experience']}, root seed "
        f"{plan['seed']}. Changes are against the cell's profile reference, with 95 % Newcombe intervals; * where the "
        "interval excludes 0. Figure: ablation.png. All numbers: ablation_*.csv.\n",
        f"## Change in success rate at experience {top}\n",
    ]
    at_top = changes[(changes["experience"] == top) & (changes["cell"] != changes["reference"])]
    table = at_top.pivot_table(index=["cell", "variant", "condition"], columns="problem", values="change").round(3)
    shown = []
    for (cell, variant, cond), _ in table.iterrows():
        row = {"variant": variant, "condition": cond}
        for problem in problems:
            match = at_top[(at_top["cell"] == cell) & (at_top["condition"] == cond) & (at_top["problem"] == problem)]
            row[problem] = _interval(match.iloc[0]) if len(match) else ""
        shown.append(row)
    lines.append(_markdown(pd.DataFrame(shown)))
    lines.append("\n## The paper's claims, per cell (claims.md, claims.csv)\n")
    lines.append(claims.RULE + "\n")
    lines.append(_markdown(claims.verdict_matrix(verdicts).rename(columns={"group": "variant"})))
    lines.append("\n## The paper's qualitative findings, per cell (point estimates)\n")
    lines += [f"- `{name}`: {text}" for name, text in ablation.FINDINGS]
    lines.append("")
    columns = ["variant", *(name for name, _ in ablation.FINDINGS)]
    lines.append(_markdown(found[columns].replace({True: "yes", False: "no", None: "n/a"})))
    lines.append(f"\n## Overlapping waves at experience {top}: fraction of hand outcomes after the first success\n")
    order = list(cells.sort_values("cell")["variant"])
    conditions = list(dict.fromkeys(waves["condition"]))
    for column, title in (
        ("after_hand", ""),
        ("after_change", "\nChange against the reference (blank where a pool is empty; before the first success: "
         "ablation_waves.csv):\n"),
    ):  # fmt: skip
        if title:
            lines.append(title)
        pivot = waves.pivot(index="variant", columns="condition", values=column).reindex(order)[conditions]
        lines.append(_markdown(pivot.round(3).reset_index()))
    lines.append("\n## The DMP variants beside the reference profile (the published-vs-code gap)\n")
    dmp_cells = cells[
        (cells["profile"] == ablation.DMP_BASE.value) & (cells["reference"] | cells["values"].str.contains("env.dmp"))
    ]
    rates = (
        phase2[(phase2["experience"] == top) & phase2["cell"].isin(dmp_cells["cell"])]
        .groupby(["cell", "condition"])["success"]
        .mean()
        .unstack()
        .round(3)
    )
    tool = tools[tools["cell"].isin(dmp_cells["cell"])].groupby("cell")[["stick_grasped", "toy_moved_by_stick"]].mean()
    summary = dmp_cells[["cell", "variant"]].set_index("cell").join(rates).join(tool.round(4)).reset_index(drop=True)
    lines.append(
        f"Success at experience {top} (pooled over problems A, B, C) per condition, and phase-1 tool use (mean "
        "fraction of movements with the stick grasped / with the toy moved by the stick, all conditions):\n"
    )
    lines.append(_markdown(summary))
    return "\n".join(lines) + "\n"


def _markdown(frame: pd.DataFrame) -> str:
    from torchtool.metrics import markdown

    return markdown(frame.astype(object).where(frame.notna(), np.nan))


def _report_only(parser: Parser, args) -> int:
    """``--report FOLDER``: the report of a finished sweep folder, written into it while it is held."""
    given = [
        f"--{name.replace('_', '-')}"
        for name, value in vars(args).items()
        if name != "report" and value != parser.get_default(name)
    ]
    if given:
        parser.error(
            "--report: writes the report of a finished sweep folder into that folder and takes no other option, got "
            + ", ".join(given)
        )
    if not args.report.is_dir():
        parser.error(f"--report: {args.report} is not a folder (a finished ablation sweep's --out)")
    folder = args.report
    with held_folder(parser, folder, "--report"):  # no sweep writes into it meanwhile
        needed = (sweep.PLAN, "cells.csv", "phase1.parquet", "phase2.parquet", "attempts.parquet", "interests.parquet")
        missing = [name for name in needed if not (folder / name).exists()]
        if missing:
            parser.error(f"--report: {folder} is not a complete sweep folder (no {', '.join(missing)})")
        cells = pd.read_csv(folder / "cells.csv")
        if not cells["reference"].any():
            parser.error(f"--report: {folder} has no reference cell (a cell equal to its base profile)")
        try:
            text = report(folder)
        except ValueError as error:
            parser.error(f"--report: {error}")
        write_text(text, folder / "ablation.md")
    print(f"ablation: report {folder / 'ablation.md'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.report is not None:
        return _report_only(parser, args)
    check_sweep_arguments(parser, args)
    args.agents = agents_per_condition(args, QUICK["agents"])
    args.experience = experience_levels(args, QUICK["experience"])
    args.shard_agents = args.shard_agents or (
        QUICK["shard_agents"] if args.quick else sweep_plan.COUNT_DEFAULTS["shard_agents"]
    )
    out = args.out or Path("results/ablation-quick" if args.quick else "results/ablation")
    text = sweep_file(args)
    spec = sweep_plan.parse(text, "ablation preset")
    check_sweep_fits(parser, spec, args)  # --agents, --experience and --shard-agents make its sizes
    grid = sweep_plan.cells(spec)
    print(
        f"ablation: {len(grid)} cells ({sum(1 for c in grid if not c.values)} references, "
        f"{sum(1 for c in grid if c.values and 'DMP' not in c.name)} flips, "
        f"{sum(1 for c in grid if 'DMP' in c.name)} DMP variants); {sweep.describe_cost(spec)}; output {out}",
        flush=True,
    )
    if args.dry_run:
        return 0
    with held_folder(parser, out) as lock:  # the sweep file, the shards, the report and the manifest
        try:
            sweep.check_plan(spec, out)  # before the sweep file: a folder of another sweep keeps its own
        except sweep_plan.SweepError as error:
            parser.error(str(error))
        write_text(text, out / "sweep.toml")
        start = time.perf_counter()
        result, status = execute_sweep("ablation", spec, out, args, lock)
        if result is None or status != 0:
            return status
        write_text(report(out), out / "ablation.md")
        wall = time.perf_counter() - start
        write_json(
            {
                **provenance("ablation.py", argv),
                "sweep_file": text,
                "profiles": [p.value for p in Profile],
                "cost": sweep.cost(spec),
                "this_call": {"skipped": result.skipped, "ran": len(result.ran)},
                "wall_seconds_this_call": round(wall, 1),
            },
            out / "manifest.json",
        )
        print(f"ablation: done in {wall / 60:.1f} min; report {out / 'ablation.md'}", flush=True)
        return 0


if __name__ == "__main__":
    sys.exit(main())
