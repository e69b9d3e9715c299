"""Write ``checkpoint-format1/``: a small checkpoint of format version 1, for tests/test_checkpoint.py.

Run with the code of the version that writes the format (the fixture was written by commit f277a92, before the
state parts declared their fields)::

    PYTHONPATH=<that checkout> python tests/data/make_format1_checkpoint.py

Two agents, forward models on, one in the modeling setting, saved after phase 1 and the first phase-2 level (so that
the sample memory holds demonstrations at its end).
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

from torchtool import checkpoint
from torchtool.config import Config, ForwardModelConfig, SocialConfig, SocialSetting
from torchtool.protocol import ProtocolRun
from torchtool.rng import derive_seeds

HERE = Path(__file__).parent
FOLDER = HERE / "checkpoint-format1"


def config() -> Config:
    """The fixture's configuration."""
    base = Config.for_profile("paper", phase1_iterations=30, experience=(15, 30), attempts=4)
    forward = ForwardModelConfig(enabled=True, smoothing=10, hidden=4, reservoir=8)
    return dataclasses.replace(base, agent=dataclasses.replace(base.agent, forward=forward))


def start() -> ProtocolRun:
    """The fixture's run, after the bootstrap."""
    social = [SocialConfig(), SocialConfig(setting=SocialSetting.MODELING)]
    return ProtocolRun.start(config(), derive_seeds(11, 2), ["MI", "GFI"], social=social)


def main() -> None:
    run = start()
    run.run_phase1()
    run.run_level(run.level_order()[0])
    shutil.rmtree(FOLDER, ignore_errors=True)
    checkpoint.save(run, FOLDER)


if __name__ == "__main__":
    main()
