"""experiments/compare_lp.py end to end on --quick, its tables and figures, and analysis/03 executed on its output."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from test_experiments import _not_blank, execute_notebook, run_main, run_main_ok

from torchtool import lp_signals
from torchtool.config import DEFAULT_PROFILE


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "results"
    run_main_ok("compare_lp", "--quick", "--conditions", "GC", "MI", "--out", str(out))
    return out


def test_compare_lp_writes_both_signals_for_the_same_agents(compared):
    manifest = json.loads((compared / "manifest.json").read_text())
    assert manifest["quick"] and manifest["configs"]["goal"]["agent"]["forward"]["enabled"]
    assert manifest["configs"]["forward"]["agent"]["forward"]["space_interest"] == "forward_model"
    assert {a["forward_condition"] for a in manifest["agents"]} == {"GC", "MFI"}
    traces = pd.read_parquet(compared / "traces.parquet")
    assert set(traces["signal"]) == {"goal", "forward"}
    assert set(lp_signals.QUANTITIES) <= set(traces.columns)
    goal, forward = (traces[traces["signal"] == s] for s in ("goal", "forward"))
    assert sorted(set(goal["seed"])) == sorted(set(forward["seed"]))  # the same agents under both signals
    assert (traces[list(lp_signals.QUANTITIES)] >= 0).all().all()
    detailed = traces[traces["detailed"]]
    assert detailed.groupby(["signal", "agent"])["iteration"].count().eq(200).all()  # every iteration (quick: 200)
    assert set(traces.loc[traces["on_grid"], "iteration"]) == set(range(10, 201, 10))
    assert traces["detailed"].any() and not traces["detailed"].all()
    phase2 = pd.read_parquet(compared / "phase2.parquet")
    default = DEFAULT_PROFILE.value  # compare_lp's default profile
    assert set(phase2["profile"]) == {f"{default}/goal", f"{default}/forward"} and phase2["success"].dtype == bool
    assert set(phase2["condition"]) == {"GC", "MI", "MFI"}
    correlations = pd.read_csv(compared / "correlation_summary.csv")
    assert set(correlations["quantity"]) == {*lp_signals.MODELS, *lp_signals.SPACES}
    assert correlations["mean"].dropna().between(-1, 1).all()
    onsets = pd.read_csv(compared / "onsets.csv")
    assert set(onsets["kind"]) == {"goal", "forward"} and set(onsets["space"]) == set(lp_signals.SPACES)
    assert "Learning-progress signals" in (compared / "summary.md").read_text()
    for name in ("fig_lp_traces.png", "fig_lp_correlation.png", "fig_lp_success.png"):
        _not_blank(compared / name)


def test_learning_progress_notebook_executes_on_quick_results(compared, monkeypatch):
    shown = execute_notebook("03_learning_progress.ipynb", compared, monkeypatch)
    assert sum(output.get("output_type") in ("display_data", "execute_result") for output in shown) >= 5


def test_compare_lp_bad_options_exit_2_with_one_line():
    status, _, stderr = run_main("compare_lp", "--signal", "nope")
    assert status == 2 and len(stderr.strip().splitlines()) == 1
    assert "--signal" in stderr and "nn_delta" in stderr
    status, _, stderr = run_main("compare_lp", "--conditions", "GFI")
    assert status == 2 and "needs forward models" in stderr and len(stderr.strip().splitlines()) == 1


def test_traces_need_forward_models():
    from torchtool.config import Config
    from torchtool.metrics import RunLabels
    from torchtool.protocol import condition_seeds, run

    config = Config.for_profile("paper", phase1_iterations=20, experience=(20,), attempts=2)
    seeds, labels = condition_seeds(0, ["GC"], 1)
    result = run(config, seeds, labels)
    with pytest.raises(ValueError, match="traces_table: the run has no forward models"):
        lp_signals.traces_table(result, RunLabels.of("paper", result.state), "goal")
