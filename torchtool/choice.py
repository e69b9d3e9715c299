"""Choices: the goal space (Active Space Babbling, model.md §2.6) and the toy strategy (the conditions, model.md §2.8).

Each condition's measure and rule are written on :class:`~torchtool.config.Condition`; this module applies them,
per agent, with masks. Two primitives over K options with measures v (A, K) and
per-agent uniform draws ``u`` (A, 3) = (epsilon test, uniform pick, proportional pick):

* :func:`greedy`: uniform if sum(v) == 0 or u0 < epsilon, else argmax (the first index on ties).
* :func:`proportional`: uniform if sum(v) == 0 or u0 < epsilon; else if sum(v) > 0, sample with probability
  proportional to v; else (sum(v) < 0) the first index with v == 0 if any, otherwise sample proportionally to 1 / v
  (for all-negative v, proportional to 1 / |v|); entries of -inf then weigh 0.

:func:`probability_of_first` gives the exact probability that each rule picks index 0 (the hand), which the paper's
Fig. 5 maps show.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from torchtool.config import Condition, Measure, Rule

CONDITIONS: tuple[Condition, ...] = tuple(Condition)
"""Conditions in the order of their per-agent integer code."""


def condition_codes(
    conditions: list[Condition] | tuple[Condition, ...], device: torch.device | str = "cpu"
) -> torch.Tensor:
    """Per-agent integer codes (A,) int64 of a list of conditions, on ``device``."""
    return torch.tensor([CONDITIONS.index(c) for c in conditions], dtype=torch.int64, device=device)


def where_condition(test: Callable[[Condition], bool], codes: torch.Tensor) -> torch.Tensor:
    """(A,) bool: the agents whose condition passes ``test``, from condition codes (A,) into :data:`CONDITIONS`.

    A lookup table over the conditions' codes, so that a rule written on :class:`Condition` becomes a per-agent mask.
    """
    table = torch.tensor([test(c) for c in CONDITIONS], dtype=torch.bool, device=codes.device)  # (num conditions,)
    return table[codes]


def uses_forward_models(codes: torch.Tensor) -> torch.Tensor:
    """(A,) bool: the agents whose condition reads the forward models (GFI, MFI), from condition codes (A,)."""
    return where_condition(lambda c: c.uses_forward_models, codes)


def _uniform_pick(draw: torch.Tensor, num: int) -> torch.Tensor:
    return torch.clamp((draw * num).long(), max=num - 1)


def _sample(weights: torch.Tensor, draw: torch.Tensor) -> torch.Tensor:
    """Inverse-CDF sample of an index with probability weights (A, K) >= 0 normalised per row, from draws (A,)."""
    cumulative = torch.cumsum(weights / weights.sum(dim=1, keepdim=True), dim=1)
    return torch.clamp((cumulative <= draw[:, None]).sum(dim=1), max=weights.shape[1] - 1)


def greedy(values: torch.Tensor, epsilon: float, draws: torch.Tensor) -> torch.Tensor:
    """Epsilon-greedy choice (A,) int64 of values (A, K) with draws (A, 3) float64 (model.md §2.8).

    A row whose sum is 0 or NaN is chosen uniformly, as :func:`proportional` does and :func:`probability_of_first`
    says (argmax would take a NaN for the largest value).
    """
    values = values.to(torch.float64)
    total = values.sum(dim=1)
    uniform = (total == 0) | torch.isnan(total) | (draws[:, 0] < epsilon)
    return torch.where(uniform, _uniform_pick(draws[:, 1], values.shape[1]), values.argmax(dim=1))


def _inverse_weights(values: torch.Tensor) -> torch.Tensor:
    """1 / v normalised, for rows with negative sum and no zero; NaN rows (all -inf) become uniform."""
    weights = 1.0 / values  # -inf -> -0: never picked
    weights = weights / weights.sum(dim=1, keepdim=True)
    uniform = torch.full_like(weights, 1.0 / weights.shape[1])
    return torch.where(torch.isnan(weights).any(dim=1, keepdim=True), uniform, weights)


def proportional(values: torch.Tensor, epsilon: float, draws: torch.Tensor) -> torch.Tensor:
    """Epsilon-proportional choice (A,) int64 of values (A, K) with draws (A, 3) float64 (model.md §2.8)."""
    values = values.to(torch.float64)
    total = values.sum(dim=1)
    uniform = (total == 0) | (draws[:, 0] < epsilon) | torch.isnan(total)
    positive = _sample(torch.where(total[:, None] > 0, values, 1.0), draws[:, 2])
    zero = values == 0
    first_zero = zero.to(torch.uint8).argmax(dim=1)
    negative = torch.where(zero.any(dim=1), first_zero, _sample(_inverse_weights(values), draws[:, 2]))
    chosen = torch.where(total > 0, positive, negative)
    return torch.where(uniform, _uniform_pick(draws[:, 1], values.shape[1]), chosen)


def probability_of_first(values: torch.Tensor, epsilon: float, rule_is_greedy: torch.Tensor) -> torch.Tensor:
    """The exact probability (A,) float64 that the rule picks index 0, for values (A, K).

    ``rule_is_greedy`` (A,) bool selects :func:`greedy` or :func:`proportional` per agent. Unlike the original's
    analytic map mode (model.md §4.4), sums of 0 and zero competences are handled as the choice rule handles them.
    """
    values = values.to(torch.float64)
    num = values.shape[1]
    total = values.sum(dim=1)
    floor = epsilon / num
    high = torch.full_like(total, 1.0 - epsilon + floor)
    low = torch.full_like(total, floor)
    greedy_p = torch.where(values.argmax(dim=1) == 0, high, low)
    positive_p = (1.0 - epsilon) * values[:, 0] / total + floor
    zero = values == 0
    first_zero_p = torch.where(zero.to(torch.uint8).argmax(dim=1) == 0, high, low)
    inverse_p = (1.0 - epsilon) * _inverse_weights(values)[:, 0] + floor
    negative_p = torch.where(zero.any(dim=1), first_zero_p, inverse_p)
    proportional_p = torch.where(total > 0, positive_p, negative_p)
    p = torch.where(rule_is_greedy, greedy_p, proportional_p)
    return torch.where((total == 0) | torch.isnan(total), torch.full_like(total, 1.0 / num), p)


def choose_space(interests: torch.Tensor, epsilon: float, draws: torch.Tensor) -> torch.Tensor:
    """Active Space Babbling: the proportional choice (A,) of a space from its interests (A, 3) (model.md §2.6)."""
    return proportional(interests, epsilon, draws)


def choose_strategy(
    condition: torch.Tensor,
    competence: torch.Tensor,
    interest: torch.Tensor,
    forward_interest: torch.Tensor,
    epsilon: float,
    draws: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Choose the toy strategy (hand = 0, tool = 1) by each agent's condition (model.md §2.8).

    Args:
        condition: (A,) int64 codes into :data:`CONDITIONS`.
        competence: (A, 2) competence_for_context of models 3 and 4.
        interest: (A, 2) interest_pt of models 3 and 4.
        forward_interest: (A, 2) the forward models' local interest of models 3 and 4 (read by GFI and MFI only).
        epsilon: the method-choice epsilon.
        draws: (A, 3) float64 uniform draws.

    Returns:
        ``(strategy, p_hand, measure)``: (A,) int64 the choice, (A,) float64 the probability that the rule chooses
        the hand, and (A, 2) the measure the rule used (:attr:`Condition.measure`: competence, interest or
        forward-model interest; NaN for :attr:`Measure.NONE`). The rule is :attr:`Condition.rule`.
    """
    on_competence = where_condition(lambda c: c.measure is Measure.COMPETENCE, condition)
    on_forward = where_condition(lambda c: c.measure is Measure.FORWARD_INTEREST, condition)
    is_greedy = where_condition(lambda c: c.rule is Rule.GREEDY, condition)
    is_random = where_condition(lambda c: c.rule is Rule.RANDOM, condition)
    measure = torch.where(on_competence[:, None], competence.to(torch.float64), interest.to(torch.float64))
    measure = torch.where(on_forward[:, None], forward_interest.to(torch.float64), measure)
    chosen = torch.where(is_greedy, greedy(measure, epsilon, draws), proportional(measure, epsilon, draws))
    strategy = torch.where(is_random, _uniform_pick(draws[:, 1], 2), chosen)
    p_hand = probability_of_first(measure, epsilon, is_greedy)
    p_hand = torch.where(is_random, torch.full_like(p_hand, 0.5), p_hand)
    measure = torch.where(is_random[:, None], float("nan"), measure)
    return strategy, p_hand, measure
