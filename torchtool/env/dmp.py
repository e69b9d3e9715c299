"""Dynamic Movement Primitives: motor parameters (A, 9) -> joint trajectories (A, T, 3) (model.md §1.1–§1.2).

Each joint follows one discrete DMP (upstream pydmps, 2014): starting at y = y0 = 0, dy = 0 and x = 1, each of the
T = 50 steps does, in this order,

1. ``x <- x - alpha_x * x * dt`` (canonical step first);
2. ``psi_b = exp(-h_b (x - c_b)^2)`` and ``f = x * (g - y0) * sum_b(psi_b w_b) / sum_b(psi_b)`` from the new x;
3. ``ddy = alpha_y (beta_y (g - y) - dy) + f``;
4. ``dy <- dy + ddy * dt``, then ``y <- y + dy * dt`` (semi-implicit Euler);
5. record y (the initial state is never recorded).

Because the start is at rest and x does not depend on the parameters, y is linear in the goal g and in the products
g * w_b: ``y_t = g * a_t + sum_b (g * w_b) * b_{b,t}``. The coefficient rows a and b are computed once per
configuration by running the recursion above on unit inputs (in float64), so a whole batch of movements is one small
matrix product, written out elementwise so that an agent's trajectory does not depend on the batch it is in. The
result is smooth (linear) in the motor parameters, hence differentiable everywhere.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from torchtool.config import DmpConfig


@functools.cache
def _coefficients(config: DmpConfig) -> np.ndarray:
    """The response of one joint's DMP to unit inputs: (1 + K, T) float64.

    Row 0 is the trajectory for goal 1 with no forcing term; row 1 + b the trajectory for goal 0 with the forcing
    term of basis b and unit weight (and unit front factor). By linearity, for a joint with goal g, front factor
    ``phi`` (g - y0, or 1, see :func:`front_factor`) and weights w_b: ``y = g * row0 + sum_b phi * w_b * row_{1+b}``.
    """
    centres, widths = (np.asarray(v, dtype=np.float64) for v in config.basis())
    num_inputs = 1 + config.num_basis
    # Run the recursion for all unit inputs at once: column 0 = goal input, columns 1.. = basis forcing inputs.
    goal = np.zeros(num_inputs)
    goal[0] = 1.0
    y = np.zeros(num_inputs)
    dy = np.zeros(num_inputs)
    x = 1.0
    rows = np.empty((config.num_steps, num_inputs))
    for t in range(config.num_steps):
        x = x - config.alpha_x * x * config.dt  # step 1: canonical system first
        psi = np.exp(-widths * (x - centres) ** 2)  # (K,)
        forcing = np.zeros(num_inputs)
        forcing[1:] = x * psi / psi.sum()  # unit weight and unit front factor for each basis
        ddy = config.alpha_y * (config.beta_y * (goal - y) - dy) + forcing
        dy = dy + ddy * config.dt
        y = y + dy * config.dt
        rows[t] = y
    return rows.T.copy()  # (1 + K, T)


def coefficients(config: DmpConfig, dtype: torch.dtype, device: torch.device | str = "cpu") -> torch.Tensor:
    """The unit-input responses of :func:`_coefficients` as a (1 + K, T) tensor: a copy, not the cache."""
    return torch.tensor(_coefficients(config), dtype=dtype, device=device)


def front_factor(goal: torch.Tensor, config: DmpConfig) -> torch.Tensor:
    """The factor in front of the forcing term, per joint, shaped like ``goal`` (model.md §1.2, §7).

    It is ``goal - y0`` (2014 pydmps), ``1`` without goal scaling, or, with the fork's rule, ``1`` where
    ``goal == y0`` exactly.
    """
    if not config.goal_scaled_forcing:
        return torch.ones_like(goal)
    front = goal - config.start
    if config.zero_goal_front_term:
        front = torch.where(front == 0, torch.ones_like(front), front)
    return front


def trajectory(motor: torch.Tensor, config: DmpConfig) -> torch.Tensor:
    """Joint trajectories of a batch of DMP commands.

    Args:
        motor: (A, 9) motor parameters in [-1, 1] (model.md §1.1): ``motor[:, 2j + b]`` is joint j's weight for basis b
            (scaled by ``weight_scale``), ``motor[:, 6 + j]`` joint j's goal (scaled by ``goal_scale``).
        config: the DMP configuration.

    Returns:
        (A, T, 3) joint positions after each of the T steps, not clipped (units of pi).
    """
    num_joints, num_basis = config.num_joints, config.num_basis
    weights = motor[:, : num_joints * num_basis].reshape(-1, num_joints, num_basis) * config.weight_scale  # (A, J, K)
    goal = motor[:, num_joints * num_basis :] * config.goal_scale  # (A, J)
    coef = coefficients(config, motor.dtype, motor.device)  # (1 + K, T)
    # With y0 = 0 the goal term is alpha_y * beta_y * (g - y0) = alpha_y * beta_y * g.
    inputs = torch.cat([(goal - config.start)[..., None], front_factor(goal, config)[..., None] * weights], dim=-1)
    # The product written out (not a BLAS call), so that each agent's result is bitwise independent of the batch.
    joints = inputs[..., 0:1] * coef[0] + config.start  # (A, J, T)
    for k in range(1, coef.shape[0]):
        joints = joints + inputs[..., k : k + 1] * coef[k]
    return joints.transpose(1, 2)  # (A, T, J)
