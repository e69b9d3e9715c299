"""Configuration: the two profiles differ exactly in the listed fields; bad values are rejected."""

from __future__ import annotations

import dataclasses
import re

import pytest

from torchtool.config import (
    DEFAULT_PROFILE,
    PROFILE_DIFFERENCES,
    PROFILE_OVERRIDES,
    AgentConfig,
    Condition,
    Config,
    EnvConfig,
    Measure,
    NoisePlacement,
    Profile,
    Routing,
    Rule,
    from_dict,
    parse_condition,
    parse_enum,
    parse_profile,
    to_dict,
    with_values,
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
    message = "condition: unknown condition 'GX'; allowed: 'GC', 'MC', 'GI', 'MI', 'RANDOM', 'GFI', 'MFI'"
    with pytest.raises(ValueError, match=re.escape(message)):
        parse_condition("GX")
    with pytest.raises(ValueError, match=re.escape("profile: unknown profile 'icdl'; allowed: 'paper', 'icdl2016'")):
        parse_profile("icdl")


def test_parse_enum_reads_a_member_or_its_value_and_names_the_allowed_values():
    assert parse_enum(Routing, Routing.TOOL_PATH, "routing") is Routing.TOOL_PATH
    assert parse_enum(Routing, "stick_grasped", "routing") is Routing.STICK_GRASPED
    with pytest.raises(ValueError, match=re.escape("routing: unknown value 'magic'; allowed: 'tool_path', 'stick_gr")):
        parse_enum(Routing, "magic", "routing")
    with pytest.raises(ValueError, match=re.escape("routing: unknown value [1]; allowed:")):
        parse_enum(Routing, [1], "routing")  # unhashable: still the one error


def test_each_condition_knows_its_measure_and_rule():
    table = {c: (c.measure, c.rule) for c in Condition}
    assert table == {
        Condition.GC: (Measure.COMPETENCE, Rule.GREEDY),
        Condition.MC: (Measure.COMPETENCE, Rule.MATCHING),
        Condition.GI: (Measure.INTEREST, Rule.GREEDY),
        Condition.MI: (Measure.INTEREST, Rule.MATCHING),
        Condition.RANDOM: (Measure.NONE, Rule.RANDOM),
        Condition.GFI: (Measure.FORWARD_INTEREST, Rule.GREEDY),
        Condition.MFI: (Measure.FORWARD_INTEREST, Rule.MATCHING),
    }
    assert [c for c in Condition if c.uses_forward_models] == [Condition.GFI, Condition.MFI]
    forward = {c: c.with_forward_models() for c in Condition}
    assert forward[Condition.GI] is Condition.GFI and forward[Condition.MI] is Condition.MFI
    assert all(forward[c] is c for c in Condition if c not in (Condition.GI, Condition.MI))
    assert Condition("gfi") is Condition.GFI


def test_each_profile_is_its_overrides_on_the_dataclass_defaults():
    assert PROFILE_OVERRIDES[Profile.PAPER] == {}
    assert set(PROFILE_OVERRIDES) == set(Profile)
    for profile in Profile:
        config = Config.for_profile(profile)
        for path, override in PROFILE_OVERRIDES[profile].items():
            node = config
            for part in path.split("."):
                node = getattr(node, part)
            assert node == override.value, path
        assert EnvConfig.for_profile(profile) == config.env
    assert PROFILE_DIFFERENCES == tuple((p, o.source) for p, o in PROFILE_OVERRIDES[Profile.ICDL2016].items())
    short = Config.for_profile("icdl2016", phase1_iterations=50, experience=(10, 50))
    assert (short.protocol.phase1_iterations, short.protocol.reset_period) == (50, 10)
    with pytest.raises(ValueError, match=r"protocol: unknown fields \['lenght'\]"):
        Config.for_profile("paper", lenght=3)


def test_with_values_sets_dotted_paths_and_refuses_unknown_ones():
    config = with_values(
        Config(), {"agent.space_epsilon": 0.3, "env.sensory.clip": 2.0, "agent.routing": Routing.TOOL_PATH}
    )
    assert (config.agent.space_epsilon, config.env.sensory.clip, config.agent.routing) == (0.3, 2.0, Routing.TOOL_PATH)
    assert config.agent.strategy_epsilon == Config().agent.strategy_epsilon
    with pytest.raises(ValueError, match=r"agent\.spaceepsilon: unknown field 'spaceepsilon' of AgentConfig"):
        with_values(Config(), {"agent.spaceepsilon": 0.3})


def test_enum_fields_decode_from_type_hints_with_the_allowed_values():
    for profile in Profile:
        config = Config.for_profile(profile)
        assert from_dict(to_dict(config)) == config
    data = to_dict(Config())
    data["agent"]["routing"] = "by_magic"
    message = "agent.routing: unknown Routing 'by_magic'; allowed: 'tool_path', 'stick_grasped'"
    with pytest.raises(ValueError, match=re.escape(message)):
        from_dict(data)
    data = to_dict(Config())
    data["agent"]["forward"]["signal"] = "window"
    data["agent"]["interest_cap"] = None
    decoded = from_dict(data)
    assert decoded.agent.forward.signal.value == "window" and decoded.agent.interest_cap is None
    data["protocol"]["problems"] = [{"name": "Z", "position": [0.0, 1.0]}]
    problem = from_dict(data).protocol.problems[0]
    assert (problem.name, problem.position) == ("Z", (0.0, 1.0))
