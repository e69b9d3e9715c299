"""The DMP controller against the original's recorded trajectories and its own definition."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from torchtool.config import BasisLayout, DmpConfig
from torchtool.env import dmp


def _recursive(motor: np.ndarray, config: DmpConfig) -> np.ndarray:
    """The DMP integrated step by step, straight from model.md §1.2 (one command, float64)."""
    centres, widths = (np.asarray(v) for v in config.basis())
    weights = motor[:6].reshape(3, 2) * config.weight_scale
    goal = motor[6:] * config.goal_scale
    y, dy, x = np.full(3, config.start), np.zeros(3), 1.0
    out = []
    for _ in range(config.num_steps):
        x -= config.alpha_x * x * config.dt
        psi = np.exp(-widths * (x - centres) ** 2)
        front = x * (goal - config.start) if config.goal_scaled_forcing else x * np.ones(3)
        if config.zero_goal_front_term:
            front = np.where(goal == config.start, x, front)
        forcing = front * (weights @ psi) / psi.sum()
        ddy = config.alpha_y * (config.beta_y * (goal - y) - dy) + forcing
        dy = dy + ddy * config.dt
        y = y + dy * config.dt
        out.append(y.copy())
    return np.array(out)


def test_basis_layout_2014_matches_the_recorded_constants():
    centres, widths = DmpConfig().basis()
    np.testing.assert_allclose(centres, [0.9999999999999998, 0.38254886428519697], rtol=0, atol=1e-15)
    np.testing.assert_allclose(widths, [2.8284271247461907, 7.393636183004187], rtol=0, atol=1e-14)


def test_current_pydmps_layout():
    centres, widths = DmpConfig(basis_layout=BasisLayout.PYDMPS_CURRENT).basis()
    np.testing.assert_allclose(centres, [1.0, np.exp(-1.0)])
    np.testing.assert_allclose(widths, [2**1.5, 2**1.5 / np.exp(-1.0)])


def test_late_explauto_layout():
    centres, widths = DmpConfig(basis_layout=BasisLayout.EXPLAUTO_LATE_2016).basis()
    np.testing.assert_allclose(centres, [0.4, 0.8])
    np.testing.assert_allclose(widths, [2**1.5 / 0.4, 2**1.5 / 0.8])
    centres, _ = DmpConfig(basis_layout=BasisLayout.EXPLAUTO_LATE_2016, num_basis=5).basis()
    np.testing.assert_allclose(centres, [0.4, 0.5, 0.6, 0.7, 0.8])


def test_explauto_2017_layout():
    centres, widths = DmpConfig(basis_layout=BasisLayout.EXPLAUTO_2017).basis()
    np.testing.assert_allclose(centres, [np.exp(-0.9), 1.0])
    np.testing.assert_allclose(widths, [32 / np.exp(-0.9) ** 1.5, 32.0])
    centres, _ = DmpConfig(basis_layout=BasisLayout.EXPLAUTO_2017, num_basis=4, alpha_x=2.0).basis()
    np.testing.assert_allclose(centres, np.exp(-2.0 * np.array([0.9, 0.6, 0.3, 0.0])))


def test_golden_dmp_trajectories(golden_subset):
    params = torch.from_numpy(golden_subset["dmp_params"])
    got = dmp.trajectory(params, DmpConfig())
    np.testing.assert_allclose(got.numpy(), golden_subset["dmp_traj"], rtol=0, atol=1e-13)
    fork = dataclasses.replace(DmpConfig(), zero_goal_front_term=True)
    np.testing.assert_allclose(
        dmp.trajectory(params, fork).numpy(), golden_subset["dmp_traj_frontterm_variant"], rtol=0, atol=1e-13
    )


@pytest.mark.parametrize(
    "config",
    [
        DmpConfig(),
        DmpConfig(basis_layout=BasisLayout.PYDMPS_CURRENT),
        DmpConfig(goal_scaled_forcing=False),
        DmpConfig(zero_goal_front_term=True),
        DmpConfig(basis_layout=BasisLayout.EXPLAUTO_LATE_2016, goal_scaled_forcing=False),
        DmpConfig(basis_layout=BasisLayout.EXPLAUTO_2017, goal_scaled_forcing=False),
        DmpConfig(start=0.3),
        DmpConfig(start=0.3, zero_goal_front_term=True),
    ],
)
def test_closed_form_equals_step_by_step(config):
    generator = torch.Generator().manual_seed(2)
    motor = torch.rand(20, 9, dtype=torch.float64, generator=generator) * 2 - 1
    motor[0, 6] = 0.0  # an exact zero goal exercises the fork's front term
    motor[1, 7] = config.start  # and so does a goal at the start
    got = dmp.trajectory(motor, config)
    assert got.shape == (20, 50, 3)
    for i in range(20):
        np.testing.assert_allclose(got[i].numpy(), _recursive(motor[i].numpy(), config), rtol=0, atol=1e-12)


def test_weights_do_nothing_when_the_goal_is_zero():
    motor = torch.zeros(1, 9, dtype=torch.float64)
    motor[0, :6] = 1.0
    assert float(dmp.trajectory(motor, DmpConfig()).abs().max()) == 0.0


def test_zero_weights_converge_towards_the_goal():
    motor = torch.zeros(1, 9, dtype=torch.float64)
    motor[0, 6:] = torch.tensor([0.5, -0.25, 0.1], dtype=torch.float64)
    traj = dmp.trajectory(motor, DmpConfig())[0]
    np.testing.assert_allclose(traj[-1].numpy(), [0.5, -0.25, 0.1], atol=1e-3)
    # The first recorded row is one step in (the initial 0 is not recorded): ddy = a*b*g, dy = ddy*dt, y = dy*dt.
    torch.testing.assert_close(traj[0], motor[0, 6:] * 25 * 6.25 * 0.04**2)


def test_the_coefficients_are_a_copy_of_the_cache():
    coefficients = dmp.coefficients(DmpConfig(), torch.float64)
    coefficients.mul_(0)  # a caller's change does not reach later trajectories
    motor = torch.full((1, 9), 0.5, dtype=torch.float64)
    assert float(dmp.trajectory(motor, DmpConfig()).abs().max()) > 0.1
