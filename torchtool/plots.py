"""Matplotlib figures: scenes and movements of the playground.

Never imported by the simulation path. Functions that write files use the Agg backend's canvas through
:class:`matplotlib.figure.Figure` directly, so they work without a display and never call ``plt.show()``.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib.animation
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from torchtool.config import EnvConfig
from torchtool.env import Outcome, arm

_ARM_COLOUR = "#333333"
_STICK_COLOUR = "#8c564b"
_MAGNET_COLOUR = "#d62728"
_TOY_COLOUR = "#1f77b4"


def _new_figure(size: float = 5.0) -> tuple[Figure, Axes]:
    figure = Figure(figsize=(size, size), dpi=100)
    FigureCanvasAgg(figure)
    return figure, figure.add_subplot(1, 1, 1)


def _atomic_save(figure: Figure, path: str | os.PathLike, **kwargs: object) -> Path:
    """Write a figure to ``path`` through a temporary file and a rename, so no half-written image is left."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp{path.suffix}")
    figure.savefig(temporary, **kwargs)
    os.replace(temporary, path)
    return path


def draw_scene(ax: Axes, outcome: Outcome, agent: int = 0, step: int = -1, config: EnvConfig | None = None) -> Axes:
    """Draw one agent's scene at one step of a movement: reach disk, arm links, stick, magnet and toy.

    Args:
        ax: the axes to draw into.
        outcome: a rollout's :class:`~torchtool.env.Outcome`.
        agent: which row of the batch.
        step: which of the T steps (negative counts from the end).
        config: the environment configuration used for the rollout (default: the default one).
    """
    config = config or EnvConfig()
    joints = outcome.joints[agent, step].detach().clamp(-config.arm.joint_limit, config.arm.joint_limit)
    points = arm.link_points(joints, config.arm).cpu().numpy()  # (4, 2)
    hand = points[-1]
    magnet = outcome.magnet[agent, step].detach().cpu().numpy()
    held = bool(outcome.stick_held[agent, step])
    handle = hand if held else np.asarray(config.stick.handle_rest)
    block = outcome.block[agent, step].detach().cpu().numpy()
    ax.add_patch(Circle((0.0, 0.0), sum(config.arm.link_lengths), fill=False, linestyle=":", color="grey"))
    ax.plot([handle[0], magnet[0]], [handle[1], magnet[1]], color=_STICK_COLOUR, linewidth=4, solid_capstyle="round")
    ax.plot(*magnet, marker="o", color=_MAGNET_COLOUR, markersize=7)
    ax.plot(points[:, 0], points[:, 1], color=_ARM_COLOUR, linewidth=3, marker="o", markersize=4)
    ax.plot(*hand, marker="o", color="black", markersize=6)
    side = 0.1
    ax.add_patch(Rectangle((block[0] - side / 2, block[1] - side / 2), side, side, color=_TOY_COLOUR))
    num_steps = outcome.joints.shape[1]
    ax.set_title(f"agent {agent}, step {step % num_steps + 1}/{num_steps}")
    ax.set_xlim(-1.5, 1.5)
    ax.set_ylim(-1.5, 1.5)
    ax.set_aspect("equal")
    return ax


def save_scene(
    path: str | os.PathLike, outcome: Outcome, agent: int = 0, step: int = -1, config: EnvConfig | None = None
) -> Path:
    """Write one agent's scene at one step to an image file (PNG by the suffix), atomically."""
    figure, ax = _new_figure()
    draw_scene(ax, outcome, agent, step, config)
    hand = outcome.hand[agent, : (step % outcome.hand.shape[1]) + 1].detach().cpu().numpy()
    ax.plot(hand[:, 0], hand[:, 1], color="grey", linewidth=1, alpha=0.7)
    return _atomic_save(figure, path)


def save_movement_gif(
    path: str | os.PathLike,
    outcome: Outcome,
    agent: int = 0,
    config: EnvConfig | None = None,
    fps: int = 12,
) -> Path:
    """Write one agent's whole movement (all T steps) as an animated GIF, atomically."""
    figure, ax = _new_figure(4.0)
    num_steps = outcome.joints.shape[1]
    hand = outcome.hand[agent].detach().cpu().numpy()

    def frame(step: int) -> None:
        ax.clear()
        draw_scene(ax, outcome, agent, step, config)
        ax.plot(hand[: step + 1, 0], hand[: step + 1, 1], color="grey", linewidth=1, alpha=0.7)

    animation = matplotlib.animation.FuncAnimation(figure, frame, frames=num_steps)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp.gif")
    animation.save(temporary, writer=matplotlib.animation.PillowWriter(fps=fps))
    os.replace(temporary, path)
    return path


def scene_grid(outcome: Outcome, agents: list[int], step: int = -1, config: EnvConfig | None = None) -> Figure:
    """A figure with one scene per listed agent, side by side."""
    figure = Figure(figsize=(3.2 * len(agents), 3.4), dpi=100)
    FigureCanvasAgg(figure)
    for i, agent in enumerate(agents):
        draw_scene(figure.add_subplot(1, len(agents), i + 1), outcome, agent, step, config)
    figure.tight_layout()
    return figure


def save_figure(figure: Figure, path: str | os.PathLike) -> Path:
    """Write a figure atomically."""
    return _atomic_save(figure, path)
