"""The measured rates turn work into an estimate of time; more cores share it."""

from __future__ import annotations

import numpy as np
import pytest

from torchtool import speed


def test_estimate_is_the_work_at_the_measured_rates_shared_by_the_cores():
    one = speed.estimate_seconds(speed.PHASE1_RATE_PER_CORE * 60, speed.PHASE2_RATE_PER_CORE * 30)
    assert one == pytest.approx(90.0)
    assert speed.estimate_seconds(speed.PHASE1_RATE_PER_CORE * 60, speed.PHASE2_RATE_PER_CORE * 30, cores=2) == 45.0
    with pytest.raises(ValueError, match="cores: expected a positive count, got 0"):
        speed.estimate_seconds(1.0, 1.0, cores=0)
    for cores in (float("nan"), 1.5, "2"):  # NaN passed the old check (every comparison with NaN is False)
        with pytest.raises(ValueError, match="cores: expected a positive count"):
            speed.estimate_seconds(1.0, 1.0, cores=cores)
    assert speed.estimate_seconds(np.int64(10_000), np.float64(0.0), cores=np.int64(1)) == 1.0  # numpy's numbers
    for work in (float("nan"), -1.0, float("inf"), True):
        with pytest.raises(ValueError, match="phase2_attempts: expected a finite count of at least 0"):
            speed.estimate_seconds(1.0, work)


def test_the_sweep_cost_uses_the_same_rates():
    from torchtool.sweep import cost
    from torchtool.sweep_plan import parse

    spec = parse('agents = 2\nexperience = [10]\nconditions = ["GC"]\nshard_agents = 2\n')
    size = cost(spec)
    expected = speed.estimate_seconds(size["phase1_agent_iterations"], size["phase2_attempts_at_most"]) / 3600
    assert size["core_hours_estimate"] == round(expected, 2)
