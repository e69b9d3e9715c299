"""Self-checks of the single-agent reference implementation (tests/reference_agent.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from reference_agent import (
    TOY_SPACE,
    U_STRATEGY,
    ReferenceAgent,
    capped_set,
    greedy,
    greedy_p0,
    nearest,
    prop,
    prop_p0,
    run_reference,
)

from torchtool import spaces
from torchtool.config import PAPER_CONDITIONS, Condition, Config, Phase2Start, TieRule
from torchtool.rng import Purpose, RandomStreams

EPS = 0.05


def short_config(profile: str = "icdl2016") -> Config:
    return Config.for_profile(profile, phase1_iterations=60, experience=(30, 60), attempts=5, bootstrap=20)


@pytest.fixture(scope="module")
def icdl_runs() -> dict[Condition, dict]:
    config = short_config()
    return {cond: run_reference(config, 7, cond) for cond in PAPER_CONDITIONS}


# -- choice rules on hand-made vectors ---------------------------------------------------------------------------


def test_greedy_documented_choices():
    assert greedy([0.0, 0.0], EPS, (0.9, 0.7, 0.0)) == 1  # sum 0: uniform with u1
    assert greedy([0.0, 0.0], EPS, (0.9, 0.2, 0.0)) == 0
    assert greedy([-1.0, -0.5], EPS, (0.9, 0.0, 0.0)) == 1  # argmax
    assert greedy([3.0, 3.0], EPS, (0.9, 0.99, 0.0)) == 0  # ties: first index
    assert greedy([5.0, 1.0], EPS, (0.01, 0.7, 0.0)) == 1  # epsilon: uniform
    assert greedy([-math.inf, -math.inf], EPS, (0.9, 0.9, 0.9)) == 0
    assert greedy_p0([0.0, 0.0], EPS) == 0.5
    assert greedy_p0([1.0, 2.0], EPS) == pytest.approx(EPS / 2)
    assert greedy_p0([2.0, 2.0], EPS) == pytest.approx(1 - EPS / 2)


def test_prop_documented_choices():
    # Positive: inverse CDF on (0.25, 1.0), counting cumulative probabilities <= u2.
    assert prop([1.0, 3.0], EPS, (0.5, 0.0, 0.2)) == 0
    assert prop([1.0, 3.0], EPS, (0.5, 0.0, 0.25)) == 1
    assert prop([0.0, 0.0, 1.0], EPS, (0.5, 0.0, 0.0)) == 2  # a zero weight is never picked
    assert prop([0.2, 0.3, 0.5], 0.2, (0.5, 0.0, 0.9999999)) == 2
    assert prop([0.2, 0.3, 0.5], 0.2, (0.1, 0.999999, 0.0)) == 2  # epsilon: uniform with u1, clamped
    assert prop([0.0, 0.0, 0.0], 0.2, (0.9, 0.5, 0.0)) == 1  # sum 0: uniform
    assert prop_p0([1.0, 3.0], EPS) == pytest.approx(0.95 * 0.25 + 0.025)
    # Negative: proportional to 1/|v|: (0.75, 0.25).
    assert prop([-1.0, -3.0], EPS, (0.5, 0.0, 0.7)) == 0
    assert prop([-1.0, -3.0], EPS, (0.5, 0.0, 0.8)) == 1
    assert prop_p0([-1.0, -3.0], EPS) == pytest.approx(0.95 * 0.75 + 0.025)
    # A zero with a negative sum: deterministic (unless epsilon).
    assert prop([-1.0, 0.0], EPS, (0.5, 0.0, 0.0)) == 1
    assert prop([0.0, -1.0], EPS, (0.5, 0.9, 0.9)) == 0
    assert prop([-1.0, 0.0], EPS, (0.01, 0.1, 0.0)) == 0
    assert prop_p0([-1.0, 0.0], EPS) == pytest.approx(EPS / 2)
    # -inf gets weight 0; all -inf: uniform weights.
    assert prop([-math.inf, -1.0], EPS, (0.5, 0.0, 0.0)) == 1
    assert prop_p0([-math.inf, -1.0], EPS) == pytest.approx(EPS / 2)
    assert prop([-math.inf, -math.inf], EPS, (0.5, 0.0, 0.3)) == 0
    assert prop([-math.inf, -math.inf], EPS, (0.5, 0.0, 0.6)) == 1
    assert prop_p0([-math.inf, -math.inf], EPS) == 0.5


def test_tie_rules():
    d2 = np.array([1.0, 0.5, 0.5, 2.0, 0.5])
    assert nearest(d2, 0.99, TieRule.LOWEST_INDEX) == 1
    assert nearest(d2, 0.0, TieRule.RANDOM) == 1
    assert nearest(d2, 0.5, TieRule.RANDOM) == 2
    assert nearest(d2, 0.99, TieRule.RANDOM) == 4
    d2 = np.array([0.0, 1.0, 1.0, 0.5, 1.0, 1.0, 9.0])
    within = d2 < 2.0
    assert capped_set(d2, within, None, 0.0, TieRule.RANDOM).tolist() == [0, 1, 2, 3, 4, 5]
    assert capped_set(d2, within, 4, 0.0, TieRule.LOWEST_INDEX).tolist() == [0, 1, 2, 3]
    # Tied at D = 1.0: indices 1, 2, 4, 5 (ranks 0..3), need 2; r = floor(0.8 * 4) = 3 -> ranks 3, 0.
    assert capped_set(d2, within, 4, 0.8, TieRule.RANDOM).tolist() == [0, 1, 3, 5]


# -- whole runs --------------------------------------------------------------------------------------------------


def check_choice(record: dict, condition: Condition, streams: RandomStreams) -> None:
    """The recorded controller, measure and p_hand agree with the rule and the iteration's draws."""
    p = record["p_hand"]
    assert 0.0 <= p <= 1.0
    u = streams.uniform(record["k"], Purpose.STEP_UNIFORM, 43)[0].numpy()[U_STRATEGY]
    v = list(record["measure"])
    chosen = record["controller"] - 2
    if condition is Condition.RANDOM:
        assert p == 0.5 and all(math.isnan(x) for x in v)
        assert chosen == min(int(u[1] * 2), 1)
        return
    assert not any(math.isnan(x) for x in v)
    if condition in (Condition.GC, Condition.GI):
        assert chosen == greedy(v, EPS, u)
        assert p == greedy_p0(v, EPS)
        assert min(abs(p - 0.5), abs(p - (1 - EPS / 2)), abs(p - EPS / 2)) < 1e-12
    else:
        assert chosen == prop(v, EPS, u)
        assert p == prop_p0(v, EPS)
    if condition in (Condition.GC, Condition.MC):
        assert all(x <= 0 for x in v)
    else:
        assert all(x >= 0 for x in v)


@pytest.mark.parametrize("condition", PAPER_CONDITIONS)
def test_short_icdl_run_is_well_formed(icdl_runs, condition):
    config = short_config()
    run = icdl_runs[condition]
    streams = RandomStreams.from_seeds([7])
    assert len(run["phase1"]) == 60
    for t, r in enumerate(run["phase1"], start=1):
        assert r["t"] == t and r["k"] == 20 + t - 1
        assert r["space"] in (0, 1, 2)
        assert r["goal"].shape == (6,) and r["motor"].shape == (9,) and r["sensory"].shape == (17,)
        assert r["space_interest"].shape == (3,) and r["model_interest"].shape == (4,)
        assert r["measure"].shape == (2,)
        assert np.all(np.abs(r["motor"]) <= 1.0)
        assert np.all(r["model_interest"] >= 0) and np.all(r["space_interest"] >= 0)
        assert r["space_interest"][2] == r["model_interest"][2] + r["model_interest"][3]
        np.testing.assert_array_equal(r["sensory"][0:2], r["context"])
        flags = spaces.path_flags(torch.tensor(r["sensory"])[None])
        if bool(flags.tool_path[0]):
            assert r["label"] == 3
        else:
            assert r["label"] == (2 if bool(flags.toy_moved[0]) else -1)
        if r["space"] == TOY_SPACE:
            assert r["controller"] in (2, 3)
            c = r["context"]
            np.testing.assert_array_equal(r["goal"][:5], [c[0], c[1], 0.0, -c[0], -c[1]])
            assert math.isnan(r["goal"][5])
            check_choice(r, condition, streams)
        else:
            assert r["controller"] == r["space"]
            assert math.isnan(r["p_hand"]) and np.all(np.isnan(r["measure"]))
            assert np.all(np.abs(r["goal"]) <= 1.5)
    # The context is carried over between movements except at resets (t % 10 == 0).
    for prev, r in zip(run["phase1"][:-1], run["phase1"][1:], strict=True):
        if r["t"] % config.protocol.reset_period != 0:
            final = prev["sensory"][0:2] + prev["sensory"][15:17]
            np.testing.assert_allclose(r["context"], final, atol=1e-12)
    assert len(run["phase2"]) == 2
    for i, level in enumerate(run["phase2"]):
        assert level["level"] == config.protocol.experience[i]
        assert len(level["success"]) == 3 and len(level["attempts"]) == 3 and len(level["problems"]) == 3
        j = 0
        for solved, n, trials, problem in zip(
            level["success"], level["attempts"], level["problems"], config.protocol.problems, strict=True
        ):
            assert len(trials) == (n + 1 if solved else config.protocol.attempts)
            assert n < config.protocol.attempts if solved else n == config.protocol.attempts
            np.testing.assert_array_equal(trials[0]["context"], problem.position)
            for a, trial in enumerate(trials):
                assert trial["k"] == 2**40 + level["level"] * 2**24 + j
                j += 1
                assert trial["chosen"] in (0, 1)
                record = {"k": trial["k"], "controller": trial["chosen"] + 2, **trial}
                check_choice(record, condition, streams)
                moved = abs(trial["sensory"][16]) > 1e-4
                assert moved == (solved and a == len(trials) - 1)


def test_same_seed_same_history(icdl_runs):
    again = run_reference(short_config(), 7, Condition.MI)
    first = icdl_runs[Condition.MI]
    for a, b in zip(first["phase1"], again["phase1"], strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    for a, b in zip(first["phase2"], again["phase2"], strict=True):
        assert a["success"] == b["success"] and a["attempts"] == b["attempts"]
        for pa, pb in zip(a["problems"], b["problems"], strict=True):
            for ta, tb in zip(pa, pb, strict=True):
                np.testing.assert_array_equal(ta["motor"], tb["motor"])
                assert ta["chosen"] == tb["chosen"] and ta["tool_outcome"] == tb["tool_outcome"]
    other = run_reference(short_config(), 8, Condition.MI)
    assert not np.array_equal(first["phase1"][0]["motor"], other["phase1"][0]["motor"])


def test_snapshot_restore_and_replay():
    config = short_config()
    agent = ReferenceAgent(config, 3, Condition.GC)
    agent.bootstrap()
    log = [agent.phase1_iteration(t) for t in range(1, 31)]
    snap = agent.snapshot()
    ahead = [agent.phase1_iteration(t) for t in range(31, 41)]
    agent.restore(snap)
    again = [agent.phase1_iteration(t) for t in range(31, 41)]
    for a, b in zip(ahead, again, strict=True):
        np.testing.assert_array_equal(a["motor"], b["motor"])
        np.testing.assert_array_equal(a["model_interest"], b["model_interest"])
    # Replay: SM models hold exactly the n logged movements, IMs are fresh.
    replayed = ReferenceAgent(config, 3, Condition.GC)
    replayed.clear_and_replay(
        [r["motor"] for r in log], [r["sensory"] for r in log], [r["stick_grasped"] for r in log], 25
    )
    assert len(replayed.sm[0]) == len(replayed.sm[1]) == 25
    assert len(replayed.sm[2]) + len(replayed.sm[3]) == 25
    assert len(replayed.sm[3]) == sum(r["label"] == 3 for r in log[:25])
    np.testing.assert_array_equal(replayed.sm[0].x.values, np.stack([r["motor"] for r in log[:25]]))
    assert all(len(im.goals) == 0 and im.progress == 0.0 for im in replayed.im)
    assert replayed.context_was_new == [True, True]


def test_paper_profile_continue_run():
    config = short_config("paper")
    assert config.protocol.phase2_start is Phase2Start.CONTINUE
    run = run_reference(config, 11, Condition.MC)
    assert len(run["phase1"]) == 60 and len(run["phase2"]) == 2
    for r in run["phase1"]:
        flags = spaces.path_flags(torch.tensor(r["sensory"])[None])
        if r["stick_grasped"]:
            assert r["label"] == 3
        else:
            assert r["label"] == (2 if bool(flags.toy_moved[0]) else -1)


def test_contextual_model_queries_on_a_hand_built_model():
    config = Config.for_profile("icdl2016")
    agent = ReferenceAgent(config, 0, Condition.GC)
    sm = agent.sm[2]
    norm = config.agent.toy_normaliser
    traj = [np.full(6, 0.1), np.full(6, 0.2), np.full(6, 0.3)]
    sm.update(traj[0], np.array([0.0, 0.0, 0.5, 0.0, 0.0]))  # known, poor
    sm.update(traj[1], np.array([0.01, 0.0, 0.1, 0.0, 0.0]))  # known, better even with the distance penalty
    sm.update(traj[2], np.array([1.0, 1.0, 0.0, -0.5, -0.5]))  # a good context (the toy moved)
    assert sm.bootstrapped and sm.good == [2]
    assert sm.comp[0] == pytest.approx(-0.5 / norm) and sm.comp[2] == pytest.approx(-math.sqrt(0.5) / norm)
    u = np.full(43, 0.5)
    origin = np.zeros(2)
    good = sm.nearest_good(origin, 0.5, config.agent.tie_rule)
    assert good[0] == 2 and good[1] == pytest.approx(2.0)
    np.testing.assert_array_equal(agent._contextual_inverse(2, origin, good, u), traj[1])
    assert agent.context_was_new[0] is False
    far = np.array([-1.0, -1.0])
    good_far = sm.nearest_good(far, 0.5, config.agent.tie_rule)
    np.testing.assert_array_equal(agent._contextual_inverse(2, far, good_far, u), traj[2])
    assert agent.context_was_new[0] is True
    assert agent.competence_for_context(2, good) == pytest.approx(-math.sqrt(2.0) / norm)
    assert agent.competence_for_context(3, None) == -math.inf  # model 4 is empty
    assert agent.interest_pt(2, origin, good, 0.5) == pytest.approx(1 / math.sqrt(2.0))  # one sample there
    assert agent.interest_pt(3, origin, None, 0.5) == config.agent.interest_empty_value
    sm.update(traj[0], np.array([0.0, 0.0, 0.3, 0.0, 0.0]))  # a second sample at the origin
    assert agent.interest_pt(2, origin, good, 0.5) == pytest.approx(0.2 / norm)
