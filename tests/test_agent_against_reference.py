"""The batched learner against the plain per-agent reference learner (tests/reference_agent.py), iteration by
iteration and attempt by attempt, in every condition and both profiles."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from reference_agent import run_reference
from test_agent import CONDITIONS, CONTINUOUS, DISCRETE, REACHABLE

from torchtool.config import Condition, Config, NoisePlacement, Phase2Start, Routing, TieRule
from torchtool.protocol import ProtocolResult, run
from torchtool.rng import derive_seeds


def _first_mismatch(got: np.ndarray, expected: np.ndarray, atol: float | None) -> int | None:
    """The first index along axis 0 at which ``got`` differs from ``expected`` (exactly, or by more than ``atol``,
    NaN equal to NaN), or None where every row agrees."""
    if atol is None:
        equal = got == expected
    else:
        equal = np.isclose(got, expected, rtol=0, atol=atol, equal_nan=True)
    bad = np.flatnonzero(~equal.reshape(len(equal), -1).all(axis=1))
    return int(bad[0]) if len(bad) else None


def _compare(result: ProtocolResult, agent: int, reference: dict, atol: float) -> None:
    """Agent ``agent`` of a batched run equals the reference run, iteration by iteration and attempt by attempt.

    Each quantity is compared over all iterations (or attempts) at once; a difference is reported at the first
    iteration (or attempt) where it occurs, with both values.
    """
    record = result.phase1
    steps = reference["phase1"]
    for name in DISCRETE:
        got = getattr(record, name)[agent, : len(steps)].numpy()
        expected = np.asarray([step[name] for step in steps])
        t = _first_mismatch(got, expected, atol=None)
        assert t is None, f"phase-1 iteration {t + 1}: {name} {got[t]} != reference {expected[t]}"
    for name in CONTINUOUS:
        got = getattr(record, name)[agent, : len(steps)].double().numpy()
        expected = np.asarray([step[name] for step in steps], dtype=np.float64)
        t = _first_mismatch(got, expected, atol)
        if t is not None:
            np.testing.assert_allclose(
                got[t], expected[t], rtol=0, atol=atol, equal_nan=True, err_msg=f"phase-1 iteration {t + 1}: {name}"
            )
    for level, expected in zip(result.phase2, reference["phase2"], strict=True):
        assert level.level == expected["level"]
        assert level.success[agent].tolist() == expected["success"], f"level {level.level}: success"
        assert level.attempts[agent].tolist() == expected["attempts"], f"level {level.level}: attempts"
        for p, trials in enumerate(expected["problems"]):
            n = len(trials)
            assert int((level.chosen[agent, p] >= 0).sum()) == n, f"level {level.level}: problem {p} length"
            if n == 0:
                continue
            columns = {
                "chosen": (level.chosen[agent, p, :n].numpy(), None),
                "tool_outcome": (level.tool_outcome[agent, p, :n].numpy(), None),
                "p_hand": (level.p_hand[agent, p, :n].double().numpy(), atol),
                "measure": (level.measure[agent, p, :n].double().numpy(), atol),
            }
            for name, (got, tolerance) in columns.items():
                wanted = np.asarray([trial[name] for trial in trials], dtype=got.dtype)
                i = _first_mismatch(got, wanted, tolerance)
                where = f"level {level.level}, problem {p}, attempt {i}: {name}"
                if i is not None and tolerance is not None:
                    np.testing.assert_allclose(got[i], wanted[i], rtol=0, atol=tolerance, equal_nan=True, err_msg=where)
                assert i is None, f"{where} {got[i]} != reference {wanted[i]}"


def _against_reference(config: Config, seeds: torch.Tensor, conditions: list[Condition]) -> ProtocolResult:
    result = run(config, seeds, conditions, dtype=torch.float64)
    for agent, (seed, condition) in enumerate(zip(seeds.tolist(), conditions, strict=True)):
        _compare(result, agent, run_reference(config, seed, condition), atol=1e-9)
    return result


def test_matches_reference_icdl2016_every_condition():
    """500 phase-1 iterations per condition, then phase 2 at two levels (replayed agents, model.md §3.3)."""
    config = Config.for_profile("icdl2016", phase1_iterations=500, experience=(250, 500), attempts=40)
    result = _against_reference(config, derive_seeds(11, len(CONDITIONS)), CONDITIONS)
    chosen = torch.stack([level.chosen for level in result.phase2])
    assert int((chosen == 0).sum()) > 0 and int((chosen == 1).sum()) > 0  # both strategies were tried


@pytest.mark.parametrize(
    "tie_rule",
    [TieRule.LOWEST_INDEX, pytest.param(TieRule.RANDOM, marks=pytest.mark.slow)],
    ids=["lowest_index", "random"],
)  # random ties (the icdl2016 default) are in the fast suite through the other reference tests
def test_matches_reference_with_successes_caps_and_both_tie_rules(tie_rule):
    """Reachable problems (successes stop problems early), small caps (the capped sets are exercised)."""
    base = Config.for_profile(
        "icdl2016", phase1_iterations=500, experience=(0, 200, 500), attempts=30, problems=REACHABLE
    )
    agent = dataclasses.replace(
        base.agent, tie_rule=tie_rule, interest_cap=4, known_context_cap=3, im_identical_goal_cap=2
    )
    config = dataclasses.replace(base, agent=agent)
    result = _against_reference(config, derive_seeds(5, len(CONDITIONS)), CONDITIONS)
    assert bool(torch.stack([level.success for level in result.phase2]).any())


def test_matches_reference_paper_profile_every_condition():
    """The paper profile: phase 2 continues from the phase-1 agent (snapshots, rolled back level by level)."""
    config = Config.for_profile(
        "paper",
        phase1_iterations=500,
        experience=(0, 300, 500),
        attempts=30,
        problems=(REACHABLE[0], *Config().protocol.problems[1:]),
    )
    _against_reference(config, derive_seeds(21, len(CONDITIONS)), CONDITIONS)


def test_matches_reference_paper_profile_with_noise_at_the_contextual_output_only():
    """The other reading of the paper's noise placement: the contextual output is perturbed, model 1 exploits."""
    base = Config.for_profile("paper", phase1_iterations=200, experience=(100, 200), attempts=20, problems=REACHABLE)
    config = dataclasses.replace(
        base, agent=dataclasses.replace(base.agent, noise_placement=NoisePlacement.CONTEXTUAL_OUTPUT)
    )
    _against_reference(config, derive_seeds(23, len(CONDITIONS)), CONDITIONS)


def test_matches_reference_with_the_held_sticks_angle_noise():
    """Environment noise mode 1 (model.md §1.4, §1.10): each held step's angle draws from the movement's counter."""
    base = Config.for_profile("icdl2016", phase1_iterations=100, experience=(100,), attempts=10)
    stick = dataclasses.replace(base.env.stick, handle_noise=0.1)
    config = dataclasses.replace(base, env=dataclasses.replace(base.env, stick=stick))
    result = _against_reference(config, derive_seeds(29, len(CONDITIONS)), CONDITIONS)
    quiet = run(base, derive_seeds(29, len(CONDITIONS)), CONDITIONS, dtype=torch.float64)
    assert not torch.equal(result.phase1.sensory, quiet.phase1.sensory)  # the noise moved some held sticks


def test_matches_reference_paper_routing_with_the_replayed_log_and_no_bootstrap():
    """The paper's routing (the stick grasped) with the original's replayed phase 2 reads the record's stick_grasped;
    no bootstrap: the world's first toy placement, at counter 0, is the first movement's context."""
    base = Config.for_profile("paper", phase1_iterations=120, experience=(60, 120), attempts=10, bootstrap=0)
    protocol = dataclasses.replace(base.protocol, phase2_start=Phase2Start.REPLAY_LOG)
    config = dataclasses.replace(base, protocol=protocol)
    assert config.agent.routing is Routing.STICK_GRASPED
    _against_reference(config, derive_seeds(31, len(CONDITIONS)), CONDITIONS)
