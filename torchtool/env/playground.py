"""The playground: arm + stick + toy over one movement, batched over agents (model.md §1).

:func:`rollout` runs A movements at once. Within each of the T = 50 steps the order is arm, then stick (using this
step's hand), then toy (using this step's hand and magnet) (model.md §1.6); since the grasps are "the first step at
which a condition holds", they are computed for all steps at once as masks, with no loop over time.

Differentiability. The DMP (linear), the arm (smooth) and a held stick (a rigid extension of the last link) are
differentiable in the motor parameters; ``torch.autograd`` gives exact gradients of ``Outcome.hand`` and, while the
stick is held, of ``Outcome.magnet``, wherever no joint is clipped. These outputs are piecewise and have no useful
gradient: the grasp steps and every flag (``stick_grasped``, ``toy_grasped_by_hand``,
``toy_captured_by_magnet``, ``tool_path``), the switch of the magnet and toy trajectories at a grasp, the
clipping of joints to [-1, 1] and of samples to [-1.5, 1.5], and the min-distance dimension (a minimum over steps,
with an effector chosen by a flag).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from torchtool import spaces
from torchtool.config import DEFAULT_PROFILE, EnvConfig, Profile, parse_profile
from torchtool.env import arm, dmp
from torchtool.rng import Purpose, RandomStreams

_FLOAT_DTYPES = (torch.float32, torch.float64)


@dataclass(frozen=True)
class Outcome:
    """What happened in A movements. T = 50 steps.

    The per-step trajectories that the sensory vector does not need (``hand``, ``magnet``, ``toy``,
    ``toy_mode``, ``hand_angle``) are assembled on first access, so a learner that reads only ``sensory`` and the
    flags does not pay for them.

    Attributes:
        sensory: (A, 17) the sensory vector, laid out as in :mod:`torchtool.spaces` (model.md §1.8).
        joints: (A, T, 3) DMP output, before clipping (units of pi).
        stick_held: (A, T) bool, the stick is held at the end of the step.
        stick_grasped: (A,) bool, the stick was grasped during the movement.
        toy_grasped_by_hand: (A,) bool, the toy was held by the hand at some step.
        toy_captured_by_magnet: (A,) bool, the toy was held by the magnet at some step.
        tool_path: (A,) bool, the original's tool-path heuristic (model.md §1.7 step 5).
        final_toy: (A, 2) the toy's position after the last step, not clipped: where it stays (model.md §1.7 step 7).
        context: (A, 2) the toy position before the movement.
        hand_x, hand_y, magnet_x, magnet_y: (A, T) coordinate planes of the hand and magnet trajectories.
        last_link_angle: (A, T) the last link's cumulative angle, units of pi, not wrapped.
        hand_from: (A,) first step at which the hand holds the toy (T if never).
        magnet_from: (A,) first step at which the magnet holds the toy (T if never).
    """

    sensory: torch.Tensor
    joints: torch.Tensor
    stick_held: torch.Tensor
    stick_grasped: torch.Tensor
    toy_grasped_by_hand: torch.Tensor
    toy_captured_by_magnet: torch.Tensor
    tool_path: torch.Tensor
    final_toy: torch.Tensor
    context: torch.Tensor
    hand_x: torch.Tensor
    hand_y: torch.Tensor
    magnet_x: torch.Tensor
    magnet_y: torch.Tensor
    last_link_angle: torch.Tensor
    hand_from: torch.Tensor
    magnet_from: torch.Tensor

    @functools.cached_property
    def hand(self) -> torch.Tensor:
        """(A, T, 2) hand position per step."""
        return torch.stack([self.hand_x, self.hand_y], dim=-1)

    @functools.cached_property
    def hand_angle(self) -> torch.Tensor:
        """(A, T) last-link angle per step, units of pi wrapped to [-1, 1) (model.md §1.3)."""
        return arm.wrap_angle(self.last_link_angle)

    @functools.cached_property
    def magnet(self) -> torch.Tensor:
        """(A, T, 2) the stick's magnetic end per step."""
        return torch.stack([self.magnet_x, self.magnet_y], dim=-1)

    @functools.cached_property
    def toy(self) -> torch.Tensor:
        """(A, T, 2) toy position per step."""
        steps = torch.arange(self.hand_x.shape[1], device=self.hand_x.device)
        by_hand, by_magnet = _holders(steps, self.hand_from, self.magnet_from)
        toy_x = torch.where(by_hand, self.hand_x, torch.where(by_magnet, self.magnet_x, self.context[:, 0:1]))
        toy_y = torch.where(by_hand, self.hand_y, torch.where(by_magnet, self.magnet_y, self.context[:, 1:2]))
        return torch.stack([toy_x, toy_y], dim=-1)

    @functools.cached_property
    def toy_mode(self) -> torch.Tensor:
        """(A, T) int8 toy state per step: 0 free, 1 held by the hand, 2 held by the magnet (model.md §1.5)."""
        steps = torch.arange(self.hand_x.shape[1], device=self.hand_x.device)
        by_hand, by_magnet = _holders(steps, self.hand_from, self.magnet_from)
        return by_hand.to(torch.int8) + 2 * by_magnet.to(torch.int8)


def _holders(steps: torch.Tensor, hand_from: torch.Tensor, magnet_from: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Masks (..., T) of the steps at which the hand, respectively the magnet, holds the toy."""
    by_hand = steps >= hand_from[..., None]
    by_magnet = (steps >= magnet_from[..., None]) & ~by_hand
    return by_hand, by_magnet


def _as_float_tensor(name: str, value: object, dim: int) -> torch.Tensor:
    """Validate an (A, dim) float32/float64 input, naming the argument in the error."""
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value)
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor (or numpy array) of shape (A, {dim}), got {type(value)}")
    if value.dtype not in _FLOAT_DTYPES:
        raise ValueError(f"{name}: expected dtype float32 or float64, got {value.dtype}")
    if value.dim() != 2 or value.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (A, {dim}), got {tuple(value.shape)}")
    if not bool(torch.isfinite(value).all()):
        bad = int((~torch.isfinite(value)).any(dim=1).nonzero()[0, 0])
        raise ValueError(f"{name}: expected finite values, got NaN or infinity (first in row {bad})")
    return value


def _first_true(mask: torch.Tensor) -> torch.Tensor:
    """Index of the first True along the last dim (..., T) -> (...,), or T where there is none."""
    first = mask.to(torch.uint8).argmax(dim=-1, keepdim=True)  # argmax returns the first maximal index
    found = mask.gather(-1, first)
    return torch.where(found, first, mask.shape[-1]).squeeze(-1)


def _within(
    x: torch.Tensor, y: torch.Tensor, point_x: torch.Tensor | float, point_y: torch.Tensor | float, radius: float
) -> torch.Tensor:
    """Strictly within ``radius`` of a point: ``(x - px)^2 + (y - py)^2 < radius^2``, on (A, T) planes."""
    delta_x = x - point_x
    delta_y = y - point_y
    return (delta_x * delta_x).addcmul_(delta_y, delta_y) < radius**2


def _stick(pose: arm.ArmPose, config: EnvConfig, noise: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
    """Magnet planes (A, T) x, y and the held mask (A, T) (model.md §1.4).

    The stick is grasped at the first step where the hand is strictly within ``grasp_radius`` of the resting handle,
    and never released; while held, the handle is at the hand and the stick points along the last link (plus the
    optional angle noise, added to the wrapped hand angle and wrapped again).
    """
    stick = config.stick
    handle_x, handle_y = stick.handle_rest
    touching = _within(pose.hand_x, pose.hand_y, handle_x, handle_y, stick.grasp_radius)
    held = torch.cummax(touching, dim=-1).values  # (A, T)
    if noise is None:
        direction_x, direction_y = pose.direction_x, pose.direction_y
    else:
        angle = math.pi * arm.wrap_angle(arm.wrap_angle(pose.last_angle) + stick.handle_noise * noise)
        direction_x, direction_y = torch.cos(angle), torch.sin(angle)
    rest_x, rest_y = stick.magnet_rest
    magnet_x = torch.where(held, pose.hand_x + stick.length * direction_x, rest_x)
    magnet_y = torch.where(held, pose.hand_y + stick.length * direction_y, rest_y)
    return magnet_x, magnet_y, held


def _toy_grasps(
    pose: arm.ArmPose, magnet_x: torch.Tensor, magnet_y: torch.Tensor, context: torch.Tensor, config: EnvConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """The first steps (A,) at which the hand, and the magnet, hold the toy; T where never (model.md §1.5).

    Per step the hand rule is checked first (magnet x at rest and hand strictly within ``hand_grasp_radius``: the
    toy snaps to the hand for good), then the magnet rule (a free toy strictly within ``magnet_capture_radius``
    of the magnet: the toy follows the magnet). A toy held by the magnet switches to the hand if the hand rule
    becomes true later, tested against the toy's previous position, which is then the magnet's.
    """
    toy = config.toy
    hand_x, hand_y = pose.hand_x, pose.hand_y
    num_steps = hand_x.shape[1]
    magnet_at_rest = (magnet_x - toy.rest_magnet_x).abs_() < toy.rest_magnet_tolerance  # (A, T)
    start_x, start_y = context[:, 0:1], context[:, 1:2]  # (A, 1): the position while free
    hand_near = _within(hand_x, hand_y, start_x, start_y, toy.hand_grasp_radius)
    hand_step = _first_true(magnet_at_rest & hand_near)  # (A,)
    magnet_step = _first_true(_within(magnet_x, magnet_y, start_x, start_y, toy.magnet_capture_radius))  # (A,)
    captured = magnet_step < hand_step  # on the same step the hand rule wins
    if not bool(captured.any()):
        return hand_step, torch.full_like(magnet_step, num_steps)
    previous_x = torch.cat([magnet_x[:, :1], magnet_x[:, :-1]], dim=1)  # held by the magnet: toy = last magnet
    previous_y = torch.cat([magnet_y[:, :1], magnet_y[:, :-1]], dim=1)
    switch = magnet_at_rest & _within(hand_x, hand_y, previous_x, previous_y, toy.hand_grasp_radius)
    steps = torch.arange(num_steps, device=hand_x.device)
    switch_step = _first_true(switch & (steps > magnet_step[:, None]))
    hand_from = torch.where(captured, switch_step, hand_step)
    magnet_from = torch.where(captured, magnet_step, num_steps)
    return hand_from, magnet_from


def _toy_at(
    step: int,
    planes: tuple[torch.Tensor, ...],
    hand_from: torch.Tensor,
    magnet_from: torch.Tensor,
    context: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The toy's (x, y) (A,) at one step, from the hand and magnet planes (A, T) and the grasp steps."""
    hand_x, hand_y, magnet_x, magnet_y = planes
    by_hand = hand_from <= step  # (A,)
    by_magnet = (magnet_from <= step) & ~by_hand
    toy_x = torch.where(by_hand, hand_x[:, step], torch.where(by_magnet, magnet_x[:, step], context[:, 0]))
    toy_y = torch.where(by_hand, hand_y[:, step], torch.where(by_magnet, magnet_y[:, step], context[:, 1]))
    return toy_x, toy_y


def _sensory(
    planes: tuple[torch.Tensor, ...],
    hand_from: torch.Tensor,
    magnet_from: torch.Tensor,
    context: torch.Tensor,
    config: EnvConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The sensory vector (A, 17) and the tool-path flag (A,) (model.md §1.7).

    ``planes`` are the (A, T) hand x, hand y, magnet x, magnet y. Each is sampled at ``sample_rows`` and clipped to
    [-clip, clip], as is the toy at the last sample, its final position. The min distance is taken over all steps
    (unclipped) from the effector that the tool-path flag selects to the final toy position.
    """
    sensory_config = config.sensory
    rows = list(sensory_config.sample_rows)
    hand_x, hand_y, magnet_x, magnet_y = planes
    clip = sensory_config.clip
    hand_samples = torch.cat([hand_x[:, rows], hand_y[:, rows]], dim=1).clamp_(-clip, clip)  # (A, 6): x then y
    magnet_samples = torch.cat([magnet_x[:, rows], magnet_y[:, rows]], dim=1).clamp_(-clip, clip)
    final_x, final_y = _toy_at(rows[-1], planes, hand_from, magnet_from, context)
    final_x, final_y = final_x.clamp(-clip, clip), final_y.clamp(-clip, clip)  # (A,)
    displacement = torch.stack([final_x, final_y], dim=1) - context  # (A, 2)
    placeholder = torch.zeros_like(final_x)
    partial = spaces.assemble(context, hand_samples, magnet_samples, placeholder, displacement)
    tool_path = spaces.path_flags(partial, sensory_config.moved_tolerance, final_toy_y=final_y).tool_path
    effector_x = torch.where(tool_path[:, None], magnet_x, hand_x)  # (A, T)
    effector_y = torch.where(tool_path[:, None], magnet_y, hand_y)
    min_distance = torch.hypot(effector_x - final_x[:, None], effector_y - final_y[:, None]).amin(dim=1)
    sensory = spaces.assemble(context, hand_samples, magnet_samples, min_distance, displacement)
    return sensory, tool_path


def _checked_inputs(
    motor: torch.Tensor, context: torch.Tensor, config: EnvConfig, noise: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """:func:`rollout`'s inputs checked and cast to the motor's dtype and device: ``(motor, context, noise)``.

    ``noise`` comes back None when the configuration has no handle noise.
    """
    if not isinstance(config, EnvConfig):
        raise TypeError(
            f"config: expected an EnvConfig or None, got {type(config).__name__}; a profile is passed by name, "
            "profile=..."
        )
    motor = _as_float_tensor("motor", motor, spaces.MOTOR_DIM)
    context = _as_float_tensor("context", context, 2).to(dtype=motor.dtype, device=motor.device)
    if context.shape[0] != motor.shape[0]:
        raise ValueError(
            f"context: expected one row per motor command ({motor.shape[0]} agents), got {context.shape[0]} rows"
        )
    context = context.clone()  # the Outcome keeps it: the caller may change its own tensor afterwards
    if config.stick.handle_noise <= 0:
        return motor, context, None
    num_steps = config.dmp.num_steps
    if noise is None:
        raise ValueError("noise: stick.handle_noise > 0 needs (A, T) standard-normal draws, got None")
    noise = _as_float_tensor("noise", noise, num_steps)
    if noise.shape[0] != motor.shape[0]:
        raise ValueError(f"noise: expected shape ({motor.shape[0]}, {num_steps}), got {tuple(noise.shape)}")
    return motor, context, noise.to(dtype=motor.dtype, device=motor.device)


def rollout(
    motor: torch.Tensor,
    context: torch.Tensor,
    config: EnvConfig | None = None,
    *,
    profile: Profile | str = DEFAULT_PROFILE,
    noise: torch.Tensor | None = None,
) -> Outcome:
    """Run A movements of the playground.

    Args:
        motor: (A, 9) float32 or float64 motor commands; its dtype is the computation's dtype. Values outside
            [-1, 1] are clipped to [-1, 1], as the original does (model.md §1.1).
        context: (A, 2) toy position before the movement; cast to the motor's dtype. The stick starts at rest.
        config: an explicit environment configuration; overrides ``profile``.
        profile: the named profile whose environment to use when ``config`` is None (default
            :data:`~torchtool.config.DEFAULT_PROFILE`, ``icdl2016``).
        noise: (A, T) standard-normal draws for the held stick's angle noise (model.md §1.4); required when
            ``config.stick.handle_noise > 0``, ignored otherwise. See :func:`handle_noise`.

    Returns:
        The :class:`Outcome`.

    Raises:
        ValueError: on a wrong shape, mismatched agent counts, a non-float dtype, non-finite values, an unknown
            profile or missing noise.
        TypeError: for a ``config`` that is not an :class:`EnvConfig` (a profile's name goes in ``profile``).
    """
    if config is None:
        config = EnvConfig.for_profile(parse_profile(profile))
    motor, context, noise = _checked_inputs(motor, context, config, noise)
    num_steps = config.dmp.num_steps
    motor = motor.clamp(-spaces.MOTOR_BOUND, spaces.MOTOR_BOUND)
    joints = dmp.trajectory(motor, config.dmp)  # (A, T, 3), a view of joint-major (A, 3, T)
    limit = config.arm.joint_limit
    pose = arm.arm_pose(joints.clamp(-limit, limit), config.arm)  # planes (A, T)
    magnet_x, magnet_y, stick_held = _stick(pose, config, noise)
    hand_from, magnet_from = _toy_grasps(pose, magnet_x, magnet_y, context, config)
    planes = (pose.hand_x, pose.hand_y, magnet_x, magnet_y)
    sensory, tool_path = _sensory(planes, hand_from, magnet_from, context, config)
    return Outcome(
        sensory=sensory,
        joints=joints,
        stick_held=stick_held,
        stick_grasped=stick_held[:, -1],
        toy_grasped_by_hand=hand_from < num_steps,
        toy_captured_by_magnet=magnet_from < num_steps,
        tool_path=tool_path,
        final_toy=torch.stack(_toy_at(num_steps - 1, planes, hand_from, magnet_from, context), dim=1),
        context=context,
        hand_x=pose.hand_x,
        hand_y=pose.hand_y,
        magnet_x=magnet_x,
        magnet_y=magnet_y,
        last_link_angle=pose.last_angle,
        hand_from=hand_from,
        magnet_from=magnet_from,
    )


def handle_noise(streams: RandomStreams, counter: int | torch.Tensor, config: EnvConfig) -> torch.Tensor:
    """Standard-normal draws (A, T) float64 for the held stick's angle noise of one movement per agent."""
    return streams.normal(counter, Purpose.HANDLE_NOISE, config.dmp.num_steps)


def reset_context(
    streams: RandomStreams,
    counter: int | torch.Tensor,
    config: EnvConfig | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """A reset: the toy drawn uniformly in the reset box, (A, 2) in ``dtype`` (model.md §1.9).

    The stick is at rest and the arm at rest before every movement anyway, so only the toy needs drawing. Agent
    k's position depends only on its own stream and ``counter``.
    """
    if dtype not in _FLOAT_DTYPES:
        raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
    toy = (config or EnvConfig()).toy
    uniform = streams.uniform(counter, Purpose.RESET, 2)  # (A, 2) float64
    low = torch.tensor(toy.reset_low, dtype=torch.float64, device=uniform.device)
    high = torch.tensor(toy.reset_high, dtype=torch.float64, device=uniform.device)
    return (low + (high - low) * uniform).to(dtype)
