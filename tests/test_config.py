"""Configuration: the two profiles differ exactly in the listed fields; bad values are rejected."""

from __future__ import annotations

import dataclasses

import pytest

from torchtool.config import (
    DEFAULT_PROFILE,
    PROFILE_DIFFERENCES,
    AgentConfig,
    Config,
    NoisePlacement,
    parse_condition,
    parse_profile,
)


def _leaves(value, prefix=""):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for field in dataclasses.fields(value):
            yield from _leaves(getattr(value, field.name), f"{prefix}{field.name}.")
    else:
        yield prefix[:-1], value


def test_profiles_differ_exactly_in_the_documented_fields():
    paper = dict(_leaves(Config.for_profile("paper")))
    code = dict(_leaves(Config.for_profile("icdl2016")))
    differing = {name for name in paper if paper[name] != code[name]}
    assert differing == {name for name, _ in PROFILE_DIFFERENCES}
    assert all(row.startswith("§5 row") for _, row in PROFILE_DIFFERENCES)


def test_profile_values_of_both_profiles():
    paper, code = Config.for_profile("paper"), Config.for_profile("icdl2016")
    assert (paper.agent.space_epsilon, code.agent.space_epsilon) == (0.05, 0.2)
    assert (paper.protocol.reset_period, code.protocol.reset_period) == (20, 10)
    assert (paper.env.sensory.sample_rows, code.env.sensory.sample_rows) == ((16, 32, 49), (15, 32, 49))
    assert (paper.agent.exploration_noise, code.agent.exploration_noise) == (0.01, 0.02)
    assert paper.agent.interest_cap is None and code.agent.interest_cap == 100
    assert paper.agent.noise_placement is NoisePlacement.BOTH_LEVELS
    assert code.agent.noise_placement is NoisePlacement.MOTOR_IF_KNOWN
    assert Config() == paper  # the dataclass defaults are the paper's values
    assert Config.for_profile() == Config.for_profile(DEFAULT_PROFILE)


def test_every_config_field_has_a_docstring_citing_the_spec():
    import inspect

    from torchtool import config as module

    source = inspect.getsource(module)
    for cls in (
        module.DmpConfig,
        module.ArmConfig,
        module.StickConfig,
        module.ToyConfig,
        module.SensoryConfig,
        module.AgentConfig,
        module.ProtocolConfig,
        module.ForwardModelConfig,
        module.SocialConfig,
    ):
        for field in dataclasses.fields(cls):
            marker = f"    {field.name}: "
            start = source.index(marker, source.index(f"class {cls.__name__}"))
            docstring = source[start : source.index('"""', source.index('"""', start) + 3)]
            cited = any(mark in docstring for mark in ("model.md", "Eq.", "paper §IV"))
            assert cited, f"{cls.__name__}.{field.name} cites no model.md section or equation"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"space_epsilon": 1.5}, "space_epsilon: expected a probability"),
        ({"exploration_noise": -1.0}, "exploration_noise: expected a non-negative std"),
        ({"interest_cap": 0}, "interest_cap: expected a positive count or None"),
        ({"known_context_radius": 0.0}, "known_context_radius: expected a positive radius"),
    ],
)
def test_bad_agent_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AgentConfig(**kwargs)


def test_names():
    assert parse_condition("mi").value == "MI" and parse_profile("icdl2016").value == "icdl2016"
    with pytest.raises(ValueError, match="allowed: GC, MC, GI, MI, RANDOM"):
        parse_condition("GX")
