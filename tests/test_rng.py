"""Per-agent counter-based random streams."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchtool import _rng_kernel, rng
from torchtool.rng import Purpose, RandomStreams, derive_seeds, to_uniform

KNOWN_FIRST, KNOWN_SECOND = 0.7811609771011789, 0.11222107771372292
"""Seed 0's first agent's first two STEP_UNIFORM draws at counter 0, as the torch operations gave them before the
numba loop existed."""


def test_uniform_range_and_moments():
    streams = RandomStreams(derive_seeds(0, 2000))
    u = streams.uniform(5, Purpose.STEP_UNIFORM, 50)
    assert u.shape == (2000, 50) and u.dtype == torch.float64
    assert float(u.min()) >= 0.0 and float(u.max()) < 1.0
    assert abs(float(u.mean()) - 0.5) < 0.005 and abs(float(u.var()) - 1 / 12) < 0.002


def test_normal_moments():
    z = RandomStreams(derive_seeds(1, 2000)).normal(0, Purpose.STEP_NORMAL, 50)
    assert abs(float(z.mean())) < 0.01 and abs(float(z.std()) - 1.0) < 0.01
    assert bool(torch.isfinite(z).all())


def test_draws_depend_only_on_the_agent_seed():
    seeds = derive_seeds(42, 64)
    batch = RandomStreams(seeds).uniform(torch.arange(64) % 7, Purpose.STEP_UNIFORM, 6)
    for k in [0, 13, 63]:
        alone = RandomStreams(seeds[k : k + 1]).uniform(k % 7, Purpose.STEP_UNIFORM, 6)
        assert torch.equal(alone[0], batch[k])
    # A seed is a function of (root, index), not of how many seeds were derived.
    assert torch.equal(derive_seeds(42, 10), seeds[:10])


def test_purposes_counters_and_seeds_give_different_numbers():
    streams = RandomStreams(derive_seeds(3, 4))
    base = streams.uniform(1, Purpose.STEP_UNIFORM, 8)
    assert not torch.equal(base, streams.uniform(2, Purpose.STEP_UNIFORM, 8))
    assert not torch.equal(base, streams.uniform(1, Purpose.RESET, 8))
    assert not torch.equal(base, RandomStreams(derive_seeds(4, 4)).uniform(1, Purpose.STEP_UNIFORM, 8))
    assert len(set(base.flatten().tolist())) == base.numel()
    # The first k draws of a purpose do not depend on how many are requested.
    assert torch.equal(streams.uniform(1, Purpose.STEP_UNIFORM, 3), base[:, :3])


def test_neighbouring_agents_are_uncorrelated():
    u = RandomStreams(derive_seeds(0, 5000)).uniform(0, Purpose.STEP_UNIFORM, 2)
    corr = torch.corrcoef(torch.stack([u[:-1, 0], u[1:, 0]]))[0, 1]
    assert abs(float(corr)) < 0.05


def test_explicit_seeds():
    a = RandomStreams.from_seeds([1, 2, 2**63 + 5])
    assert a.seeds.dtype == torch.int64 and a.num_agents == 3
    u = a.uniform(0, Purpose.STEP_UNIFORM, 1)
    assert float(u[1, 0]) != float(u[0, 0])


def test_a_seed_is_64_bits_and_a_larger_one_is_refused_rather_than_aliased():
    """-1 and 2**64 - 1 are the same 64 bits, so the same stream; 2**64 would alias seed 0 and is refused."""
    assert torch.equal(derive_seeds(-1, 4), derive_seeds(2**64 - 1, 4))
    assert torch.equal(RandomStreams.from_seeds([-1]).seeds, RandomStreams.from_seeds([2**64 - 1]).seeds)
    for bad in (2**64, -(2**63) - 1):
        with pytest.raises(ValueError, match=r"root_seed: expected a 64-bit integer in \[-2\*\*63, 2\*\*64\)"):
            derive_seeds(bad, 2)
        with pytest.raises(ValueError, match=r"^seed: expected a 64-bit integer"):
            RandomStreams.from_seeds([0, bad])
    assert rng.checked_seed(2**64 - 1) == 2**64 - 1 and rng.checked_seed(-(2**63)) == -(2**63)


def test_the_cpu_loop_gives_the_bits_of_the_torch_operations():
    """On the CPU, uniform draws come from one numba loop; they are the top 53 bits of the torch hash, exactly."""
    generator = torch.Generator().manual_seed(0)
    seeds = torch.cat([derive_seeds(7, 300), torch.tensor([0, 1, 2**63 - 1, -1, -(2**63)])])
    counters = (
        torch.randint(-(2**62), 2**62, (seeds.shape[0],), generator=generator) * 2,  # either sign, the top bit too
        torch.zeros(seeds.shape[0], dtype=torch.int64),
        123_456,
    )
    streams = RandomStreams(seeds)
    for counter in counters:
        for purpose in Purpose:
            for num in (0, 1, 39):
                expected = to_uniform(streams.bits(counter, purpose, num))
                got = streams.uniform(counter, purpose, num)
                assert got.dtype == torch.float64 and got.shape == (seeds.shape[0], num)
                assert torch.equal(got.view(torch.int64), expected.view(torch.int64)), (purpose, num)


def test_the_cpu_loop_takes_the_hash_constants_as_an_argument(monkeypatch):
    """The loop is cached on disk keyed on its own file: rng.py's constants must reach it as an argument, not compiled
    in. With each constant changed in rng and the loop given the constants read from rng again, it still gives the
    torch operations' bits."""
    streams = RandomStreams(derive_seeds(3, 5))
    before = streams.uniform(9, Purpose.RESET, 3)
    changes = (
        ("_GOLDEN", 0x0123456789ABCDEF),
        ("_MIX1", -0x2F1E2D3C4B5A6979),
        ("_INDEX_SALT", 12345),
        ("_SHIFTS", (29, 27, 33)),
        ("_DROPPED_BITS", 12),
    )
    for name, value in changes:
        monkeypatch.setattr(rng, name, value)
        monkeypatch.setattr(_rng_kernel, "_CONSTANTS", _rng_kernel._constants())
        expected = to_uniform(streams.bits(9, Purpose.RESET, 3))
        got = streams.uniform(9, Purpose.RESET, 3)
        assert torch.equal(got.view(torch.int64), expected.view(torch.int64)), name
        assert not torch.equal(got, before), name


def test_known_draws_do_not_change():
    """Every stored history depends on these numbers: the first draws of seed 0's first agent, as written."""
    u = RandomStreams(derive_seeds(0, 1)).uniform(0, Purpose.STEP_UNIFORM, 2)
    assert u.tolist() == [[KNOWN_FIRST, KNOWN_SECOND]]


def test_a_counter_of_the_wrong_shape_is_refused():
    streams = RandomStreams(derive_seeds(0, 4))
    with pytest.raises(ValueError, match=r"counter: expected an int or one counter per agent, shape \(4,\)"):
        streams.uniform(torch.zeros(3, dtype=torch.int64), Purpose.STEP_UNIFORM, 2)
    with pytest.raises(ValueError, match="got shape"):
        streams.bits(torch.zeros(4, 1, dtype=torch.int64), Purpose.STEP_UNIFORM, 2)


def test_draws_follow_the_seeds_device_off_the_cpu():
    """Off the CPU (here the "meta" device, which has shapes but no values) the torch operations make the draws."""
    streams = RandomStreams(derive_seeds(0, 6).to("meta"))
    for draws in (
        streams.uniform(3, Purpose.RESET, 4),
        streams.normal(torch.zeros(6, dtype=torch.int64), Purpose.STEP_NORMAL, 2),
    ):
        assert draws.device.type == "meta" and draws.dtype == torch.float64
    assert streams.uniform(3, Purpose.RESET, 4).shape == (6, 4)


def test_non_integer_seeds_counters_and_counts_are_refused_not_rounded():
    with pytest.raises(ValueError, match=r"seeds: expected integers, got a torch\.float64 tensor"):
        RandomStreams.from_seeds(torch.tensor([1.7], dtype=torch.float64))
    for seed in (1.5, True, "3"):
        with pytest.raises(ValueError, match="seed: expected a 64-bit integer"):
            RandomStreams.from_seeds([seed])
    streams = RandomStreams(derive_seeds(0, 2))
    for counter in (1.5, torch.tensor([1.0, 2.0]), True):
        with pytest.raises(ValueError, match=r"counter: expected (an )?integer"):
            streams.uniform(counter, Purpose.STEP_UNIFORM, 2)
    with pytest.raises(ValueError, match=r"num: expected a non-negative integer count, got 2\.5"):
        derive_seeds(0, 2.5)
    with pytest.raises(ValueError, match="root_seed: expected a 64-bit integer"):
        derive_seeds(0.5, 2)
    assert torch.equal(
        streams.uniform(np.int64(3), Purpose.STEP_UNIFORM, 2), streams.uniform(3, Purpose.STEP_UNIFORM, 2)
    )
