"""Configuration: the two profiles differ exactly in the listed fields; bad values are rejected."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import typing

import numpy as np
import pytest

from torchtool import spaces
from torchtool.config import (
    DEFAULT_PROFILE,
    PAPER_PROBLEMS,
    PROFILE_DIFFERENCES,
    PROFILE_OVERRIDES,
    AgentConfig,
    ArmConfig,
    BasisLayout,
    Condition,
    Config,
    ConfigError,
    DmpConfig,
    EnvConfig,
    ForwardModelConfig,
    Measure,
    ModelingSchedule,
    NoisePlacement,
    Normalisation,
    Phase2Start,
    ProblemSpec,
    Profile,
    ProtocolConfig,
    Routing,
    Rule,
    SensoryConfig,
    SocialConfig,
    SocialSetting,
    StickConfig,
    ToyConfig,
    differences,
    field_value,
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
        ({"exploration_noise": -1.0}, "exploration_noise: expected a finite non-negative std"),
        ({"interest_cap": 0}, "interest_cap: expected a positive count or None"),
        ({"known_context_radius": 0.0}, "known_context_radius: expected a finite positive radius"),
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
        Config(), {"agent.space_epsilon": 0.3, "env.dmp.weight_scale": 150.0, "agent.routing": Routing.TOOL_PATH}
    )
    assert (config.agent.space_epsilon, config.env.dmp.weight_scale, config.agent.routing) == (
        0.3,
        150.0,
        Routing.TOOL_PATH,
    )
    with pytest.raises(ValueError, match=r"agent: given whole and field by field \(agent\.routing\): give one"):
        with_values(Config(), {"agent": AgentConfig(space_epsilon=0.3), "agent.routing": Routing.TOOL_PATH})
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


CONFIG_CLASSES = (
    DmpConfig,
    ArmConfig,
    StickConfig,
    ToyConfig,
    SensoryConfig,
    EnvConfig,
    ForwardModelConfig,
    AgentConfig,
    ProblemSpec,
    SocialConfig,
    ProtocolConfig,
    Config,
)


def _env(**sensory):
    return EnvConfig(sensory=SensoryConfig(**sensory))


@pytest.mark.parametrize(
    ("build", "message"),
    [
        # enums: a member, never its string value (from_dict and parse_enum read strings)
        (lambda: Config.for_profile("paper", phase2_start="continue"), "protocol.phase2_start: expected one of "
         "'replay_log', 'continue' (a Phase2Start member), got str 'continue'"),
        (lambda: DmpConfig(basis_layout="pydmps_2014"), "dmp.basis_layout: expected one of 'pydmps_2014', "),
        (lambda: with_values(Config(), {"agent.normalisation": "code"}), "agent.normalisation: expected one of "
         "'code', "
         "'eq2' (a Normalisation member), got str 'code'"),
        (lambda: SocialConfig(modeling_schedule="each"), "social.modeling_schedule: expected one of 'first', 'each'"),
        # floats: finite real numbers, in their declared range
        (lambda: AgentConfig(exploration_noise=math.nan), "exploration_noise: expected a finite non-negative std, "
         "got nan"),
        (lambda: AgentConfig(exploration_noise=math.inf), "exploration_noise: expected a finite non-negative std, "
         "got inf"),
        (lambda: AgentConfig(known_context_radius=math.nan), "known_context_radius: expected a finite positive radius"),
        (lambda: AgentConfig(moved_tolerance=-1), "moved_tolerance: expected a finite non-negative tolerance, got -1"),
        (lambda: AgentConfig(space_epsilon="0.1"), "space_epsilon: expected a probability in [0, 1], got str '0.1'"),
        (lambda: AgentConfig(strategy_epsilon=True), "strategy_epsilon: expected a probability in [0, 1], got bool"),
        (lambda: AgentConfig(competence_no_grasp=-math.inf), "competence_no_grasp: expected a finite number, got -inf"),
        (lambda: DmpConfig(dt=math.nan), "dmp.dt: expected a finite positive number, got nan"),
        (lambda: DmpConfig(alpha_x=0.0), "dmp.alpha_x: expected a finite positive number, got 0.0"),
        (lambda: DmpConfig(alpha_x=60.0), "dmp.alpha_x: expected alpha_x * dt < 1, so that the canonical system"),
        (lambda: with_values(Config(), {"env.sensory.clip": 2.0}), "env.sensory.clip: expected 1.5 with a learner"),
        (
            lambda: with_values(Config(), {"agent.moved_tolerance": 1e-3}),
            "agent.moved_tolerance: expected the environment's env.sensory.moved_tolerance (0.0001)",
        ),
        (lambda: DmpConfig(weight_scale=10**400), "dmp.weight_scale: expected a finite number, got 1000"),
        (lambda: StickConfig(grasp_radius=-0.1), "stick.grasp_radius: expected a finite non-negative radius, got -0.1"),
        (lambda: StickConfig(handle_noise=-0.1), "stick.handle_noise: expected a finite non-negative std, got -0.1"),
        (lambda: ToyConfig(hand_grasp_radius=math.inf), "toy.hand_grasp_radius: expected a finite non-negative radius"),
        (lambda: ToyConfig(reset_low=(0.6, 0.0)), "toy.reset_low: expected a corner at or below toy.reset_high in "
         "each coordinate, got reset_low = (0.6, 0.0) and reset_high = (0.5, 0.5)"),
        (lambda: SensoryConfig(clip=0.0), "sensory.clip: expected a finite positive number, got 0.0"),
        (lambda: SensoryConfig(moved_tolerance=-1e-4), "sensory.moved_tolerance: expected a finite non-negative"),
        (lambda: ForwardModelConfig(learning_rate=math.nan), "forward.learning_rate: expected a finite positive step"),
        (lambda: SocialConfig(hint_strength=math.nan), "social.hint_strength: expected a probability in [0, 1], got"),
        # ints: real integers (not bool, not float, not str), in their declared range
        (lambda: ProtocolConfig(attempts=2.5), "attempts: expected a positive count, got float 2.5"),
        (lambda: ProtocolConfig(bootstrap=2.5), "bootstrap: expected a non-negative count, got float 2.5"),
        (lambda: ProtocolConfig(bootstrap="100"), "bootstrap: expected a non-negative count, got str '100'"),
        (lambda: ProtocolConfig(reset_period=math.nan), "reset_period: expected a positive period, got float nan"),
        (lambda: ProtocolConfig(phase1_iterations=True), "phase1_iterations: expected a non-negative count, got bool"),
        (lambda: AgentConfig(interest_cap=2.5), "interest_cap: expected a positive count or None, got float 2.5"),
        (lambda: AgentConfig(known_context_cap=0), "known_context_cap: expected a positive count or None, got 0"),
        (lambda: AgentConfig(im_window=0), "im_window: expected a positive integer, got 0"),
        (lambda: AgentConfig(interest_min_samples=0), "interest_min_samples: expected a positive count, got 0"),
        (lambda: AgentConfig(im_identical_goal_cap=0), "im_identical_goal_cap: expected a positive count, got 0"),
        (lambda: DmpConfig(num_steps=0), "dmp.num_steps: expected a positive count, got 0"),
        (lambda: DmpConfig(num_basis=2.0), "dmp.num_basis: expected a positive count, got float 2.0"),
        (lambda: ForwardModelConfig(hidden=1.5), "forward.hidden: expected a positive integer, got float 1.5"),
        (lambda: SocialConfig(demonstrator_starts=2.5), "social.demonstrator_starts: expected a positive count, got"),
        (lambda: SocialConfig(demonstrator_starts="64"), "social.demonstrator_starts: expected a positive count, got "
         "str '64'"),
        (lambda: SocialConfig(demonstrator_seed=1.5), "social.demonstrator_seed: expected a 64-bit integer in "
         "[-2**63, 2**64), got float 1.5"),
        (lambda: SocialConfig(demonstrator_seed=2**64), "social.demonstrator_seed: expected a 64-bit integer"),
        # bools, strings, nested configs
        (lambda: ForwardModelConfig(enabled=1), "forward.enabled: expected True or False, got int 1"),
        (lambda: DmpConfig(goal_scaled_forcing="yes"), "dmp.goal_scaled_forcing: expected True or False, got str"),
        (lambda: ProblemSpec(1, (0.0, 1.2)), "problem.name: expected a string, got int 1"),
        (lambda: Config(agent=None), "agent: expected an AgentConfig, got NoneType None"),
        (lambda: AgentConfig(forward={"enabled": True}), "forward: expected a ForwardModelConfig, got dict"),
        (lambda: EnvConfig(toy=StickConfig()), "toy: expected a ToyConfig, got StickConfig"),
        # tuples: tuples (not lists) of the declared length, item by item
        (lambda: ArmConfig(link_lengths=[0.5, 0.3, 0.2]), "arm.link_lengths: expected a tuple of 3 values, each a "
         "finite positive number, got list [0.5, 0.3, 0.2]"),
        (lambda: ArmConfig(link_lengths=(0.5, -0.3, 0.2)), "arm.link_lengths[1]: expected a finite positive number"),
        (lambda: StickConfig(handle_rest=(0.0,)), "stick.handle_rest: expected a tuple of 2 values, each a finite "
         "number, got 1 values (0.0,)"),
        (lambda: ProblemSpec("A", (0.0, math.nan)), "problem.position[1]: expected a finite number, got nan"),
        (lambda: ProtocolConfig(experience=(10.5,)), "experience[0]: expected a non-negative count, got float 10.5"),
        (lambda: ProtocolConfig(experience=(-1,)), "experience[0]: expected a non-negative count, got -1"),
        (lambda: ProtocolConfig(experience=[10]), "experience: expected a tuple of values, each a non-negative count"),
        (lambda: ProtocolConfig(experience=(10, 10)), "experience: expected distinct non-negative levels, got (10, "),
        (lambda: ProtocolConfig(problems=()), "problems: expected at least one phase-2 problem"),
        (lambda: ProtocolConfig(problems=(ProblemSpec("A", (0.0, 1.2)), ProblemSpec("A", (0.1, 1.2)))),
         "problems: expected distinct, non-empty names (the tables' problem column), got ['A', 'A']"),
        (lambda: ProtocolConfig(problems=(ProblemSpec("", (0.0, 1.2)),)), "problems: expected distinct, non-empty "
         "names"),
        (lambda: ProtocolConfig(problems=(("A", (0.0, 1.2)),)), "problems[0]: expected a ProblemSpec, got tuple"),
        (lambda: ProtocolConfig(problems=list(PAPER_PROBLEMS)), "problems: expected a tuple of values, each a "
         "ProblemSpec, got list"),
        # the sample rows: exactly spaces.NUM_SAMPLES increasing rows of the DMP's record
        (lambda: with_values(Config(), {"env.sensory.sample_rows": (1, 2)}), "env.sensory.sample_rows: expected a "
         "tuple "
         "of 3 values, each a non-negative step index, got 2 values (1, 2)"),
        (lambda: with_values(Config(), {"env.sensory.sample_rows": (15, 32, 60)}), "env.sensory.sample_rows: "
         "expected "
         "rows of the dmp.num_steps = 50 recorded steps, in [0, 49], got (15, 32, 60)"),
        (lambda: SensoryConfig(sample_rows=(-1, 32, 49)), "sensory.sample_rows[0]: expected a non-negative step "
         "index, got -1"),
        (lambda: SensoryConfig(sample_rows=(32, 16, 49)), "sensory.sample_rows: expected increasing rows"),
        (lambda: SensoryConfig(sample_rows=(16, 16, 49)), "sensory.sample_rows: expected increasing rows"),
        (lambda: SensoryConfig(sample_rows=(15.0, 32, 49)), "sensory.sample_rows[0]: expected a non-negative step "
         "index, got float 15.0"),
        (lambda: EnvConfig(dmp=DmpConfig(num_steps=40)), "sensory.sample_rows: expected rows of the dmp.num_steps = "
         "40 recorded steps, in [0, 39], got (16, 32, 49)"),
        # the DMP must drive the 3-link arm from the 9-D motor command
        (lambda: EnvConfig(dmp=DmpConfig(num_basis=5)), "dmp.num_basis: expected 2, so that the motor command has "
         "spaces.MOTOR_DIM = 9 parameters"),
        (lambda: EnvConfig(dmp=DmpConfig(num_joints=1, num_basis=8)), "dmp.num_joints: expected 3, one DMP per arm "
         "link, got 1"),
        # the toy's rest-magnet test follows the stick; resets and problems lie in the sensory box
        (lambda: with_values(Config(), {"env.stick.length": 0.25}), "env.toy.rest_magnet_x: expected the stick's "
         "resting magnet x, -0.9267766952966369 (stick.magnet_rest, from stick.handle_rest, length and angle_rest), "
         "within toy.rest_magnet_tolerance = 0.0001, got -0.96213203: else the hand could never take the toy"),
        (lambda: with_values(Config(), {"env.stick.angle_rest": 0.7}), "env.toy.rest_magnet_x: expected the stick's "
         "resting magnet x"),
        (lambda: with_values(Config(), {"env.toy.reset_high": (1.6, 0.5)}), "env.toy.reset_high: expected a corner "
         "in the sensory box [-1.5, 1.5]^2 (sensory.clip, model.md §1.8): a toy drawn outside it would read as moved "
         "by the clipping (§1.7.3), got (1.6, 0.5)"),
        (lambda: with_values(Config(), {"env.toy.reset_low": (-0.5, -1.51)}), "env.toy.reset_low: expected a corner "
         "in the sensory box"),
        (lambda: with_values(Config(), {"protocol.problems": (ProblemSpec("D", (0.0, 1.6)),)}), "protocol.problems: "
         "problem 'D' puts the toy at (0.0, 1.6), outside the sensory box [-1.5, 1.5]^2 (env.sensory.clip, model.md "
         "§1.8), where its displacement could not be measured"),
    ],
)  # fmt: skip
def test_bad_values_name_the_field_and_what_is_allowed(build, message):
    with pytest.raises(ValueError, match="^" + re.escape(message)) as raised:
        build()
    assert "\n" not in str(raised.value)


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"agent.space_epsilon": 2.0}, "agent.space_epsilon: expected a probability in [0, 1], got 2.0"),
        ({"env.dmp.num_steps": 0}, "env.dmp.num_steps: expected a positive count, got 0"),
        ({"agent.forward.hidden": 0}, "agent.forward.hidden: expected a positive integer, got 0"),
        ({"protocol.social.hint_strength": 3.0}, "protocol.social.hint_strength: expected a probability in [0, 1]"),
        ({"protocol.experience": (5, 20000)}, "protocol.experience: levels [20000] exceed phase1_iterations = 10000"),
        ({"env.dmp.num_steps": 40}, "env.sensory.sample_rows: expected rows of the dmp.num_steps = 40 recorded"),
    ],
)
def test_with_values_names_a_refused_field_by_its_whole_path(values, message):
    """A nested config's own checks name its fields from that config (``dmp.num_steps``); the path given to
    with_values starts at the top, and so does its error."""
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        with_values(Config.for_profile("paper"), values)


def test_enum_strings_take_no_branch_silently():
    """The three reported cases: a string where a member belongs no longer picks the other branch."""
    with pytest.raises(ValueError, match="phase2_start"):
        Config.for_profile("paper", phase2_start="continue")
    with pytest.raises(ValueError, match="basis_layout"):
        DmpConfig(basis_layout="pydmps_2014").basis()
    with pytest.raises(ValueError, match="normalisation"):
        with_values(Config(), {"agent.normalisation": "code"})
    # the members themselves take their branch; the JSON view reads the strings into members
    assert Config.for_profile("paper", phase2_start=Phase2Start.CONTINUE).protocol.phase2_start is Phase2Start.CONTINUE
    assert DmpConfig(basis_layout=BasisLayout.PYDMPS_2014).basis() == DmpConfig().basis()
    code = with_values(Config(), {"agent.normalisation": Normalisation.CODE}).agent
    assert code.toy_normaliser == Config.for_profile("icdl2016").agent.toy_normaliser == 3.0 * math.sqrt(11.0)
    data = to_dict(Config())
    data["agent"]["normalisation"] = "code"
    data["protocol"]["phase2_start"] = "replay_log"
    data["env"]["dmp"]["basis_layout"] = "pydmps_current"
    decoded = from_dict(data)
    assert decoded.agent.normalisation is Normalisation.CODE
    assert decoded.protocol.phase2_start is Phase2Start.REPLAY_LOG
    assert decoded.env.dmp.basis_layout is BasisLayout.PYDMPS_CURRENT


def test_every_field_of_every_config_has_a_declared_check():
    """Each config checks its fields at construction, and each field's hint is one the generic check knows."""
    for cls in CONFIG_CLASSES:
        assert "__post_init__" in vars(cls), cls
        cls(**({"name": "A", "position": (0.0, 1.2)} if cls is ProblemSpec else {}))  # TypeError for an unknown hint
    for profile in Profile:
        config = Config.for_profile(profile)
        assert from_dict(json.loads(json.dumps(to_dict(config)))) == config
    hint = typing.get_type_hints(SensoryConfig)["sample_rows"]
    assert len(typing.get_args(hint)) == spaces.NUM_SAMPLES


def test_a_stick_of_another_geometry_takes_its_rest_magnet_with_it():
    stick = StickConfig(length=0.25, handle_rest=(-0.7, 0.3))
    env = EnvConfig(stick=stick, toy=ToyConfig(rest_magnet_x=stick.magnet_rest[0]))
    assert env.toy.rest_magnet_x == pytest.approx(-0.7 - 0.25 * math.sqrt(0.5))
    with_values(Config(), {"env.toy.reset_low": (-1.5, -1.5), "env.toy.reset_high": (1.5, 1.5)})  # the box's edge


def test_legitimate_values_still_pass():
    assert AgentConfig(space_epsilon=1, strategy_epsilon=0, exploration_noise=0).space_epsilon == 1
    assert AgentConfig(interest_cap=None, known_context_cap=None).interest_cap is None
    assert ProtocolConfig(experience=(), bootstrap=0, phase1_iterations=0).experience == ()
    assert ProtocolConfig(experience=(0, 5), phase1_iterations=5).experience == (0, 5)
    assert SocialConfig(SocialSetting.HINT, 0, ModelingSchedule.EACH, 1, -(2**63)).demonstrator_seed == -(2**63)
    assert StickConfig(grasp_radius=0.0, handle_noise=0.1).grasp_radius == 0.0
    assert ToyConfig(reset_low=(0.1, 0.1), reset_high=(0.1, 0.1)).reset_low == (0.1, 0.1)
    assert EnvConfig(sensory=SensoryConfig(sample_rows=(0, 1, 49))).sensory.sample_rows == (0, 1, 49)
    assert DmpConfig(num_basis=5).num_params == 18  # a DMP alone may have any size; the playground's needs 9
    assert ProtocolConfig(problems=(ProblemSpec("Z", (0, 1)),)).problems[0].position == (0, 1)


def test_numpy_scalars_are_stored_as_python_numbers():
    agent = AgentConfig(space_epsilon=np.float32(0.25), interest_cap=np.int64(3), exploration_noise=np.float64(0.1))
    assert (type(agent.space_epsilon), type(agent.interest_cap), type(agent.exploration_noise)) == (float, int, float)
    assert agent == AgentConfig(space_epsilon=0.25, interest_cap=3, exploration_noise=0.1)
    protocol = ProtocolConfig(experience=(np.int64(10), np.int32(20)), phase1_iterations=np.int64(20))
    assert [type(level) for level in protocol.experience] == [int, int] and protocol.experience == (10, 20)
    assert type(protocol.phase1_iterations) is int
    assert ForwardModelConfig(enabled=np.bool_(True)).enabled is True
    hash(Config(agent=agent, protocol=protocol))
    json.dumps(to_dict(Config(agent=agent, protocol=protocol)))
    with pytest.raises(ValueError, match=r"^attempts: expected a positive count, got float64 .*2\.5"):
        ProtocolConfig(attempts=np.float64(2.5))
    with pytest.raises(ValueError, match=r"^forward\.enabled: expected True or False, got int64 "):
        ForwardModelConfig(enabled=np.int64(1))


def test_from_dict_names_a_bad_saved_value():
    data = to_dict(Config())
    data["env"]["sensory"]["sample_rows"] = [15, 32]
    with pytest.raises(ValueError, match="^" + re.escape("env.sensory.sample_rows: expected a tuple of 3 values")):
        from_dict(data)
    data = to_dict(Config())
    data["protocol"]["experience"] = 5
    message = "protocol.experience: expected a tuple of values, each a non-negative"
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        from_dict(data)


def _saved(path, value):
    """The JSON view of the default config with the entry at ``path`` (keys and list indices) set, or deleted."""
    data = to_dict(Config())
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is _DELETED:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


_DELETED = object()


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        # a nested config's own checks name the field from that config (dmp.dt); from_dict names it from the top
        (("env", "dmp", "dt"), -1.0, "env.dmp.dt: expected a finite positive number, got -1.0"),
        (("env", "dmp", "alpha_x"), 60.0, "env.dmp.alpha_x: expected alpha_x * dt < 1"),
        (("env", "dmp", "num_steps"), 40, "env.sensory.sample_rows: expected rows of the dmp.num_steps = 40"),
        (("env", "toy", "reset_low"), [0.6, 0.0], "env.toy.reset_low: expected a corner at or below toy.reset_high"),
        (("agent", "space_epsilon"), 3, "agent.space_epsilon: expected a probability in [0, 1], got 3"),
        (("agent", "forward", "hidden"), 0, "agent.forward.hidden: expected a positive integer, got 0"),
        (("protocol", "social", "hint_strength"), 3.0, "protocol.social.hint_strength: expected a probability"),
        (("protocol", "experience"), [5, 20000], "protocol.experience: levels [20000] exceed phase1_iterations"),
        # a problem of the list is named by its index, as a tuple's item is ([i])
        (("protocol", "problems", 1, "name"), 3, "protocol.problems[1].name: expected a string, got int 3"),
        (("protocol", "problems", 1, "position", 1), math.nan, "protocol.problems[1].position[1]: expected a finite"),
        (("protocol", "problems", 1, "x"), 3, "protocol.problems[1]: unknown fields ['x'] in ProblemSpec; allowed: "
         "['name', 'position']"),
        (("protocol", "problems", 1, "name"), _DELETED, "protocol.problems[1]: missing fields ['name'] in ProblemSpec "
         "(they have no default)"),
        (("protocol", "problems", 1), 3, "protocol.problems[1]: expected an object for ProblemSpec, got int"),
        # the reader's own refusals name the object they are about
        (("env", "dmp", "foo"), 3, "env.dmp: unknown fields ['foo'] in DmpConfig; allowed: ['alpha_x', "),
        (("agent", "forward"), 3, "agent.forward: expected an object for ForwardModelConfig, got int"),
        (("envv",), {}, "config: unknown fields ['envv'] in Config; allowed: ['agent', 'env', 'protocol']"),
        # an enum's unknown value, as any other refusal (a ConfigError)
        (("agent", "tie_rule"), 5, "agent.tie_rule: unknown TieRule 5; allowed: 'random', 'lowest_index'"),
        (("protocol", "social", "setting"), "x", "protocol.social.setting: unknown SocialSetting 'x'; allowed: "),
    ],
)  # fmt: skip
def test_from_dict_names_a_nested_refusal_by_its_whole_path(path, value, message):
    with pytest.raises(ConfigError, match="^" + re.escape(message)) as raised:
        from_dict(_saved(path, value))
    assert isinstance(raised.value, ValueError) and raised.value.args == (str(raised.value),)


@dataclasses.dataclass(frozen=True)
class _Holder:
    """A config that holds an environment under a name its own checks also use for a sub-config (``toy``)."""

    toy: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    dmp: EnvConfig = dataclasses.field(default_factory=EnvConfig)


@pytest.mark.parametrize(
    ("config", "values", "message"),
    [
        # the environment's cross checks name toy.rest_magnet_x and dmp.num_basis from the environment: once more
        # its own path in front, whatever the first word of the message
        (_Holder(), {"toy.stick.length": 0.25}, "toy.toy.rest_magnet_x: expected the stick's resting magnet x"),
        (_Holder(), {"dmp.dmp.num_basis": 5}, "dmp.dmp.num_basis: expected 2, so that the motor command has"),
        (_Holder(), {"toy.toy.reset_low": (0.6, 0.0)}, "toy.toy.reset_low: expected a corner at or below"),
        (_Holder(), {"dmp.dmp.dt": -1.0}, "dmp.dmp.dt: expected a finite positive number, got -1.0"),
        # a config given alone keeps its own name
        (DmpConfig(), {"dt": -1.0}, "dmp.dt: expected a finite positive number, got -1.0"),
        (EnvConfig(), {"dmp.dt": -1.0}, "dmp.dt: expected a finite positive number, got -1.0"),
        (EnvConfig(), {"dmp.num_basis": 5}, "dmp.num_basis: expected 2, so that the motor command has"),
        (AgentConfig(), {"forward.hidden": 0}, "forward.hidden: expected a positive integer, got 0"),
        (ProtocolConfig(), {"experience": (20000,)}, "experience: levels [20000] exceed phase1_iterations"),
        (Config(), {"env.dmp.num_basis": 5}, "env.dmp.num_basis: expected 2, so that the motor command has"),
        (Config(), {"env.sensory.clip": 2.0}, "env.sensory.clip: expected 1.5 with a learner"),
    ],
)
def test_with_values_names_a_refusal_once_from_the_given_config(config, values, message):
    """Each refusal is a ConfigError that knows its field and the config that refused it, not read from its text."""
    with pytest.raises(ConfigError, match="^" + re.escape(message)):
        with_values(config, values)


def test_a_refusal_knows_its_field_and_its_config():
    import pickle

    with pytest.raises(ConfigError) as raised:
        with_values(Config(), {"env.dmp.dt": -1.0})
    error = raised.value
    assert (error.field, error.name, error.reason) == ("dt", "env.dmp.", "expected a finite positive number, got -1.0")
    copy = pickle.loads(pickle.dumps(error))  # as a worker process sends it back
    assert (type(copy), str(copy), copy.field, copy.name) == (ConfigError, str(error), "dt", "env.dmp.")
    with pytest.raises(ConfigError) as raised:
        ArmConfig(link_lengths=(0.5, -0.3, 0.2))
    assert (raised.value.field, raised.value.name) == ("link_lengths[1]", "arm.")


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"agent.space_epsilon.x": 1}, "agent.space_epsilon.x: agent.space_epsilon is a field, not a "
         "sub-configuration (it holds a probability in [0, 1]): name it whole, 'agent.space_epsilon'; the "
         "sub-configurations of AgentConfig: ['forward']"),
        ({"protocol.problems.name": "Z"}, "protocol.problems.name: protocol.problems is a field, not a "
         "sub-configuration (it holds a tuple of values, each a ProblemSpec): name it whole, 'protocol.problems'"),
        ({"env.arm.link_lengths.x": 1}, "env.arm.link_lengths.x: env.arm.link_lengths is a field, not a "
         "sub-configuration (it holds a tuple of 3 values, each a finite positive number): name it whole, "
         "'env.arm.link_lengths'; ArmConfig has none"),
        ({"agent.interest_cap.x": 1}, "agent.interest_cap.x: agent.interest_cap is a field, not a sub-configuration "
         "(it holds a positive count or None)"),
        ({"agent.": AgentConfig()}, "'agent.': expected a dotted field path, field names joined by single dots (e.g. "
         "'env.dmp.dt'), got an empty name (a leading, trailing or doubled dot)"),
        ({"agent.": 1}, "'agent.': expected a dotted field path"),
        ({"agent..space_epsilon": 0.1}, "'agent..space_epsilon': expected a dotted field path"),
        ({".agent": AgentConfig()}, "'.agent': expected a dotted field path"),
        ({"": Config()}, "'': expected a dotted field path"),
        ({"agent.space_epsilon": 0.1, "env.": 1}, "'env.': expected a dotted field path"),
        ({("agent", "space_epsilon"): 0.1}, "('agent', 'space_epsilon'): expected a dotted field path (a string, "
         "e.g. 'env.dmp.dt'), got tuple"),
    ],
)  # fmt: skip
def test_with_values_refuses_a_path_into_a_field_or_with_an_empty_name(values, message):
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        with_values(Config(), values)


def test_field_value_names_an_unknown_path_and_the_fields_there():
    config = Config.for_profile("icdl2016")
    assert field_value(config, "agent.space_epsilon") == 0.2
    assert field_value(config, "env.dmp.basis_layout") == "pydmps_2014"
    assert field_value(config, "env.sensory.sample_rows") == [15, 32, 49]
    assert field_value(config, "agent.forward") == to_dict(config.agent.forward)
    allowed = sorted(field.name for field in dataclasses.fields(AgentConfig))
    for path, message in [
        ("agent.spaceepsilon", f"agent.spaceepsilon: unknown field 'spaceepsilon' of AgentConfig; allowed: {allowed}"),
        ("agnt.space_epsilon", "agnt.space_epsilon: unknown field 'agnt' of Config; allowed: ['agent', 'env', "),
        ("env.dmp.dtt", "env.dmp.dtt: unknown field 'dtt' of DmpConfig; allowed: ['alpha_x', "),
        ("agent.space_epsilon.x", "agent.space_epsilon.x: agent.space_epsilon is a field, not a sub-configuration"),
        ("protocol.problems.0", "protocol.problems.0: protocol.problems is a field, not a sub-configuration"),
        ("agent.", "'agent.': expected a dotted field path, field names joined by single dots"),
        ("agent..forward", "'agent..forward': expected a dotted field path"),
    ]:
        with pytest.raises(KeyError) as raised:
            field_value(config, path)
        assert raised.value.args[0].startswith(message), (path, raised.value.args[0])


def test_differences_reports_a_key_that_one_side_lacks():
    assert differences({"a": 1, "b": {"c": None}}, {"a": 1, "b": {"c": None}}) == []
    assert differences({"a": None}, {}) == ["a (only in the first)"]  # was taken for None: no difference
    assert differences({}, {"a": None}) == ["a (only in the second)"]
    assert differences({"a": {"b": 1, "c": 2}}, {"a": {"b": 3}, "d": [1]}) == [
        "a.b",
        "a.c (only in the first)",
        "d (only in the second)",
    ]
    assert differences({"a": {"b": 1}}, {"a": 2}) == ["a"]  # a group against a value: the group's path
    assert differences({"x": 1}, {}, "config.", ("the recorded run", "this one")) == [
        "config.x (only in the recorded run)"
    ]
    old, new = to_dict(Config()), to_dict(Config.for_profile("icdl2016"))
    del old["agent"]["forward"]["window"]
    assert differences(old, new)[:2] == ["agent.contextual_progress", "agent.exploration_noise"]
    assert "agent.forward.window (only in the second)" in differences(old, new)
