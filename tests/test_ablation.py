"""The ablation study: its grid, the interval of a difference, the findings on constructed data, and the script
end to end on a reduced --quick budget."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from test_experiments import SCRIPTS, _not_blank, _run, _script, run_main

from torchtool import ablation
from torchtool.config import PROFILE_DIFFERENCES, Profile


def test_the_grid_has_both_references_every_flip_both_ways_and_the_dmp_variants():
    grid = ablation.variants()
    assert [v.kind for v in grid].count("reference") == 2
    flips = [v for v in grid if v.kind == "flip"]
    assert len(flips) == 2 * len(PROFILE_DIFFERENCES)
    for profile in Profile:
        assert sorted(v.values[0][0] for v in flips if v.profile is profile) == sorted(
            p for p, _ in PROFILE_DIFFERENCES
        )
    dmp = [v for v in grid if v.kind == "dmp"]
    assert {v.profile for v in dmp} == {Profile.ICDL2016} and len(dmp) == 3
    assert ("env.dmp.goal_scaled_forcing", False) in dmp[1].values and dmp[1].values[0][1] == "explauto_late_2016"
    assert len({v.name for v in grid}) == len(grid)


def test_newcombe_interval_matches_the_published_example():
    # Newcombe (1998), Stat. Med. 17:873, Table II example (56/70 vs 48/80), method 10: 0.0524 to 0.3339
    low, high = ablation.newcombe_interval(56, 70, 48, 80)
    assert low == pytest.approx(0.0524, abs=5e-4) and high == pytest.approx(0.3339, abs=5e-4)
    low, high = ablation.newcombe_interval(0, 10, 0, 10)
    assert low < 0 < high


CELLS = pd.DataFrame(
    {
        "cell": [0, 1],
        "profile": ["icdl2016", "icdl2016"],
        "variant": ["icdl2016 (reference)", "icdl2016, x"],
        "reference": [True, False],
        "values": ["{}", '{"x": 1}'],
    }
)


def _phase2(success_by_cell: dict[int, dict[tuple[str, int, str], list[bool]]]) -> pd.DataFrame:
    rows = []
    for cell, table in success_by_cell.items():
        for (condition, experience, problem), outcomes in table.items():
            for seed, success in enumerate(outcomes):
                rows.append(
                    {"cell": cell, "condition": condition, "experience": experience, "problem": problem,
                     "seed": seed, "agent": seed, "profile": "icdl2016", "success": success}
                )  # fmt: skip
    return pd.DataFrame(rows)


def test_success_changes_against_the_reference():
    phase2 = _phase2(
        {
            0: {("GC", 10, "A"): [True, False, False, False]},
            1: {("GC", 10, "A"): [True, True, True, False]},
        }
    )
    changes = ablation.success_changes(phase2, CELLS).set_index("cell")
    assert changes.loc[1, "change"] == pytest.approx(0.5) and changes.loc[0, "change"] == 0.0
    low, high = ablation.newcombe_interval(3, 4, 1, 4)
    assert changes.loc[1, "low"] == pytest.approx(low) and changes.loc[1, "high"] == pytest.approx(high)
    assert changes.loc[1, "variant"] == "icdl2016, x" and not changes.loc[1, "significant"]


def _attempts(cell: int, chosen_by_condition: dict[str, list[str]], experience: int) -> pd.DataFrame:
    rows = []
    for condition, chosen in chosen_by_condition.items():
        for attempt, strategy in enumerate(chosen):
            rows.append(
                {"cell": cell, "profile": "icdl2016", "condition": condition, "experience": experience, "seed": 0,
                 "agent": 0, "problem": "A", "attempt": attempt, "chosen": strategy, "outcome": strategy}
            )  # fmt: skip
    return pd.DataFrame(rows)


def test_findings_hold_and_fail_as_constructed():
    def outcomes(rate: float, n: int = 20) -> list[bool]:
        return [i < round(rate * n) for i in range(n)]

    good, bad = {}, {}
    for condition, rate in {"GC": 0.1, "MC": 0.4, "GI": 0.3, "MI": 0.5, "RANDOM": 0.3}.items():
        for problem, bonus in (("A", 0.0), ("B", 0.05), ("C", 0.1)):
            good[(condition, 10, problem)] = outcomes(rate / 2)
            good[(condition, 100, problem)] = outcomes(rate + bonus)
            bad[(condition, 10, problem)] = outcomes(rate + bonus)  # falls with experience
            bad[(condition, 100, problem)] = outcomes(0.5 - rate / 2 - bonus)  # GC highest, C lowest, MI < MC
    phase2 = _phase2({0: good, 1: bad})
    matching = ["hand", "tool", "hand", "tool", "hand"]
    greedy = ["hand", "tool", "tool", "tool", "tool"]
    attempts = pd.concat(
        [
            _attempts(0, {"GC": greedy, "GI": greedy, "MC": matching, "MI": matching}, 100),
            _attempts(1, {"GC": matching, "GI": matching, "MC": greedy, "MI": greedy}, 100),
        ]
    )
    found = ablation.findings(phase2, attempts, ["A", "B", "C"]).set_index("cell")
    names = [name for name, _ in ablation.FINDINGS]
    assert found.loc[0, names].tolist() == [True] * 5
    assert found.loc[1, names].tolist() == [False] * 5
    # One level, or one problem: those findings have nothing to compare (None, not False).
    one_level = ablation.findings(phase2[phase2["experience"] == 100], attempts, ["A", "B", "C"]).set_index("cell")
    assert one_level["rises_with_experience"].isna().all() and one_level.loc[0, "rises_a_to_c"]
    one_problem = ablation.findings(phase2[phase2["problem"] == "A"], attempts, ["A"]).set_index("cell")
    assert one_problem["rises_a_to_c"].isna().all() and one_problem.loc[0, "rises_with_experience"]


def test_the_report_takes_the_problems_in_the_order_the_agents_meet_them(tmp_path):
    def cell(*names):
        return {"config": {"protocol": {"problems": [{"name": n, "position": [0.0, 1.2]} for n in names]}}}

    script = _script("ablation")
    assert script.problem_order({"cells": [cell("C", "A"), cell("C", "A")]}) == ["C", "A"]
    with pytest.raises(ValueError, match="the cells meet the problems in different orders"):
        script.problem_order({"cells": [cell("A", "C"), cell("C", "A")]})
    (tmp_path / "phase2.parquet").write_bytes(b"")
    (tmp_path / "cells.csv").write_text("cell\n")
    status, _, stderr = run_main("ablation", "--report", str(tmp_path))
    assert status == 2 and "is not a complete sweep folder (no plan.json, phase1.parquet, attempts.parquet" in stderr


def test_the_report_alone_takes_no_sweep_option_and_holds_its_folder(tmp_path):
    """``--report`` writes into the folder it names: options of a sweep are refused, and so is a held folder."""
    from torchtool import files

    out = tmp_path / "sweep"
    out.mkdir()
    for extra in (("--dry-run",), ("--out", str(tmp_path / "elsewhere")), ("--agents", "3")):
        status, _, stderr = run_main("ablation", "--report", str(out), *extra)
        assert status == 2 and "takes no other option, got " + extra[0] in stderr, (extra, stderr)
    status, _, stderr = run_main("ablation", "--report", str(tmp_path / "missing"))
    assert status == 2 and "is not a folder" in stderr and not (tmp_path / "missing").exists()
    lock = files.FolderLock(out)
    lock.acquire()
    try:
        status, _, stderr = run_main("ablation", "--report", str(out))
    finally:
        lock.release()
    assert status == 2 and "--report: " in stderr and "in use" in stderr
    assert not (out / "ablation.md").exists()
    assert not (tmp_path / "elsewhere").exists()


def test_a_scheduler_without_the_dask_backend_is_refused_before_anything_is_written(tmp_path):
    for script in ("ablation", "sweep"):
        first = () if script == "ablation" else (str(SCRIPTS / "sweeps" / "example.toml"),)
        status, _, stderr = run_main(
            script, *first, "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / script)
        )
        assert status == 2 and "--scheduler: a scheduler's address is only used with --backend dask" in stderr, stderr
        assert not (tmp_path / script).exists()


def test_the_readings_grid_has_the_paper_reference_and_each_alternative_alone():
    """Each reading's chosen value is the paper profile's, and each cell changes that one field."""
    from torchtool import readings
    from torchtool.config import Config, differences, field_value, from_dict, to_dict

    paper = Config.for_profile("paper")
    grid = readings.variants()
    assert grid[0].values == () and [v.profile for v in grid] == [Profile.PAPER] * len(grid)
    assert len(grid) == 1 + sum(len(r.alternatives) for r in readings.READINGS)
    for reading in readings.READINGS:
        assert field_value(paper, reading.field) == reading.chosen, reading.field
    for variant in grid[1:]:
        ((field, value),) = variant.values
        view = to_dict(paper)
        section, name = field.split(".")
        view[section][name] = value
        changed = from_dict(view)  # as a sweep cell reads it
        assert differences(to_dict(paper), to_dict(changed)) == [field] and field_value(changed, field) == value


def test_tool_use_takes_the_end_of_phase_1():
    phase1 = pd.DataFrame(
        {
            "cell": [0, 0, 0, 0],
            "condition": ["GC"] * 4,
            "experience": [10, 10, 20, 20],
            "stick_grasped": [0.1, 0.3, 0.2, 0.4],
            "toy_moved_by_stick": [0.0, 0.1, 0.1, 0.1],
            "toy_moved_by_hand": [0.0, 0.0, 0.0, 0.2],
        }
    )
    table = ablation.tool_use(phase1)
    assert table["stick_grasped"].tolist() == pytest.approx([0.3]) and table["toy_moved_by_hand"].tolist() == [0.1]


def test_ablation_dry_run_prints_the_plan_and_its_cost(tmp_path):
    out = tmp_path / "ablation"
    args = ["--quick", "--conditions", "GC", "MI", "--agents", "2", "--experience", "20", "40", "--out", str(out)]
    status, stdout, stderr = run_main("ablation", *args, "--dry-run")
    assert status == 0, stderr
    assert "core-hours" in stdout.splitlines()[0] and f"{len(ablation.variants()) * 2} shards" in stdout
    assert not out.exists()  # nothing run, nothing written


@pytest.mark.slow  # ~50 shards; the fast suite has the dry run (above), the analysis (above) and the sweeps
def test_ablation_script_end_to_end(tmp_path):
    out = tmp_path / "ablation"
    args = ["--quick", "--conditions", "GC", "MI", "--agents", "2", "--experience", "20", "40", "--out", str(out)]
    result = _run(str(SCRIPTS / "ablation.py"), *args)
    assert "core-hours" in result.stdout.splitlines()[0]
    for name in ("ablation.md", "ablation_success.csv", "ablation_findings.csv", "ablation_waves.csv",
                 "ablation_tool_use.csv", "phase2.parquet", "cells.csv", "sweep.toml", "manifest.json"):  # fmt: skip
        assert (out / name).exists(), name
    _not_blank(out / "ablation.png")
    cells = pd.read_csv(out / "cells.csv")
    assert len(cells) == len(ablation.variants())
    report = (out / "ablation.md").read_text()
    for variant in cells["variant"]:
        assert variant in report
    changes = pd.read_csv(out / "ablation_success.csv")
    assert set(changes["condition"]) == {"GC", "MI"} and changes["low"].le(changes["change"]).all()
    tools = pd.read_csv(out / "ablation_tool_use.csv")
    assert (tools["toy_moved_by_stick"] <= tools["stick_grasped"] + 1e-12).all()
    assert np.isfinite(tools["stick_grasped"]).all()
    again = _run(str(SCRIPTS / "ablation.py"), *args)  # resumable: nothing left to run
    assert f"{len(cells) * 2} shards: {len(cells) * 2} already complete, 0 ran, 0 failed" in again.stdout
    (out / "ablation.md").unlink()
    _run(str(SCRIPTS / "ablation.py"), "--report", str(out))  # the report alone, of any folder with references
    assert (out / "ablation.md").read_text() == report
    status, _, stderr = run_main("ablation", "--report", str(tmp_path))
    assert status == 2 and "is not a complete sweep folder" in stderr
