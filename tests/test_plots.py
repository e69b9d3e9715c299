"""Scene pictures and movement GIFs are written and not blank."""

from __future__ import annotations

import matplotlib.colors
import pandas as pd
import torch
from PIL import Image
from test_experiments import _not_blank

from torchtool import metrics, plots
from torchtool.env import rollout


def test_scene_and_gif(tmp_path, golden_subset):
    motor = torch.from_numpy(golden_subset["m"][:3])
    out = rollout(motor, torch.zeros(3, 2, dtype=torch.float64))
    png = plots.save_scene(tmp_path / "scene.png", out, agent=1, step=30)
    _not_blank(png)
    grid = plots.save_figure(plots.scene_grid(out, [0, 1, 2]), tmp_path / "grid.png")
    _not_blank(grid)
    gif = plots.save_movement_gif(tmp_path / "sub" / "movement.gif", out, agent=0, fps=20)
    _not_blank(gif)
    with Image.open(gif) as image:
        assert image.n_frames == 50
    assert not list(tmp_path.rglob(".*tmp*"))  # atomic writes leave no temporary files


def test_waves_figure_places_each_attempt_of_the_first_agents_at_the_highest_level():
    rows = []
    for experience in (10, 20):
        for seed in (7, 3, 5):
            for problem, attempts in (("A", 3), ("B", 2)):
                for attempt in range(attempts):
                    chosen = "tool" if (seed + attempt) % 2 else "hand"
                    success = experience == 20 and attempt == attempts - 1 and seed != 3
                    rows.append(("paper", "MI", experience, seed, problem, attempt, chosen, success))
    columns = ["profile", "condition", "experience", "seed", "problem", "attempt", "chosen", "success"]
    attempts = pd.DataFrame(rows, columns=columns)
    figure = plots.waves_figure(attempts, per_condition=2)
    (ax,) = [ax for ax in figure.axes if ax.axison]
    points = []  # (x, row, colour) of every marker drawn
    for collection in ax.collections:
        offsets, colours = collection.get_offsets().tolist(), collection.get_facecolors().tolist()
        points += [(x, row, tuple(colours[i % len(colours)])) for i, (x, row) in enumerate(offsets)]
    black, hand, tool = (matplotlib.colors.to_rgba(c) for c in ("black", plots.HAND_COLOUR, plots.TOOL_COLOUR))
    # the first two agents (seeds 7 and 3, rows 0 and 1); problem B starts after A's 3 columns and a gap of 2
    expected = [
        (x0 + a, row, tool if (seed + a) % 2 else hand)
        for row, seed in enumerate((7, 3))
        for x0, n in ((0, 3), (5, 2))
        for a in range(n)
    ]
    assert sorted(p for p in points if p[2] != black) == sorted(expected)
    assert sorted(p[:2] for p in points if p[2] == black) == [(2, 0), (6, 0)]  # seed 7's last attempts: successes
    assert "(N = 20)" in ax.get_title()


def test_fig3_draws_groups_where_every_agent_or_none_succeeded():
    # Wilson bounds at 0 of 69 and 4 of 4: error bars of length 0 below and above, never negative ones (a ValueError).
    phase2 = pd.DataFrame(
        {
            "profile": "paper",
            "condition": ["MI"] * 4 + ["GC"] * 69,
            "seed": range(73),
            "experience": 100,
            "problem": "A",
            "success": [True] * 4 + [False] * 69,
        }
    )
    rates = metrics.success_rates(phase2)
    assert rates.set_index("condition").loc["MI", "high"] == 1.0 and rates.set_index("condition").loc["GC", "low"] == 0
    figure = plots.fig3_success(rates)
    assert len(figure.axes) == 1
