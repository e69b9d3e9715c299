"""experiments/baselines.py end to end on a tiny budget: its tables, figure and manifest; its option errors."""

from __future__ import annotations

import json

import pandas as pd
from test_experiments import SCRIPTS, _not_blank, _run


def test_baselines_write_every_method_problem_and_seed(tmp_path):
    out = tmp_path / "baselines"
    _run(str(SCRIPTS / "baselines.py"), "--quick", "--seeds", "2", "--budget", "6", "--phase1", "5", "--out", str(out))
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 3 * 3 * 2
    assert set(runs["method"]) == {"random", "cmaes", "learner"} and set(runs["problem"]) == {"A", "B", "C"}
    assert runs["movements"].between(0, 6).all()
    assert ((runs["movements"] > 0) == runs["success"]).all()
    assert (runs.loc[runs["method"] == "learner", "prior_movements"] == 100 + 5).all()
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 9 and summary["success_rate"].between(0, 1).all() and (summary["runs"] == 2).all()
    assert (summary["low"] <= summary["success_rate"]).all() and (summary["success_rate"] <= summary["high"]).all()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["budget"] == 6 and manifest["cma"]["popsize"] == 10 and "gymnasium" in manifest["versions"]
    assert "| cmaes | B |" in (out / "summary.md").read_text()
    _not_blank(out / "fig_baselines.png")


def test_baselines_bad_options_exit_2_with_one_line(tmp_path):
    for args, message in (
        (["--budget", "0"], "--budget: expected a positive integer, got 0"),
        (["--cma-sigma", "0"], "--cma-sigma: expected a positive step size"),
        (["--condition", "GFI"], "needs forward models"),
    ):
        result = _run(str(SCRIPTS / "baselines.py"), *args, "--out", str(tmp_path / "o"), check=False)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1 and message in lines[0], result.stderr
