"""Nearest-neighbour inverse models, batched over agents (model.md §2.3–§2.4, §2.9).

* Model 1 (motor -> S_Hand) and model 2 (S_Hand -> S_Stick), explauto's NonParametric: the stored sample whose
  outcome is nearest to the query gives its input ("motor" part), with Gaussian exploration noise in explore mode.
* Models 3 and 4 (S_Hand or S_Stick -> S_Block), explauto's ContextNonParametric: replay the trajectory of the
  nearest good context for a new context, or the best stored trajectory around a known context.

A model that has no sample, or has not yet seen two different outcomes ("not bootstrapped"), returns a uniformly
random input from its declared box; the caller supplies those uniform vectors from the agent's stream.
"""

from __future__ import annotations

import torch

from torchtool import spaces
from torchtool.config import AgentConfig
from torchtool.memory import ContextMemory, SampleMemory
from torchtool.models import neighbours


def motor_inverse(
    samples: SampleMemory,
    hand_goal: torch.Tensor,
    rows: torch.Tensor,
    explore: torch.Tensor,
    noise: torch.Tensor,
    random_motor: torch.Tensor,
    config: AgentConfig,
    draw: torch.Tensor,
) -> torch.Tensor:
    """Model 1's inverse: the motor command (A, 9) for an S_Hand goal (A, 6) (model.md §2.3).

    Args:
        samples: the shared sample memory.
        hand_goal: (A, 6) the goal in S_Hand.
        rows: (R,) int64 the agents that need a command.
        explore: (A,) bool, explore mode: add ``exploration_noise * noise`` to the nearest sample's command.
        noise: (A, 9) standard-normal draws.
        random_motor: (A, 9) uniform commands in [-1, 1]^9 for a model that cannot infer yet.
        config: the agent configuration (tie rule, noise std).
        draw: (A,) float64 tie-break draw.
    """
    index, _ = neighbours.nearest(samples.hand, samples.count, hand_goal, rows, config.tie_rule, draw)
    motor = neighbours.gather_rows(samples.motor, index)
    motor = torch.where(explore[:, None], motor + config.exploration_noise * noise, motor)
    ready = (samples.count > 0) & samples.hand_bootstrapped
    motor = torch.where(ready[:, None], motor, random_motor)
    return motor.clamp(-spaces.MOTOR_BOUND, spaces.MOTOR_BOUND)


def stick_inverse(
    samples: SampleMemory,
    stick_goal: torch.Tensor,
    rows: torch.Tensor,
    random_hand: torch.Tensor,
    config: AgentConfig,
    draw: torch.Tensor,
) -> torch.Tensor:
    """Model 2's inverse, always in exploit mode: the S_Hand trajectory (A, 6) for an S_Stick goal (A, 6).

    Searched for the agents ``rows`` (R,) only. ``random_hand`` (A, 6), uniform in [-1.5, 1.5]^6, is returned while
    model 2 cannot infer (model.md §2.3, §2.9). Demonstrated rows (:meth:`SampleMemory.demonstrate_`) are searched too;
    one is returned when it is strictly nearer than every own movement (exact ties go to the agent's own movement).
    """
    index, sq = neighbours.nearest(samples.stick, samples.count, stick_goal, rows, config.tie_rule, draw)
    shown = rows[samples.demonstrated[rows] > 0]
    if shown.numel():  # demonstrated rows (the modeling setting): taken when strictly nearer than every own movement
        view, capacity = samples.demonstration_view(samples.stick)
        demo, demo_sq = neighbours.nearest(
            view.contiguous(), samples.demonstrated, stick_goal, shown, config.tie_rule, draw
        )
        nearer = (demo >= 0) & (demo_sq < sq)
        index = torch.where(nearer, capacity - 1 - demo, index)
    hand = neighbours.gather_rows(samples.hand, index)
    ready = (samples.count > 0) & samples.stick_bootstrapped
    hand = torch.where(ready[:, None], hand, random_hand)
    return hand.clamp(-spaces.SENSORY_BOUND, spaces.SENSORY_BOUND)


def contextual_inverse(
    memory: ContextMemory,
    context: torch.Tensor,
    good_slot: torch.Tensor,
    rows: torch.Tensor,
    trajectories: torch.Tensor,
    random_trajectory: torch.Tensor,
    config: AgentConfig,
    draw_cap: torch.Tensor,
    draw_pick: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Model 3's or 4's inverse for the goal "bring the toy at c to the origin" (model.md §2.4, steps 1–3).

    A new context (no stored context within the radius) replays the trajectory of the sample at the nearest good
    context, without noise, or a random trajectory if there is no good context. A known context replays the best
    stored trajectory around c (:func:`~torchtool.models.neighbours.contextual_choice`).

    Args:
        memory: the model's memory.
        context: (A, 2) the current context.
        good_slot: (A,) the nearest good context's slot (from :func:`~torchtool.models.neighbours.context_measures`).
        rows: (R,) int64 the agents that use this model now.
        trajectories: (A, 6, N) the sample memory's buffer of the model's input space (S_Hand for model 3,
            S_Stick for model 4).
        random_trajectory: (A, 6) uniform in [-1.5, 1.5]^6, returned while the model cannot infer or when the
            context is new and no good context exists.
        config: the agent configuration.
        draw_cap: (A,) float64 tie-break draw for the capped set of known-context neighbours.
        draw_pick: (A,) float64 tie-break draw for the chosen sample.

    Returns:
        ``(trajectory, context_was_new)``: (A, 6) the trajectory to pass down the chain (``random_trajectory``'s for
        the agents not in ``rows``), and (A,) bool the model's ``context_was_new`` flag after this call (unchanged
        where the model cannot infer).
    """
    slot, new = neighbours.contextual_choice(memory, context, rows, config, draw_cap, draw_pick)
    # The sample replayed: the nearest good context's for a new context, the best one around a known context.
    good_sample = neighbours.gather_rows(memory.good_sample, good_slot)
    replayed = torch.where(new, good_sample, neighbours.gather_rows(memory.sample, slot))
    trajectory = neighbours.gather_rows(trajectories, replayed, rows, random_trajectory)
    ready = (memory.count > 0) & memory.bootstrapped
    use_random = ~ready | (new & (memory.good_count == 0))  # cannot infer yet, or a new context and no good one
    trajectory = torch.where(use_random[:, None], random_trajectory, trajectory)
    was_new = torch.where(ready, new, memory.context_was_new)
    return trajectory.clamp(-spaces.SENSORY_BOUND, spaces.SENSORY_BOUND), was_new
