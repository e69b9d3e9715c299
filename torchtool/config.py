"""Every knob of the model, as frozen dataclasses, and the two named profiles.

Each constant is a field whose docstring cites the section of the behavioural specification
(``shared/reference/icdl2016-model-spec.md``, "spec §x") or the paper's equation it comes from. Where the paper's text
and the original code disagree (spec §5), the field's docstring names the row of the §5 table, and the two profiles
give it different values:

* ``icdl2016`` reproduces what the original code does;
* ``paper`` follows the paper's text where it is explicit and the code's rule where the paper is silent.

The default profile is ``paper``. Any single field can be flipped with :func:`dataclasses.replace` for an ablation.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field


class Profile(enum.Enum):
    """The two named readings of the model (spec §5)."""

    PAPER = "paper"
    """The paper's text where it is explicit, the original code's rule where the paper is silent (the default)."""
    ICDL2016 = "icdl2016"
    """The original code, row by row of the spec's §5 table."""


def parse_profile(profile: Profile | str) -> Profile:
    """Return the :class:`Profile` named by ``profile``.

    Raises:
        ValueError: if the name is not one of the profiles.
    """
    if isinstance(profile, Profile):
        return profile
    for member in Profile:
        if profile == member.value:
            return member
    allowed = ", ".join(repr(p.value) for p in Profile)
    raise ValueError(f"profile: unknown profile {profile!r}; allowed: {allowed}")


class BasisLayout(enum.Enum):
    """Where the DMP basis functions sit on the canonical variable x (spec §1.2, §7)."""

    PYDMPS_2014 = "pydmps_2014"
    """Upstream pydmps as of 2014 (the one the original used): centres ``-ln(linspace(e^-a, 1.05 - e^-a, n))``
    with ``a = alpha_x * run_time``, widths ``n^1.5 / c`` (spec §1.2). For n = 2: c = (1, 0.3825), h = (2.83, 7.39)."""
    PYDMPS_CURRENT = "pydmps_current"
    """Current pydmps releases (2017 and later): centres ``exp(-alpha_x * linspace(0, run_time, n))``, widths
    ``n^1.5 / c / alpha_x`` (spec §7). For n = 2: c = (1, 0.368)."""


@dataclass(frozen=True)
class DmpConfig:
    """The motor primitive: one discrete DMP per joint (spec §1.1–§1.2)."""

    num_joints: int = 3
    """Number of joints, hence of DMPs (spec §1.2: ``DMPs_discrete(dmps=3, ...)``)."""
    num_basis: int = 2
    """Basis functions per joint (spec §1.2: ``bfs=2``)."""
    dt: float = 0.04
    """Integration step, 2/50 (spec §1.2)."""
    num_steps: int = 50
    """Recorded integration steps; the initial state is not recorded (spec §1.2: ``rollout(timesteps=50)``)."""
    run_time: float = 1.0
    """The canonical system's run time, used only to lay out the basis functions (spec §1.2)."""
    alpha_x: float = 1.0
    """Canonical-system decay rate: ``x <- x - alpha_x * x * dt``, x starting at 1 (spec §1.2)."""
    alpha_y: float = 25.0
    """Transformation-system gain alpha_y (spec §1.2)."""
    beta_y: float = 25.0 / 4.0
    """Transformation-system gain beta_y = alpha_y / 4 (spec §1.2)."""
    weight_scale: float = 300.0
    """Motor parameters 0..5 are multiplied by this before use as basis weights (spec §1.1, §5 row 9)."""
    goal_scale: float = 1.0
    """Motor parameters 6..8 are multiplied by this before use as goals (spec §1.1)."""
    start: float = 0.0
    """Start position y0 of every joint, not a parameter (spec §1.1)."""
    basis_layout: BasisLayout = BasisLayout.PYDMPS_2014
    """Centres and widths of the basis functions (spec §1.2; variants in §7)."""
    goal_scaled_forcing: bool = True
    """Whether the forcing term is multiplied by ``goal - y0`` (spec §1.2: it is, in the 2014 library)."""
    zero_goal_front_term: bool = False
    """If true, the forcing term's front factor is x instead of ``x * (goal - y0)`` when the goal equals y0 exactly,
    as in the copy of the author's pydmps fork vendored in explauto (spec §1.2 "Fork difference", §7)."""

    @property
    def num_params(self) -> int:
        """Length of the motor command: weights then goals (spec §1.1)."""
        return self.num_joints * (self.num_basis + 1)

    def basis(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Centres c and widths h of the basis functions (spec §1.2, §7)."""
        n = self.num_basis
        if self.basis_layout is BasisLayout.PYDMPS_2014:
            low = math.exp(-self.alpha_x * self.run_time)
            high = 1.05 - low
            des = [low + (high - low) * i / (n - 1) for i in range(n)] if n > 1 else [low]
            centres = tuple(-math.log(d) for d in des)
            widths = tuple(n**1.5 / c for c in centres)
        else:
            times = [self.run_time * i / (n - 1) for i in range(n)] if n > 1 else [0.0]
            centres = tuple(math.exp(-self.alpha_x * t) for t in times)
            widths = tuple(n**1.5 / c / self.alpha_x for c in centres)
        return centres, widths


@dataclass(frozen=True)
class ArmConfig:
    """The planar 3-link arm (spec §1.3)."""

    link_lengths: tuple[float, float, float] = (0.5, 0.3, 0.2)
    """Link lengths L, base at the origin; they sum to 1, so the hand stays in the unit disk (spec §1.3)."""
    angle_shift: float = 0.5
    """Added to every cumulative joint angle, in units of pi: at rest the arm points up (spec §1.3)."""
    joint_limit: float = 1.0
    """DMP outputs are clipped to [-joint_limit, joint_limit] (units of pi) before the arm uses them (spec §1.2)."""


@dataclass(frozen=True)
class StickConfig:
    """The stick, the tool (spec §1.4)."""

    length: float = 0.3
    """Stick length (spec §1.4)."""
    handle_rest: tuple[float, float] = (-0.75, 0.25)
    """Handle position at rest (spec §1.4)."""
    angle_rest: float = 0.75
    """Stick angle at rest, units of pi: 135 degrees (spec §1.4, §5 row 8)."""
    grasp_radius: float = 0.1
    """The stick is grasped when the hand is strictly within this distance of the handle (spec §1.4)."""
    handle_noise: float = 0.0
    """Std of the Gaussian noise on a held stick's angle, units of pi: 0.1 in environment noise mode 1, 0 in the
    ICDL runs (spec §1.4, §1.10). When positive, :func:`torchtool.env.rollout` needs a random stream."""

    @property
    def magnet_rest(self) -> tuple[float, float]:
        """The magnet (free end) at rest, (-0.96213203, 0.46213203) (spec §1.4)."""
        return (
            self.handle_rest[0] + self.length * math.cos(math.pi * self.angle_rest),
            self.handle_rest[1] + self.length * math.sin(math.pi * self.angle_rest),
        )


@dataclass(frozen=True)
class ToyConfig:
    """The toy, a block that the hand can grasp and the magnet can capture (spec §1.5, §1.9)."""

    hand_grasp_radius: float = 0.2
    """The hand grasps the block when strictly within this distance (spec §1.5, §5 row 7)."""
    magnet_capture_radius: float = 0.1
    """The magnet captures a free block when strictly within this distance (spec §1.5)."""
    rest_magnet_x: float = -0.96213203
    """The hand rule requires the magnet's x to be within ``rest_magnet_tolerance`` of this value, i.e. the stick not
    picked up; the original tests input index 2, the magnet x (spec §1.5, §5 row 7)."""
    rest_magnet_tolerance: float = 1e-4
    """Tolerance of the rest-magnet test above (spec §1.5)."""
    reset_low: tuple[float, float] = (-0.5, -0.5)
    """Lower corner of the box where a reset draws the block uniformly (spec §1.9, §5 row 3)."""
    reset_high: tuple[float, float] = (0.5, 0.5)
    """Upper corner of the reset box (spec §1.9)."""


@dataclass(frozen=True)
class SensoryConfig:
    """How the per-step record becomes the 17-D sensory vector (spec §1.7–§1.8)."""

    sample_rows: tuple[int, int, int] = (16, 32, 49)
    """0-based rows of the 50-step record that are sampled. The original code samples rows 15, 32, 49 (steps 16, 33,
    50); the paper says steps 17, 33, 50, i.e. rows 16, 32, 49 (spec §1.7 step 1, §5 row 4)."""
    clip: float = 1.5
    """The 18 sampled values are clipped to [-clip, clip]; all sensory dims are declared in this box (spec §1.7–1.8)."""
    moved_tolerance: float = 1e-4
    """A coordinate "moved" when it changed by more than this (tool_moved, tool_touched, block_moved; spec §1.7.5)."""


@dataclass(frozen=True)
class EnvConfig:
    """The whole playground: DMP, arm, stick, toy and sensory vector (spec §1)."""

    dmp: DmpConfig = field(default_factory=DmpConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    stick: StickConfig = field(default_factory=StickConfig)
    toy: ToyConfig = field(default_factory=ToyConfig)
    sensory: SensoryConfig = field(default_factory=SensoryConfig)

    @staticmethod
    def for_profile(profile: Profile | str = Profile.PAPER) -> EnvConfig:
        """The environment of a named profile.

        The only environment difference is the trajectory sample rows (spec §5 row 4): ``icdl2016`` samples rows
        (15, 32, 49), ``paper`` rows (16, 32, 49).
        """
        if parse_profile(profile) is Profile.ICDL2016:
            return EnvConfig(sensory=SensoryConfig(sample_rows=(15, 32, 49)))
        return EnvConfig()
