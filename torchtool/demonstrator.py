"""The experimenter of the modeling setting: a motor command that retrieves the toy with the stick.

See docs/model.md "Social scaffolding".

The experimenter is not the learner: it knows the playground and optimises a motor command through it. The hand
trajectory, and the magnet's while the stick is held, are differentiable in the motor command
(:mod:`torchtool.env.playground`), but the grasp and the capture are not, so the search descends a smooth surrogate
from ``starts`` seeded random commands at once, with Adam:

    loss(m) = relu(softmin_t ‖hand_t − handle‖ − r_grasp / 2) + softmin_t (‖magnet_t − toy‖ + [t before the grasp])

where magnet_t is the tip of a stick held along the last link (hand_t + L · direction_t), softmin_t a log-sum-exp
minimum over the 50 steps at temperature 0.02, and [t before the grasp] adds 1 while the hand has not yet been within
the grasp radius of the handle (the stick is still at rest then). Each end point is then checked in the real
playground, in the agent's dtype and environment: the stick grasped, the toy captured by the magnet (not by the
hand) and moved (|dy| > tolerance, the success of phase 2). The demonstration is the passing start of lowest loss.

The result depends only on the environment, the toy position, the dtype, the number of starts and the seed, never on
an agent, so it is computed once and cached.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import torch

from torchtool import spaces
from torchtool.config import EnvConfig, is_integer
from torchtool.env import arm, dmp, rollout

TEMPERATURE = 0.02
"""Temperature of the soft minima over time steps (our choice: about a fifth of the capture radius)."""
STEPS = 400
"""Adam steps of the search (our choice; measured: 8 to 13 of 64 starts pass at problems A, B, C)."""
LEARNING_RATE = 0.02
"""Adam's step size on the motor parameters in [-1, 1] (our choice)."""


class DemonstrationError(RuntimeError):
    """No start of the experimenter's search captured the toy."""


@dataclass(frozen=True)
class Demonstration:
    """One successful tool retrieval at a toy position, as the experimenter performed it.

    Attributes:
        position: the toy position (x, y), the context of the movement.
        motor: (9,) the experimenter's motor command (never given to the agent).
        sensory: (17,) the sensory vector of the movement: what the agent sees (S_Hand, S_Stick, S_Block).
        loss: the surrogate loss of the command.
        passing: how many of the starts captured the toy.
    """

    position: tuple[float, float]
    motor: torch.Tensor
    sensory: torch.Tensor
    loss: float
    passing: int


def surrogate(motor: torch.Tensor, toy: torch.Tensor, config: EnvConfig) -> torch.Tensor:
    """The smooth loss (S,) of motor commands (S, 9) for capturing the toy at ``toy`` (2,) with the stick."""
    joints = dmp.trajectory(motor.clamp(-1.0, 1.0), config.dmp)
    limit = config.arm.joint_limit
    pose = arm.arm_pose(joints.clamp(-limit, limit), config.arm)
    stick = config.stick
    handle_x, handle_y = stick.handle_rest
    to_handle = torch.hypot(pose.hand_x - handle_x, pose.hand_y - handle_y)  # (S, T)
    grasped = torch.cummax(to_handle < stick.grasp_radius, dim=-1).values
    magnet_x = pose.hand_x + stick.length * pose.direction_x
    magnet_y = pose.hand_y + stick.length * pose.direction_y
    to_toy = torch.hypot(magnet_x - toy[0], magnet_y - toy[1]) + (~grasped).to(motor.dtype)

    def softmin(values: torch.Tensor) -> torch.Tensor:
        return -TEMPERATURE * torch.logsumexp(-values / TEMPERATURE, dim=1)

    return torch.relu(softmin(to_handle) - stick.grasp_radius / 2) + softmin(to_toy)


def captures(motor: torch.Tensor, position: torch.Tensor, config: EnvConfig, tolerance: float) -> torch.Tensor:
    """(S,) bool: the commands (S, 9) grasp the stick and retrieve the toy at ``position`` (2,) with the magnet."""
    outcome = rollout(motor, position.expand(motor.shape[0], 2).clone(), config)
    moved = spaces.path_flags(outcome.sensory, tolerance).toy_moved
    return outcome.stick_grasped & outcome.toy_captured_by_magnet & ~outcome.toy_grasped_by_hand & moved


def find(
    config: EnvConfig,
    position: tuple[float, float],
    dtype: torch.dtype = torch.float32,
    starts: int = 64,
    seed: int = 0,
    tolerance: float = 1e-4,
) -> Demonstration:
    """The experimenter's demonstration at a toy position (cached; see the module docstring).

    Each call returns its own copies of the demonstration's tensors, so a caller's in-place change leaves what later
    callers are shown as it was. The search runs with gradients even under ``torch.no_grad`` or
    ``torch.inference_mode``.

    Raises:
        DemonstrationError: if no start passes the check in the playground.
        ValueError: for ``starts`` not a positive integer, or a playground with the held stick's angle noise
            (``stick.handle_noise`` > 0): the search and its check are deterministic, and a demonstration under noise
            is not defined here.
    """
    if not is_integer(starts) or starts < 1:
        raise ValueError(f"demonstrator: starts: expected a positive number of starts, got {starts!r}")
    if config.stick.handle_noise > 0:
        raise ValueError(
            f"demonstrator: the experimenter's demonstration is searched in a playground without the stick's angle "
            f"noise; got stick.handle_noise = {config.stick.handle_noise:g} (the modeling setting needs 0)"
        )
    found = _search(config, tuple(position), dtype, int(starts), seed, tolerance)
    return dataclasses.replace(found, motor=found.motor.clone(), sensory=found.sensory.clone())


@functools.cache  # a few entries per (starts, seed) and problem; each a few hundred bytes
def _search(
    config: EnvConfig, position: tuple[float, float], dtype: torch.dtype, starts: int, seed: int, tolerance: float
) -> Demonstration:
    """:func:`find`'s search, cached; its tensors are never handed out (``find`` gives copies)."""
    with torch.inference_mode(False), torch.enable_grad():  # tensors made here take part in autograd
        return _descend(config, position, dtype, starts, seed, tolerance)


def _descend(
    config: EnvConfig, position: tuple[float, float], dtype: torch.dtype, starts: int, seed: int, tolerance: float
) -> Demonstration:
    """The search itself (the module docstring), with gradients on."""
    generator = torch.Generator().manual_seed(seed)
    motor = 2.0 * torch.rand(starts, spaces.MOTOR_DIM, generator=generator, dtype=torch.float64) - 1.0
    motor.requires_grad_(True)
    toy = torch.tensor(position, dtype=torch.float64)
    optimiser = torch.optim.Adam([motor], lr=LEARNING_RATE)
    for _ in range(STEPS):
        optimiser.zero_grad()
        surrogate(motor, toy, config).sum().backward()
        optimiser.step()
        with torch.no_grad():
            motor.clamp_(-1.0, 1.0)
    with torch.no_grad():
        loss = surrogate(motor, toy, config)
        candidates = motor.detach().to(dtype)
        passing = captures(candidates, toy.to(dtype), config, tolerance)
    if not bool(passing.any()):
        raise DemonstrationError(
            f"demonstrator: none of {starts} starts (seed {seed}) captured the toy at {position}; raise "
            "social.demonstrator_starts"
        )
    best = int(torch.where(passing, loss, float("inf")).argmin())
    command = candidates[best]
    sensory = rollout(command[None], toy.to(dtype)[None], config).sensory[0]
    return Demonstration(position, command, sensory, float(loss[best]), int(passing.sum()))
