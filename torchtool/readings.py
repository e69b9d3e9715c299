"""The readings that the paper's text leaves open, and the audit grid that measures them.

See docs/model.md "Readings of the text".

Where the text of Forestier & Oudeyer (2016) admits more than one rule, each rule is a value of one configuration
field; :data:`READINGS` lists those fields, the value the ``paper`` profile takes and the alternatives. The audit
(:func:`variants`, the sweep preset ``"readings"``) runs the ``paper`` profile and, for each alternative, the same
agents with that one field changed.
"""

from __future__ import annotations

from dataclasses import dataclass

from torchtool.config import (
    ContextualProgress,
    KnownContextChoice,
    NoisePlacement,
    Normalisation,
    Phase2Start,
    Profile,
)


@dataclass(frozen=True)
class Reading:
    """One open point of the text: the field, the ``paper`` profile's value and the other readings' values."""

    field: str
    topic: str
    chosen: str
    alternatives: tuple[str, ...]


READINGS: tuple[Reading, ...] = (
    Reading(
        "agent.noise_placement",
        "where the exploration noise enters for the toy",
        NoisePlacement.BOTH_LEVELS.value,
        (NoisePlacement.CONTEXTUAL_OUTPUT.value, NoisePlacement.MOTOR_IF_KNOWN.value),
    ),
    Reading(
        "agent.contextual_progress",
        "the learning progress of models 3 and 4 (Eq. 3 signed, or the code's absolute change)",
        ContextualProgress.SIGNED_EQ3.value,
        (ContextualProgress.ABSOLUTE_MIN_OLD.value,),
    ),
    Reading(
        "agent.normalisation",
        "the normaliser of distances in the toy space (Eq. 2)",
        Normalisation.EQ2.value,
        (Normalisation.CODE.value,),
    ),
    Reading(
        "agent.known_context_choice",
        "the cost rule of the known-context choice",
        KnownContextChoice.SMALLEST_COST.value,
        (KnownContextChoice.PENALISED_NEAREST.value,),
    ),
    Reading(
        "protocol.phase2_start",
        "the agent phase 2 starts from",
        Phase2Start.CONTINUE.value,
        (Phase2Start.REPLAY_LOG.value,),
    ),
)
"""The fields the audit measures, in the order of its cells: the points the text leaves open (the noise placement,
the contextual models' progress, the agent phase 2 starts from) and two rules it states that the original code
replaces (the normaliser, the known-context choice). docs/model.md "Readings of the text" discusses each."""


@dataclass(frozen=True)
class ReadingVariant:
    """One cell of the audit: the ``paper`` profile with the fields ``values`` set (none for the reference)."""

    profile: Profile
    name: str
    values: tuple[tuple[str, object], ...]


def variants() -> list[ReadingVariant]:
    """The audit grid: the ``paper`` profile, then each alternative reading alone."""
    result = [ReadingVariant(Profile.PAPER, "paper (reference)", ())]
    for reading in READINGS:
        for value in reading.alternatives:
            result.append(ReadingVariant(Profile.PAPER, f"paper, {reading.field} = {value}", ((reading.field, value),)))
    return result
