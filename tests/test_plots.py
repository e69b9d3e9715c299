"""Scene pictures and movement GIFs are written and not blank."""

from __future__ import annotations

import torch
from PIL import Image
from test_experiments import _not_blank

from torchtool import plots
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
