"""A plain, single-agent reference implementation of the ICDL 2016 learner and protocol (the test oracle).

Written straight from docs/model.md ("model.md §x"), sections 2 (the learner) and 3 (the protocol), and from the
project's own conventions where the original's behaviour fixes nothing (random draw layout, tie rules, counters). It
deliberately does not import or read the batched learner (``torchtool.agent``, ``interest``, ``choice``, ``memory``,
``models``, ``protocol``): comparing the two implementations finds bugs in either. It uses only the configuration
(:mod:`torchtool.config`), the random streams (:mod:`torchtool.rng`), the environment (:mod:`torchtool.env`, verified
against recordings of the original) and the sensory layout (:mod:`torchtool.spaces`).

Everything is one agent, Python loops and numpy float64; the code favours the obvious over the fast.

Project conventions (the original's behaviour does not fix them):

* Movement counter k: bootstrap movement b has k = b; phase-1 iteration t (1-based) has k = bootstrap + t - 1; the
  j-th phase-2 movement (0-based, across the problems of one level) at experience N has k = 2**40 + N * 2**24 + j
  (model.md §3.5: keyed by N, not by the level's place in the list).
* Per learner iteration: U = 43 uniforms (``Purpose.STEP_UNIFORM``), Z = 15 normals (``Purpose.STEP_NORMAL``), sliced
  as in the module constants below.
* The toy is placed at creation with the reset draw of counter 0 (the same draw as bootstrap movement 0's reset),
  so that an agent with no bootstrap still has a context.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import numpy as np
import torch

from torchtool import spaces
from torchtool.config import (
    Condition,
    Config,
    ContextualProgress,
    KnownContextChoice,
    NoisePlacement,
    Phase2Start,
    Routing,
    TieRule,
)
from torchtool.env import handle_noise, reset_context, rollout
from torchtool.rng import Purpose, RandomStreams

# ---------------------------------------------------------------------------------------------------------------------
# Layout of the per-iteration draws

NUM_UNIFORM = 43
NUM_NORMAL = 15
U_SPACE = slice(0, 3)  # space-choice triple (u0, u1, u2)
U_GOAL = slice(3, 9)  # random goal in S_Hand / S_Stick
U_STRATEGY = slice(9, 12)  # strategy-choice triple
U_MOTOR = slice(12, 21)  # random motor command (model 1 fallback)
U_HAND_TRAJ = slice(21, 27)  # random hand trajectory (model 2 fallback)
U_TRAJ = slice(27, 33)  # random trajectory (model 3/4 fallback)
U_TIE = 33  # first of the ten tie-break draws
Z_MOTOR = slice(0, 9)  # motor noise
Z_TRAJ = slice(9, 15)  # trajectory noise (CONTEXTUAL_OUTPUT)

TIE_MOD1_NN = 0
TIE_MOD2_NN = 1
TIE_GOOD_CONTEXT = (2, 3)  # models 3, 4: nearest good context
TIE_INTEREST_SET = (4, 5)  # models 3, 4: interest_pt capped set
TIE_KNOWN_SET = 6  # contextual inverse: capped known-context set
TIE_KNOWN_PICK = 7  # contextual inverse: final pick among exact ties
TIE_IM_NEAREST = 8  # interest models: nearest previous goal
TIE_IM_IDENTICAL = 9  # contextual interest models: capped identical-goal set

PHASE2_BASE = 2**40
PHASE2_LEVEL_STRIDE = 2**24

HAND_SPACE, STICK_SPACE, TOY_SPACE = 0, 1, 2
MOD1, MOD2, MOD3, MOD4 = 0, 1, 2, 3
NO_LABEL = -1

MOTOR_BOUND = 1.0
SENSORY_BOUND = 1.5

HAND_COLS = list(range(2, 8))
STICK_COLS = list(range(8, 14))
TOY_COLS = [0, 1, 14, 15, 16]


def box(u: np.ndarray, bound: float) -> np.ndarray:
    """Map uniforms in [0, 1) into the box [-bound, bound]: bound * (2u - 1)."""
    return bound * (2.0 * u - 1.0)


def ordered_sum(values: Sequence[float]) -> float:
    """Sum in index order (left to right)."""
    total = float(values[0])
    for x in values[1:]:
        total = total + float(x)
    return total


def mean_in_order(values: Sequence[float]) -> float:
    """In-order sum divided by the count; NaN for an empty sequence (as numpy's mean)."""
    return ordered_sum(values) / len(values) if len(values) else math.nan


# ---------------------------------------------------------------------------------------------------------------------
# Choice rules (model.md §2.6, §2.8)


def uniform_index(u: float, k: int) -> int:
    """floor(u * k), clamped to k - 1."""
    return min(math.floor(u * k), k - 1)


def inverse_cdf(weights: Sequence[float], u: float) -> int:
    """The number of cumulative probabilities <= u, clamped to len - 1."""
    cumulative = 0.0
    count = 0
    for w in weights:
        cumulative = cumulative + float(w)
        if cumulative <= u:
            count += 1
    return min(count, len(weights) - 1)


def inverse_weights(v: Sequence[float]) -> list[float]:
    """(1/v) / sum(1/v) for all-nonzero v with a negative sum; -inf gives -0; NaN anywhere gives uniform weights."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = [np.float64(1.0) / np.float64(x) for x in v]
        total = inv[0]
        for x in inv[1:]:
            total = total + x
        w = [x / total for x in inv]
    if any(math.isnan(float(x)) for x in w):
        return [1.0 / len(v)] * len(v)
    return [float(x) for x in w]


def greedy(v: Sequence[float], eps: float, u: Sequence[float]) -> int:
    """Epsilon-greedy: uniform if sum(v) == 0 or u0 < eps, else the argmax (first index on ties)."""
    k = len(v)
    if ordered_sum(v) == 0 or u[0] < eps:
        return uniform_index(u[1], k)
    return int(np.argmax(np.asarray(v, dtype=np.float64)))


def prop(v: Sequence[float], eps: float, u: Sequence[float]) -> int:
    """The proportional rule (matching law) of the original, with negative values handled as in model.md §2.8.

    A NaN sum (impossible with the measures used: interests are finite and >= 0, competences in [-inf, 0]) is
    treated as uniform, consistently with :func:`prop_p0`.
    """
    k = len(v)
    total = ordered_sum(v)
    if total == 0 or math.isnan(total) or u[0] < eps:
        return uniform_index(u[1], k)
    if total > 0:
        return inverse_cdf([float(x) / total for x in v], u[2])
    for i, x in enumerate(v):
        if x == 0:
            return i
    return inverse_cdf(inverse_weights(v), u[2])


def greedy_p0(v: Sequence[float], eps: float) -> float:
    """Exact probability that :func:`greedy` picks index 0 of a pair."""
    if ordered_sum(v) == 0:
        return 0.5
    best = int(np.argmax(np.asarray(v, dtype=np.float64)))
    return (1.0 - eps) * float(best == 0) + eps / 2.0


def prop_p0(v: Sequence[float], eps: float) -> float:
    """Exact probability that :func:`prop` picks index 0 of a pair."""
    total = ordered_sum(v)
    if total == 0 or math.isnan(total):
        return 0.5
    if total > 0:
        return (1.0 - eps) * float(v[0]) / total + eps / 2.0
    for i, x in enumerate(v):
        if x == 0:
            return (1.0 - eps) * float(i == 0) + eps / 2.0
    return (1.0 - eps) * inverse_weights(v)[0] + eps / 2.0


# ---------------------------------------------------------------------------------------------------------------------
# Nearest neighbours with the project's tie rule (model.md §2.2)


def squared_distances(points: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances (n,) of points (n, d) to query (d,), summed over coordinates in order."""
    d2 = np.zeros(points.shape[0], dtype=np.float64)
    for j in range(points.shape[1]):
        diff = points[:, j] - query[j]
        d2 = d2 + diff * diff
    return d2


def pick_tied(tied: np.ndarray, u: float, tie_rule: TieRule) -> int:
    """One of the exactly tied indices (storage order): the first, or the r-th with r = min(floor(u t), t - 1)."""
    if tie_rule is TieRule.LOWEST_INDEX:
        return int(tied[0])
    return int(tied[uniform_index(u, len(tied))])


def nearest(d2: np.ndarray, u: float, tie_rule: TieRule) -> int:
    """Index of the nearest point, ties broken by the tie rule with draw u."""
    tied = np.flatnonzero(d2 == d2.min())
    return pick_tied(tied, u, tie_rule)


def capped_set(d2: np.ndarray, within: np.ndarray, cap: int | None, u: float, tie_rule: TieRule) -> np.ndarray:
    """Indices (sorted by storage order) of at most ``cap`` nearest points among those flagged ``within``.

    With more than ``cap`` candidates: D = the cap-th smallest squared distance among them; all points closer than D
    are kept, and ``need`` of the t points at exactly D: the first ones (LOWEST_INDEX), or those whose rank r' among
    the tied (storage order) satisfies (r' - r) mod t < need with r = min(floor(u t), t - 1) (RANDOM).
    """
    idx = np.flatnonzero(within)
    if cap is None or len(idx) <= cap:
        return idx
    dist = d2[idx]
    threshold = np.sort(dist)[cap - 1]
    closer = idx[dist < threshold]
    tied = idx[dist == threshold]
    need = cap - len(closer)
    t = len(tied)
    if tie_rule is TieRule.LOWEST_INDEX:
        kept = tied[:need]
    else:
        r = uniform_index(u, t)
        ranks = np.arange(t)
        kept = tied[((ranks - r) % t) < need]
    return np.sort(np.concatenate([closer, kept]))


# ---------------------------------------------------------------------------------------------------------------------
# Storage


class Rows:
    """A growable float64 table of fixed width, in arrival order."""

    def __init__(self, width: int) -> None:
        self.data = np.empty((64, width), dtype=np.float64)
        self.n = 0

    def append(self, row: np.ndarray) -> None:
        if self.n == self.data.shape[0]:
            bigger = np.empty((2 * self.n, self.data.shape[1]), dtype=np.float64)
            bigger[: self.n] = self.data
            self.data = bigger
        self.data[self.n] = row
        self.n += 1

    @property
    def values(self) -> np.ndarray:
        return self.data[: self.n]

    def __len__(self) -> int:
        return self.n


class SensorimotorModel:
    """A non-parametric (nearest-neighbour) sensorimotor model: stored (x, y) pairs (model.md §2.2-§2.3)."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        self.x = Rows(in_dim)
        self.y = Rows(out_dim)
        self.bootstrapped = False

    def __len__(self) -> int:
        return len(self.x)

    def update(self, x: np.ndarray, y: np.ndarray) -> None:
        """Store a sample; bootstrapped once a new outcome differs exactly from the previous one (model.md §2.3)."""
        if len(self.y) > 0 and not self.bootstrapped and not np.array_equal(y, self.y.values[-1]):
            self.bootstrapped = True
        self.x.append(x)
        self.y.append(y)

    def inverse_nn(self, goal: np.ndarray, u_tie: float, tie_rule: TieRule) -> np.ndarray:
        """The input part of the sample whose output is nearest to the goal."""
        j = nearest(squared_distances(self.y.values, goal), u_tie, tie_rule)
        return self.x.values[j].copy()


class ContextualModel(SensorimotorModel):
    """Models 3 and 4: outputs (cx, cy, d, dx, dy), with point competences and good contexts (model.md §2.4)."""

    def __init__(self, in_dim: int, tolerance: float, normaliser: float) -> None:
        super().__init__(in_dim, 5)
        self.tolerance = tolerance
        self.normaliser = normaliser
        self.comp = []  # point competence per sample
        self.good = []  # sample indices whose toy moved (|dy| > tolerance)

    def update(self, x: np.ndarray, y: np.ndarray) -> None:
        super().update(x, y)
        cx, cy, d, dx, dy = (float(v) for v in y)
        fx, fy = cx + dx, cy + dy
        moved = abs(dy) > self.tolerance
        cost = math.sqrt(fx * fx + fy * fy) + (0.0 if moved else d)
        self.comp.append(-cost / self.normaliser)
        if moved:
            self.good.append(len(self.y) - 1)

    @property
    def contexts(self) -> np.ndarray:
        return self.y.values[:, 0:2]

    def nearest_good(self, c: np.ndarray, u_tie: float, tie_rule: TieRule) -> tuple[int, float] | None:
        """(sample index, squared distance) of the nearest good context, or None if there is none."""
        if not self.good:
            return None
        good = np.asarray(self.good, dtype=np.int64)
        d2 = squared_distances(self.contexts[good], c)
        j = nearest(d2, u_tie, tie_rule)
        return int(good[j]), float(d2[j])


class GoalInterest:
    """Interest model of models 1 and 2 (model.md §2.5): goal memory, running progress P, interest |P|."""

    def __init__(self, normaliser: float, window: int) -> None:
        self.normaliser = normaliser
        self.window = window
        self.goals = Rows(6)
        self.reached = Rows(6)
        self.comp = []
        self.progress = 0.0

    @property
    def interest(self) -> float:
        return abs(self.progress)

    def update(self, goal: np.ndarray, reached: np.ndarray, u_nearest: float, tie_rule: TieRule) -> None:
        c = -math.sqrt(float(squared_distances(reached[None, :], goal)[0])) / self.normaliser
        if len(self.goals) > 0:
            j = nearest(squared_distances(self.goals.values, goal), u_nearest, tie_rule)
            previous = self.reached.values[j]
            c_j = -math.sqrt(float(squared_distances(previous[None, :], goal)[0])) / self.normaliser
            p = c - c_j
        else:
            p = 0.0
        self.progress = self.progress + (p - self.progress) / self.window
        self.goals.append(goal)
        self.reached.append(reached)
        self.comp.append(c)


class ContextInterest:
    """Interest model of models 3 and 4 (model.md §2.5, contextual progress switch)."""

    def __init__(self, config: Config) -> None:
        agent = config.agent
        self.normaliser = agent.im_toy_normaliser
        self.window = agent.im_window
        self.tolerance = agent.moved_tolerance
        self.mode = agent.contextual_progress
        self.identical_radius = agent.im_identical_goal_radius
        self.identical_cap = agent.im_identical_goal_cap
        self.goals = Rows(5)
        self.reached = Rows(5)
        self.comp = []
        self.progress = 0.0

    @property
    def interest(self) -> float:
        return abs(self.progress)

    def update(self, goal: np.ndarray, reached: np.ndarray, u_nearest: float, u_set: float, tie_rule: TieRule) -> None:
        cx, cy, d, dx, dy = (float(v) for v in reached)
        fx, fy = cx + dx, cy + dy
        cost = math.sqrt(fx * fx + fy * fy) + (0.0 if abs(dy) > self.tolerance else d)
        c_pt = -cost / self.normaliser
        if len(self.goals) > 0:
            goals = self.goals.values
            j = nearest(squared_distances(goals, goal), u_nearest, tie_rule)
            if self.mode is ContextualProgress.SIGNED_EQ3:
                p = c_pt - self.comp[j]
            else:
                d2 = squared_distances(goals, goals[j])
                within = d2 < self.identical_radius * self.identical_radius
                same = capped_set(d2, within, self.identical_cap, u_set, tie_rule)
                c_old = min(self.comp[i] for i in same)
                p = abs(c_pt - c_old)
        else:
            p = 0.0
        self.progress = self.progress + (p - self.progress) / self.window
        self.goals.append(goal)
        self.reached.append(reached)
        self.comp.append(c_pt)


# ---------------------------------------------------------------------------------------------------------------------
# The agent


def _nan(n: int) -> np.ndarray:
    return np.full(n, np.nan, dtype=np.float64)


class ReferenceAgent:
    """One agent of the ICDL 2016 model: four sensorimotor models, four interest models, the protocol's loops."""

    def __init__(self, config: Config, seed: int, condition: Condition) -> None:
        self.config = config
        self.seed = seed
        self.condition = condition
        self.streams = RandomStreams.from_seeds([seed])
        self._fresh_state()
        self.context = self._reset_draw(0)  # the toy's initial placement (same draw as bootstrap movement 0)

    # -- state ----------------------------------------------------------------------------------------------------

    def _fresh_state(self) -> None:
        agent = self.config.agent
        tol = agent.moved_tolerance
        self.sm = [
            SensorimotorModel(9, 6),
            SensorimotorModel(6, 6),
            ContextualModel(6, tol, agent.toy_normaliser),
            ContextualModel(6, tol, agent.toy_normaliser),
        ]
        self.im = [
            GoalInterest(agent.im_hand_normaliser, agent.im_window),
            GoalInterest(agent.im_hand_normaliser, agent.im_window),
            ContextInterest(self.config),
            ContextInterest(self.config),
        ]
        self.context_was_new = [True, True]  # models 3, 4

    def snapshot(self) -> dict:
        """A deep copy of the whole mutable state."""
        return copy.deepcopy(
            {"sm": self.sm, "im": self.im, "context_was_new": self.context_was_new, "context": self.context}
        )

    def restore(self, snap: dict) -> None:
        """Set the state to a deep copy of a snapshot."""
        snap = copy.deepcopy(snap)
        self.sm = snap["sm"]
        self.im = snap["im"]
        self.context_was_new = snap["context_was_new"]
        self.context = snap["context"]

    def interests(self) -> np.ndarray:
        """The four model interests I1..I4."""
        return np.array([im.interest for im in self.im], dtype=np.float64)

    def space_interests(self) -> np.ndarray:
        """(I1, I2, I3 + I4) (model.md §2.6)."""
        i = [im.interest for im in self.im]
        return np.array([i[0], i[1], i[2] + i[3]], dtype=np.float64)

    # -- environment ----------------------------------------------------------------------------------------------

    def _reset_draw(self, k: int) -> np.ndarray:
        return reset_context(self.streams, k, self.config.env, torch.float64)[0].numpy().copy()

    def _draws(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        u = self.streams.uniform(k, Purpose.STEP_UNIFORM, NUM_UNIFORM)[0].numpy().copy()
        z = self.streams.normal(k, Purpose.STEP_NORMAL, NUM_NORMAL)[0].numpy().copy()
        return u, z

    def _execute(self, k: int, motor: np.ndarray) -> tuple[np.ndarray, bool]:
        """Run one movement from the current context; the toy keeps its final position. Returns (s, stick_grasped)."""
        env = self.config.env
        noise = handle_noise(self.streams, k, env) if env.stick.handle_noise > 0 else None
        outcome = rollout(
            torch.tensor(motor, dtype=torch.float64)[None, :],
            torch.tensor(self.context, dtype=torch.float64)[None, :],
            env,
            noise=noise,
        )
        sensory = outcome.sensory[0].numpy().copy()
        self.context = outcome.final_toy[0].numpy().copy()
        return sensory, bool(outcome.stick_grasped[0])

    def _flags(self, sensory: np.ndarray) -> spaces.PathFlags:
        return spaces.path_flags(torch.tensor(sensory, dtype=torch.float64)[None, :], self.config.agent.moved_tolerance)

    # -- sensorimotor updates (model.md §2.10) ------------------------------------------------------------------------

    def _route(self, motor: np.ndarray, sensory: np.ndarray, stick_grasped: bool) -> int:
        """Update the SM models with one movement; return the label (3: model 4; 2: model 3 and moved; -1)."""
        hand = sensory[HAND_COLS]
        stick = sensory[STICK_COLS]
        toy = sensory[TOY_COLS]
        self.sm[MOD1].update(motor, hand)
        self.sm[MOD2].update(hand, stick)
        if self.config.agent.routing is Routing.TOOL_PATH:
            tool = bool(self._flags(sensory).tool_path[0])
        else:
            tool = bool(stick_grasped)
        if tool:
            self.sm[MOD4].update(stick, toy)
            return MOD4
        self.sm[MOD3].update(hand, toy)
        return MOD3 if abs(float(sensory[16])) > self.config.agent.moved_tolerance else NO_LABEL

    def clear_and_replay(
        self,
        motors: Sequence[Sequence[float]],
        sensories: Sequence[Sequence[float]],
        stick_grasped: Sequence[bool],
        n: int,
    ) -> None:
        """Forget everything, then feed the first n logged phase-1 movements to the SM models (model.md §3.3 step 2)."""
        self._fresh_state()
        n = min(int(n), len(motors))
        for i in range(n):
            motor = np.asarray(motors[i], dtype=np.float64)
            sensory = np.asarray(sensories[i], dtype=np.float64)
            self._route(motor, sensory, bool(stick_grasped[i]))

    # -- bootstrap (model.md §2.11) -----------------------------------------------------------------------------------

    def bootstrap(self) -> None:
        """Random motor babbling; SM updates only."""
        period = self.config.protocol.reset_period
        for b in range(self.config.protocol.bootstrap):
            k = b
            if b % period == 0:
                self.context = self._reset_draw(k)
            motor = box(self.streams.uniform(k, Purpose.BOOTSTRAP_MOTOR, 9)[0].numpy().copy(), MOTOR_BOUND)
            sensory, grasped = self._execute(k, motor)
            self._route(motor, sensory, grasped)

    # -- measures for the strategy choice (model.md §2.4, §2.8) -------------------------------------------------------

    def competence_for_context(self, model: int, good: tuple[int, float] | None) -> float:
        """competence_for_context of model 3 or 4, given its nearest good context query."""
        if len(self.sm[model]) == 0:
            return -math.inf
        if good is not None:
            return -math.sqrt(good[1]) / self.config.agent.toy_normaliser
        return self.config.agent.competence_no_grasp

    def interest_pt(self, model: int, c: np.ndarray, good: tuple[int, float] | None, u_set: float) -> float:
        """interest_pt of model 3 or 4 at context c (means are in-order sums divided by the count)."""
        agent = self.config.agent
        sm = self.sm[model]
        if len(sm) == 0:
            return agent.interest_empty_value
        d2 = squared_distances(sm.contexts, c)
        within = d2 < agent.interest_radius * agent.interest_radius
        chosen = capped_set(d2, within, agent.interest_cap, u_set, agent.tie_rule)  # sorted by time
        n = len(chosen)
        if n >= agent.interest_min_samples:
            v = np.array([sm.comp[i] for i in chosen], dtype=np.float64)
            h = n // 2
            return abs(mean_in_order(v[h:]) - mean_in_order(v[:h]))
        if good is not None:
            d = math.sqrt(good[1]) / agent.interest_distance_normaliser
            return agent.interest_new_value_at_zero if d == 0 else 1.0 / d
        return agent.interest_empty_value

    def _choose_strategy(self, c: np.ndarray, goods: list, u: np.ndarray) -> tuple[int, np.ndarray, float]:
        """(strategy 0 hand / 1 tool, measure (2,), p_hand)."""
        eps = self.config.agent.strategy_epsilon
        triple = u[U_STRATEGY]
        tie = u[U_TIE:]
        cond = self.condition
        if cond is Condition.RANDOM:
            return uniform_index(triple[1], 2), _nan(2), 0.5
        if cond in (Condition.GC, Condition.MC):
            v = [self.competence_for_context(MOD3 + i, goods[i]) for i in range(2)]
        else:
            v = [self.interest_pt(MOD3 + i, c, goods[i], tie[TIE_INTEREST_SET[i]]) for i in range(2)]
        if cond in (Condition.GC, Condition.GI):
            return greedy(v, eps, triple), np.array(v, dtype=np.float64), greedy_p0(v, eps)
        return prop(v, eps, triple), np.array(v, dtype=np.float64), prop_p0(v, eps)

    # -- inference chain (model.md §2.3, §2.4, §2.9) ------------------------------------------------------------------

    def _mod1_inverse(self, hand_goal: np.ndarray, explore: bool, u: np.ndarray, z: np.ndarray) -> np.ndarray:
        sm = self.sm[MOD1]
        if not sm.bootstrapped:
            return box(u[U_MOTOR], MOTOR_BOUND)
        m = sm.inverse_nn(hand_goal, u[U_TIE + TIE_MOD1_NN], self.config.agent.tie_rule)
        if explore:
            m = m + self.config.agent.exploration_noise * z[Z_MOTOR]
        return np.clip(m, -MOTOR_BOUND, MOTOR_BOUND)

    def _mod2_inverse(self, stick_goal: np.ndarray, u: np.ndarray) -> np.ndarray:
        sm = self.sm[MOD2]
        if not sm.bootstrapped:
            return box(u[U_HAND_TRAJ], SENSORY_BOUND)
        h = sm.inverse_nn(stick_goal, u[U_TIE + TIE_MOD2_NN], self.config.agent.tie_rule)
        return np.clip(h, -SENSORY_BOUND, SENSORY_BOUND)

    def _contextual_inverse(self, model: int, c: np.ndarray, good: tuple[int, float] | None, u: np.ndarray):
        """The trajectory (6,) inferred by model 3 or 4 for context c; updates its context_was_new flag."""
        agent = self.config.agent
        sm = self.sm[model]
        tie = u[U_TIE:]
        if not sm.bootstrapped:  # empty or not bootstrapped: random; context_was_new keeps its value
            return box(u[U_TRAJ], SENSORY_BOUND)
        d2 = squared_distances(sm.contexts, c)
        r2 = agent.known_context_radius * agent.known_context_radius
        if not float(d2.min()) <= r2:  # new context
            self.context_was_new[model - MOD3] = True
            if good is None:
                return box(u[U_TRAJ], SENSORY_BOUND)
            return np.clip(sm.x.values[good[0]].copy(), -SENSORY_BOUND, SENSORY_BOUND)
        self.context_was_new[model - MOD3] = False
        within = d2 <= r2
        comp = np.asarray(sm.comp, dtype=np.float64)
        if agent.known_context_choice is KnownContextChoice.PENALISED_NEAREST:
            cand = capped_set(d2, within, agent.known_context_cap, tie[TIE_KNOWN_SET], agent.tie_rule)
            score = comp[cand] - np.sqrt(d2[cand]) / agent.toy_normaliser
        else:
            cand = np.flatnonzero(within)
            score = comp[cand]
        top = cand[score == score.max()]
        top = top[d2[top] == d2[top].min()]
        j = pick_tied(top, tie[TIE_KNOWN_PICK], agent.tie_rule)
        return np.clip(sm.x.values[j].copy(), -SENSORY_BOUND, SENSORY_BOUND)

    def _infer(self, controller: int, goal: np.ndarray, c: np.ndarray, goods: list, u: np.ndarray, z: np.ndarray):
        """The motor command (9,) for the goal, down the chain of the controller."""
        agent = self.config.agent
        explore = True
        if controller == MOD1:
            hand_goal = goal
        elif controller == MOD2:
            hand_goal = self._mod2_inverse(goal, u)
        else:
            traj = self._contextual_inverse(controller, c, goods[controller - MOD3], u)
            if agent.noise_placement is NoisePlacement.MOTOR_IF_KNOWN:
                explore = not self.context_was_new[controller - MOD3]
            else:
                traj = np.clip(traj + agent.exploration_noise * z[Z_TRAJ], -SENSORY_BOUND, SENSORY_BOUND)
                explore = agent.noise_placement is NoisePlacement.BOTH_LEVELS
            hand_goal = self._mod2_inverse(traj, u) if controller == MOD4 else traj
        return self._mod1_inverse(hand_goal, explore, u, z)

    # -- one learner iteration -------------------------------------------------------------------------------------

    def _step(self, k: int, space: int, u: np.ndarray, z: np.ndarray) -> dict:
        """Goal, controller, inference, movement, SM and IM updates for a given space (model.md §2.12 steps 2, 4-7)."""
        agent = self.config.agent
        tie = u[U_TIE:]
        c = self.context.copy()
        measure = _nan(2)
        p_hand = math.nan
        goods = [None, None]
        if space == HAND_SPACE or space == STICK_SPACE:
            goal = box(u[U_GOAL], SENSORY_BOUND)
            controller = MOD1 if space == HAND_SPACE else MOD2
            goal_record = goal.copy()
        else:
            goal = np.array([c[0], c[1], 0.0, -c[0], -c[1]], dtype=np.float64)
            goal_record = np.append(goal, np.nan)
            goods = [self.sm[MOD3 + i].nearest_good(c, tie[TIE_GOOD_CONTEXT[i]], agent.tie_rule) for i in range(2)]
            strategy, measure, p_hand = self._choose_strategy(c, goods, u)
            controller = MOD3 + strategy
        motor = self._infer(controller, goal, c, goods, u, z)
        sensory, grasped = self._execute(k, motor)
        label = self._route(motor, sensory, grasped)
        if controller in (MOD1, MOD2) or label == controller or label == NO_LABEL:
            if controller == MOD1:
                self.im[MOD1].update(goal, sensory[HAND_COLS], tie[TIE_IM_NEAREST], agent.tie_rule)
            elif controller == MOD2:
                self.im[MOD2].update(goal, sensory[STICK_COLS], tie[TIE_IM_NEAREST], agent.tie_rule)
            else:
                self.im[controller].update(
                    goal, sensory[TOY_COLS], tie[TIE_IM_NEAREST], tie[TIE_IM_IDENTICAL], agent.tie_rule
                )
        return {
            "k": k,
            "space": space,
            "controller": controller,
            "goal": goal_record,
            "context": c,
            "motor": motor,
            "sensory": sensory,
            "stick_grasped": grasped,
            "label": label,
            "space_interest": self.space_interests(),
            "model_interest": self.interests(),
            "measure": measure,
            "p_hand": p_hand,
        }

    def phase1_iteration(self, t: int) -> dict:
        """Phase-1 iteration t (1-based), including the reset before acting when t % reset_period == 0."""
        k = self.config.protocol.bootstrap + t - 1
        if t % self.config.protocol.reset_period == 0:
            self.context = self._reset_draw(k)
        u, z = self._draws(k)
        space = prop(self.space_interests(), self.config.agent.space_epsilon, u[U_SPACE])
        record = self._step(k, space, u, z)
        record["t"] = t
        return record

    # -- phase 2 (model.md §3.3) --------------------------------------------------------------------------------------

    def phase2(self, level: int) -> dict:
        """The problems in order on the current agent, space forced to S_Block, learning on."""
        protocol = self.config.protocol
        j = 0
        success = []
        attempts = []
        problems = []
        for problem in protocol.problems:
            self.context = np.array(problem.position, dtype=np.float64)
            trials = []
            solved_at = None
            for a in range(protocol.attempts):
                k = PHASE2_BASE + level * PHASE2_LEVEL_STRIDE + j
                j += 1
                u, z = self._draws(k)
                record = self._step(k, TOY_SPACE, u, z)
                flags = self._flags(record["sensory"])
                trials.append(
                    {
                        "chosen": record["controller"] - MOD3,
                        "tool_outcome": bool(flags.tool_path[0]),
                        "p_hand": record["p_hand"],
                        "measure": record["measure"],
                        "k": k,
                        "context": record["context"],
                        "motor": record["motor"],
                        "sensory": record["sensory"],
                        "label": record["label"],
                    }
                )
                if bool(flags.toy_moved[0]):
                    solved_at = a
                    break
            success.append(solved_at is not None)
            attempts.append(protocol.attempts if solved_at is None else solved_at)
            problems.append(trials)
        return {"success": success, "attempts": attempts, "problems": problems}


def run_reference(config: Config, seed: int, condition: Condition) -> dict:
    """Bootstrap, phase 1, then phase 2 at each experience level (in the order of ``config.protocol.experience``)."""
    protocol = config.protocol
    agent = ReferenceAgent(config, seed, condition)
    agent.bootstrap()
    levels = set(protocol.experience)
    continue_mode = protocol.phase2_start is Phase2Start.CONTINUE
    snapshots = {}
    if continue_mode and 0 in levels:
        snapshots[0] = agent.snapshot()
    phase1 = []
    for t in range(1, protocol.phase1_iterations + 1):
        phase1.append(agent.phase1_iteration(t))
        if continue_mode and t in levels:
            snapshots[t] = agent.snapshot()
    phase2 = []
    for n in protocol.experience:
        level_agent = ReferenceAgent(config, seed, condition)
        if continue_mode:
            level_agent.restore(snapshots[n])
        else:
            level_agent.clear_and_replay(
                [r["motor"] for r in phase1], [r["sensory"] for r in phase1], [r["stick_grasped"] for r in phase1], n
            )
        result = level_agent.phase2(n)
        result["level"] = n
        phase2.append(result)
    return {"phase1": phase1, "phase2": phase2}
