"""Roll out random movements in the playground and write pictures of them.

    python experiments/demo.py [--agents 2000] [--seed 0] [--out results/demo]

Writes ``scenes.png`` (the final step of a few movements, preferring ones that grasp the stick or the toy) and
``movement.gif`` (one whole movement), and prints how often the stick and the toy were grasped.
"""

from __future__ import annotations

import sys

import torch
from _common import Parser, held_folder, positive_int

from torchtool import plots
from torchtool.config import EnvConfig
from torchtool.env import reset_context, rollout
from torchtool.rng import Purpose, RandomStreams, derive_seeds


def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="demo.py", description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=positive_int, default=2000, help="number of random movements (default: 2000)")
    parser.add_seed()
    parser.add_output("results/demo", overwrite=False)
    args = parser.parse_args(argv)
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out: {args.out} exists and is not a folder; choose a folder for the pictures")
    with held_folder(parser, args.out):  # no second run writes its pictures meanwhile
        return _demo(args)


def _demo(args) -> int:
    """The rollouts, their pictures in ``args.out`` (held) and the grasp rates."""
    config = EnvConfig()
    streams = RandomStreams(derive_seeds(args.seed, args.agents))
    motor = (2 * streams.uniform(0, Purpose.BOOTSTRAP_MOTOR, 9) - 1).float()  # (A, 9) uniform in [-1, 1]
    context = reset_context(streams, 0, config)
    outcome = rollout(motor, context, config)

    interesting = torch.nonzero(outcome.tool_path | outcome.toy_grasped_by_hand).flatten().tolist()
    plain = [i for i in range(args.agents) if i not in set(interesting)]
    shown = (interesting[:3] + plain)[:4]
    plots.save_figure(plots.scene_grid(outcome, shown, config=config), args.out / "scenes.png")
    gif_agent = interesting[0] if interesting else 0
    plots.save_movement_gif(args.out / "movement.gif", outcome, gif_agent, config)
    print(
        f"{args.agents} random movements: stick grasped {outcome.stick_grasped.float().mean():.1%}, "
        f"toy grasped by hand {outcome.toy_grasped_by_hand.float().mean():.1%}, "
        f"toy captured by the magnet {outcome.toy_captured_by_magnet.float().mean():.1%}"
    )
    print(f"wrote {args.out / 'scenes.png'} and {args.out / 'movement.gif'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
