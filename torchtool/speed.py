"""The learner's measured speed, for the scripts' time and cost estimates (nothing in the simulation reads it).

One rate per phase, per core: an estimate for ``c`` cores (threads of one batch, or one-thread shards side by side)
divides the work by ``c`` times the rate.

Source: the default run of ``experiments/reproduce_paper.py`` (5 conditions x 100 agents, phase 1 of 10 000
iterations, phase 2 at 1000, 2000, 5000 and 10 000 with 200 attempts per problem, 2 threads) on an idle 2-core
machine, as experiments/README.md reports it: phase 1 of 5 000 000 agent-iterations in 233 s (paper) and 253 s
(icdl2016), i.e. 10 700 and 9 900 agent-iterations per second and core; phase 2, an attempt budget of 500 x 4 x 3 x
200 = 1 200 000, in 87 s and 79 s, i.e. 6 900 and 7 600 per second and core. The smaller of each pair, rounded, is
below. On this project's 2-core machine, idle, ``experiments/bench.py --agents 500 --iterations 2000`` (2 threads)
gave 24 000 to 31 000 agent-iterations per second (2026-12-16), about 12 000 to 15 000 per core: the phase-1 rate is
on the safe side there too.

On a loaded machine the rates are much lower. The same default run on this project's machine at a load average of
4-11 (four other jobs) took 96 min: phase 1 at 5 600 (icdl2016) and 2 800 (paper) agent-iterations per second.
"""

from __future__ import annotations

import math
import numbers

from torchtool.rng import is_integer

PHASE1_RATE_PER_CORE = 10_000.0
"""Phase-1 agent-iterations per second and core (see the module docstring for the measurement)."""
PHASE2_RATE_PER_CORE = 7_000.0
"""Phase-2 attempt budget (agents x levels x problems x attempts, most of it never used: an agent stops at its first
success) per second and core (see the module docstring)."""


def estimate_seconds(phase1_agent_iterations: float, phase2_attempts: float, cores: int = 1) -> float:
    """The expected seconds of a run of this much work on ``cores`` cores, at the measured rates.

    Raises:
        ValueError: for a count of cores that is not a positive integer (NaN, 1.5, 0), or work that is negative or
            not finite.
    """
    if not is_integer(cores) or cores < 1:
        raise ValueError(f"cores: expected a positive count, got {cores!r}")
    for name, work in (("phase1_agent_iterations", phase1_agent_iterations), ("phase2_attempts", phase2_attempts)):
        real = isinstance(work, numbers.Real) and not isinstance(work, bool)  # numpy's numbers too
        if not (real and math.isfinite(work) and work >= 0):  # NaN fails every comparison
            raise ValueError(f"{name}: expected a finite count of at least 0, got {work!r}")
    return (phase1_agent_iterations / PHASE1_RATE_PER_CORE + phase2_attempts / PHASE2_RATE_PER_CORE) / cores
