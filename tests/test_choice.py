"""The choice rules: greedy and proportional, and how they treat negative, zero, -inf values (model.md §2.6, §2.8)."""

from __future__ import annotations

import pytest
import torch

from torchtool.choice import (
    CONDITIONS,
    choose_strategy,
    condition_codes,
    greedy,
    probability_of_first,
    proportional,
    uses_forward_models,
    where_condition,
)
from torchtool.config import Condition, Measure, Rule


def _draws(u0: float, u1: float, u2: float, rows: int = 1) -> torch.Tensor:
    return torch.tensor([[u0, u1, u2]] * rows, dtype=torch.float64)


def _v(*values: float) -> torch.Tensor:
    return torch.tensor([values], dtype=torch.float64)


@pytest.mark.parametrize(
    ("values", "draws", "expected"),
    [
        ((0.1, 0.3), (0.9, 0.0, 0.0), 1),  # argmax
        ((0.3, 0.3), (0.9, 0.9, 0.0), 0),  # ties go to the first (the hand)
        ((0.1, 0.3), (0.01, 0.2, 0.0), 0),  # epsilon: uniform pick with u1
        ((0.1, 0.3), (0.01, 0.7, 0.0), 1),
        ((0.0, 0.0), (0.9, 0.7, 0.0), 1),  # all zero: uniform
        ((-0.5, -0.1), (0.9, 0.0, 0.0), 1),  # negative: argmax is the least negative
        ((float("-inf"), -1.0), (0.9, 0.0, 0.0), 1),
    ],
)
def test_greedy(values, draws, expected):
    assert int(greedy(_v(*values), 0.05, _draws(*draws))[0]) == expected


@pytest.mark.parametrize(
    ("values", "draws", "expected"),
    [
        ((1.0, 3.0), (0.9, 0.0, 0.24), 0),  # positive: P = (0.25, 0.75)
        ((1.0, 3.0), (0.9, 0.0, 0.26), 1),
        ((0.0, 0.0), (0.9, 0.6, 0.0), 1),  # all zero: uniform with u1
        ((-1.0, -3.0), (0.9, 0.0, 0.74), 0),  # negative: P proportional to 1/|v| = (0.75, 0.25)
        ((-1.0, -3.0), (0.9, 0.0, 0.76), 1),
        ((-0.5, 0.0), (0.9, 0.0, 0.0), 1),  # a zero among negatives is picked deterministically
        ((0.0, -0.5), (0.9, 0.0, 0.99), 0),
        ((float("-inf"), -0.5), (0.9, 0.0, 0.0), 1),  # -inf (empty model) weighs 0
        ((float("-inf"), float("-inf")), (0.9, 0.0, 0.3), 0),  # both empty: uniform
        ((float("-inf"), float("-inf")), (0.9, 0.0, 0.7), 1),
        ((1.0, 3.0), (0.01, 0.2, 0.99), 0),  # epsilon first
    ],
)
def test_proportional(values, draws, expected):
    assert int(proportional(_v(*values), 0.05, _draws(*draws))[0]) == expected


@pytest.mark.parametrize(
    ("values", "greedy_rule", "expected"),
    [
        ((0.1, 0.3), True, 0.025),
        ((0.3, 0.1), True, 0.975),
        ((0.0, 0.0), True, 0.5),
        ((1.0, 3.0), False, 0.95 * 0.25 + 0.025),
        ((-1.0, -3.0), False, 0.95 * 0.75 + 0.025),
        ((0.0, -0.5), False, 0.975),
        ((-0.5, 0.0), False, 0.025),
        ((float("-inf"), -0.5), False, 0.025),
        ((float("-inf"), float("-inf")), False, 0.5),
        ((0.0, 0.0), False, 0.5),
    ],
)
def test_probability_of_first(values, greedy_rule, expected):
    p = probability_of_first(_v(*values), 0.05, torch.tensor([greedy_rule]))
    assert float(p[0]) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    "values",
    [
        (0.2, 0.6),
        (-0.2, -0.05),
        (0.0, -0.3),
        (float("-inf"), -0.1),
        (0.0, 0.0),
        (float("nan"), 1.0),
        (0.5, float("nan")),
    ],
)
@pytest.mark.parametrize("greedy_rule", [True, False])
def test_probability_matches_the_rule_frequencies(values, greedy_rule):
    num = 40000
    generator = torch.Generator().manual_seed(0)
    draws = torch.rand(num, 3, dtype=torch.float64, generator=generator)
    v = _v(*values).expand(num, 2)
    chosen = greedy(v, 0.05, draws) if greedy_rule else proportional(v, 0.05, draws)
    frequency = float((chosen == 0).double().mean())
    p = float(probability_of_first(v[:1], 0.05, torch.tensor([greedy_rule]))[0])
    assert frequency == pytest.approx(p, abs=0.01)


def test_choose_strategy_per_condition():
    conditions = list(CONDITIONS)
    codes = condition_codes(conditions)
    rows = len(conditions)
    competence = torch.tensor([[-0.1, -0.3]] * rows, dtype=torch.float64)  # the hand is closer to a grasped context
    interest = torch.tensor([[0.1, 0.5]] * rows, dtype=torch.float64)  # the tool is more interesting
    forward = torch.tensor([[0.3, 0.1]] * rows, dtype=torch.float64)  # the hand's predictions progress faster
    strategy, p_hand, measure = choose_strategy(
        codes, competence, interest, forward, 0.05, _draws(0.9, 0.9, 0.5, rows=rows)
    )
    by = dict(zip(conditions, range(rows), strict=True))
    assert int(strategy[by[Condition.GC]]) == 0 and int(strategy[by[Condition.GI]]) == 1
    assert float(p_hand[by[Condition.GC]]) == pytest.approx(0.975)
    assert float(p_hand[by[Condition.MC]]) == pytest.approx(0.95 * 0.75 + 0.025)
    assert float(p_hand[by[Condition.MI]]) == pytest.approx(0.95 * (0.1 / 0.6) + 0.025)
    assert float(p_hand[by[Condition.RANDOM]]) == 0.5 and bool(torch.isnan(measure[by[Condition.RANDOM]]).all())
    torch.testing.assert_close(measure[by[Condition.GC]], competence[0])
    torch.testing.assert_close(measure[by[Condition.GI]], interest[0])
    assert int(strategy[by[Condition.GFI]]) == 0 and float(p_hand[by[Condition.GFI]]) == pytest.approx(0.975)
    assert float(p_hand[by[Condition.MFI]]) == pytest.approx(0.95 * 0.75 + 0.025)
    torch.testing.assert_close(measure[by[Condition.MFI]], forward[0])


def test_condition_masks_follow_each_conditions_measure_and_rule():
    codes = condition_codes([Condition.MI, Condition.GC, Condition.RANDOM, Condition.GFI, Condition.MI])
    greedy_agents = where_condition(lambda c: c.rule is Rule.GREEDY, codes)
    assert greedy_agents.tolist() == [False, True, False, True, False]
    on_competence = where_condition(lambda c: c.measure is Measure.COMPETENCE, codes)
    assert on_competence.tolist() == [False, True, False, False, False]
    assert uses_forward_models(codes).tolist() == [False, False, False, True, False]
