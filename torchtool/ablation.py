"""The ablation study of the differences between the paper's text and the original code (model.md §5, §7).

* :func:`variants` — the grid: both profiles' references; every field of
  :data:`~torchtool.config.PROFILE_DIFFERENCES` flipped one at a time to the other profile's value, from both
  profiles; and the DMP variants of model.md §7 (:data:`DMP_VARIANTS`) on the ``icdl2016`` profile.
* :func:`success_changes` — each cell's change in success rate against its profile's reference, per condition,
  experience level and problem, with 95 % Newcombe intervals of the difference.
* :func:`findings` — whether the paper's qualitative findings hold in each cell.
* :func:`waves_changes` — each cell's overlapping-waves measures beside its reference's.
* :func:`tool_use` — phase-1 tool use of each cell (stick grasped; toy moved with the stick).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from torchtool import metrics
from torchtool.config import PROFILE_DIFFERENCES, BasisLayout, Config, Profile, field_value


@dataclass(frozen=True)
class Variant:
    """One cell of the ablation: a base profile and the fields set on it (none for the reference)."""

    profile: Profile
    name: str
    values: tuple[tuple[str, object], ...]
    kind: str
    """``reference``, ``flip`` (one profile difference) or ``dmp`` (a motor-primitive variant)."""


DMP_VARIANTS: tuple[tuple[str, tuple[tuple[str, object], ...]], ...] = (
    ("DMP: current pydmps basis layout", (("env.dmp.basis_layout", BasisLayout.PYDMPS_CURRENT.value),)),
    (
        "DMP: centres over [0.4, 0.8], no goal scaling (author's later explauto)",
        (("env.dmp.basis_layout", BasisLayout.EXPLAUTO_LATE_2016.value), ("env.dmp.goal_scaled_forcing", False)),
    ),
    ("DMP: 2014 basis layout, no goal scaling", (("env.dmp.goal_scaled_forcing", False),)),
)
"""The motor-primitive variants of model.md §7, beside the 2014 layout the reference profiles use (the author's modified
DMP library is lost; these are the documented candidates). The 2017 layout (``BasisLayout.EXPLAUTO_2017``, after the
paper) is measured apart, by ``experiments/sweeps/gap_2017.toml``."""

DMP_BASE = Profile.ICDL2016
"""The DMP variants are run on the original code's profile: the published-vs-code gap is that profile's."""


def variants() -> list[Variant]:
    """The ablation grid: per profile (icdl2016, then paper) its reference and its flips; then the DMP variants."""
    result = []
    for base, other in ((Profile.ICDL2016, Profile.PAPER), (Profile.PAPER, Profile.ICDL2016)):
        result.append(Variant(base, f"{base.value} (reference)", (), "reference"))
        other_config = Config.for_profile(other)
        for path, row in PROFILE_DIFFERENCES:
            value = field_value(other_config, path)
            result.append(Variant(base, f"{base.value}, {path} as in {other.value} ({row})", ((path, value),), "flip"))
    for name, values in DMP_VARIANTS:
        result.append(Variant(DMP_BASE, f"{DMP_BASE.value}, {name}", values, "dmp"))
    return result


def reference_of(cells: pd.DataFrame) -> dict[int, int]:
    """For each cell index, the index of its profile's reference cell (the cell of that profile that sets nothing).

    ``cells`` is a sweep's cells.csv: columns cell, profile, variant, reference (bool), values.
    """
    references = cells[cells["reference"]].set_index("profile")["cell"].to_dict()
    return {int(row.cell): int(references[row.profile]) for row in cells.itertuples() if row.profile in references}


def newcombe_interval(k1, n1, k2, n2, z: float = 1.959964) -> tuple[np.ndarray, np.ndarray]:
    """The 95 % interval of p1 - p2 by Newcombe's hybrid score method (from the two Wilson intervals)."""
    p1, p2 = np.asarray(k1, float) / np.asarray(n1, float), np.asarray(k2, float) / np.asarray(n2, float)
    l1, u1 = metrics.wilson_interval(k1, n1, z)
    l2, u2 = metrics.wilson_interval(k2, n2, z)
    delta = p1 - p2
    low = delta - np.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2)
    high = delta + np.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)
    return low, high


def success_changes(phase2: pd.DataFrame, cells: pd.DataFrame) -> pd.DataFrame:
    """Each cell's success rates against its reference's, per (cell, condition, experience, problem).

    Columns: rate, reference_rate, and the difference ``change`` with a 95 % Newcombe interval (``low``, ``high``);
    ``significant`` where the interval excludes 0.
    """
    rates = (
        phase2.groupby(["cell", "condition", "experience", "problem"], sort=True)["success"]
        .agg(agents="size", successes="sum")
        .reset_index()
    )
    references = reference_of(cells)
    reference = rates.rename(columns={"cell": "reference", "agents": "ref_agents", "successes": "ref_successes"})
    table = rates.assign(reference=rates["cell"].map(references)).merge(
        reference, on=["reference", "condition", "experience", "problem"], how="left"
    )
    table["rate"] = table["successes"] / table["agents"]
    table["reference_rate"] = table["ref_successes"] / table["ref_agents"]
    table["change"] = table["rate"] - table["reference_rate"]
    table["low"], table["high"] = newcombe_interval(
        table["successes"], table["agents"], table["ref_successes"], table["ref_agents"]
    )
    table["significant"] = (table["low"] > 0) | (table["high"] < 0)
    return table.join(cells.set_index("cell")[["variant"]], on="cell")


FINDINGS = (
    ("rises_with_experience", "success rises with experience (pooled over conditions and problems)"),
    ("rises_a_to_c", "success rises from problem A to B to C (pooled, at the highest level)"),
    ("gc_lowest", "GC below each of MC, GI, MI, RANDOM (pooled over problems, at the highest level)"),
    ("mi_at_least_mc", "MI at least MC (pooled over problems, at the highest level)"),
    (
        "matching_keeps_both",
        "after their first tool use, matching-law conditions (MC, MI) keep using both strategies more than greedy "
        "ones (GC, GI): the mixing index min(q, 1 - q) of Chen & Siegler's proportion q of non-tool attempts after "
        "the first tool attempt (chosen strategy, highest level) is higher, on average over the two",
    ),
)
"""The paper's qualitative findings tested per cell: (column, statement)."""


def findings(phase2: pd.DataFrame, attempts: pd.DataFrame, problems: list[str]) -> pd.DataFrame:
    """Whether the paper's qualitative findings hold, one row per cell.

    Each of :data:`FINDINGS` as True / False (None where the cell lacks what it needs), with the figures behind it.
    These are point estimates: with few agents per cell they are noisy; read them with the intervals of
    :func:`success_changes`.
    """
    rows = []
    for cell, part in phase2.groupby("cell", sort=True):
        row: dict[str, object] = {"cell": int(cell)}
        top = part["experience"].max()
        by_level = part.groupby("experience")["success"].mean().sort_index()
        row["success_by_experience"] = " ".join(f"{v:.3f}" for v in by_level)
        row["rises_with_experience"] = (  # one level: nothing to compare
            bool(by_level.is_monotonic_increasing and by_level.iloc[-1] > by_level.iloc[0])
            if len(by_level) > 1
            else None
        )
        highest = part[part["experience"] == top]
        by_problem = highest.groupby("problem")["success"].mean().reindex(problems)
        row["success_by_problem"] = " ".join(f"{v:.3f}" for v in by_problem)
        row["rises_a_to_c"] = (  # one problem, or one not run at the highest level: nothing to compare
            bool(by_problem.is_monotonic_increasing and by_problem.iloc[-1] > by_problem.iloc[0])
            if len(problems) > 1 and not by_problem.isna().any()
            else None
        )
        by_condition = highest.groupby("condition")["success"].mean()
        row["success_by_condition"] = " ".join(f"{c} {v:.3f}" for c, v in by_condition.items())
        others = [c for c in ("MC", "GI", "MI", "RANDOM") if c in by_condition]
        row["gc_lowest"] = (
            bool(all(by_condition["GC"] < by_condition[c] for c in others)) if "GC" in by_condition and others else None
        )
        row["mi_at_least_mc"] = (
            bool(by_condition["MI"] >= by_condition["MC"]) if {"MI", "MC"} <= set(by_condition.index) else None
        )
        mine = attempts[(attempts["cell"] == cell) & (attempts["experience"] == top)]
        siegler = metrics.chen_siegler(mine, problems).set_index("condition")["chosen_non_tool"]
        mixing = np.minimum(siegler, 1 - siegler)  # 0: one strategy only; 0.5: both equally
        matching = [mixing.get(c, math.nan) for c in ("MC", "MI")]
        greedy = [mixing.get(c, math.nan) for c in ("GC", "GI")]
        row["non_tool_after_first_tool"] = " ".join(f"{c} {v:.3f}" for c, v in siegler.items())
        if np.isnan(matching).all() or np.isnan(greedy).all():
            row["matching_keeps_both"] = None
        else:
            row["matching_keeps_both"] = bool(np.nanmean(matching) > np.nanmean(greedy))
        rows.append(row)
    return pd.DataFrame(rows)


def waves_changes(attempts: pd.DataFrame, phase2: pd.DataFrame, cells: pd.DataFrame, problems: list[str]):
    """The overlapping-waves measures per (cell, condition) at the highest level, and their change.

    ``before_hand`` / ``after_hand``: the fraction of hand outcomes before / after the first solved problem (model.md
    §4.2); ``before_change`` / ``after_change``: the difference from the reference cell.
    """
    top = phase2["experience"].max()
    frames = []
    for cell, part in attempts[attempts["experience"] == top].groupby("cell", sort=True):
        solved = phase2[(phase2["cell"] == cell) & (phase2["experience"] == top)]
        frames.append(metrics.waves(part, solved, problems).assign(cell=int(cell)))
    table = pd.concat(frames, ignore_index=True)[["cell", "condition", "before_hand", "after_hand"]]
    references = reference_of(cells)
    reference = table.rename(
        columns={"cell": "reference", "before_hand": "ref_before_hand", "after_hand": "ref_after_hand"}
    )
    table = table.assign(reference=table["cell"].map(references)).merge(
        reference, on=["reference", "condition"], how="left"
    )
    table["before_change"] = table["before_hand"] - table["ref_before_hand"]
    table["after_change"] = table["after_hand"] - table["ref_after_hand"]
    return table


def tool_use(phase1: pd.DataFrame) -> pd.DataFrame:
    """Phase-1 tool use per (cell, condition) at the end of phase 1.

    The mean fraction of movements with the stick grasped, with the toy moved by the stick and by the hand.
    """
    top = phase1["experience"].max()
    last = phase1[phase1["experience"] == top]
    columns = ["stick_grasped", "toy_moved_by_stick", "toy_moved_by_hand"]
    return last.groupby(["cell", "condition"], sort=True)[columns].mean().reset_index()
