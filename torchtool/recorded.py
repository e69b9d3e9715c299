"""The declared quantities of a step's record: how each is stored per iteration, its trailing shape, its columns.

:class:`~torchtool.agent.StepRecord` declares each of its fields once, with :func:`recorded`; the phase-1 record
(:class:`~torchtool.protocol.Phase1Record`: its storage, how steps are written into it, how checkpoints save it) and
the tables of :mod:`torchtool.metrics` are built from that declaration. A new recorded quantity is one field of
``StepRecord``.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from dataclasses import dataclass
from typing import Any

import torch

from torchtool import huge_pages


class Stored(enum.Enum):
    """How a recorded quantity is kept per iteration: its dtype, and the value of an iteration not yet run."""

    CODE = "code"
    """An enum value or label (space, model): int8, -1."""
    FLAG = "flag"
    """A boolean: bool, False."""
    REAL = "real"
    """A real quantity: the state's floating dtype, NaN."""

    def empty(self, shape: tuple[int, ...], dtype: torch.dtype, device: torch.device | str) -> torch.Tensor:
        """A column of ``shape`` filled with this kind's empty value (``dtype`` is the state's floating dtype)."""
        if self is Stored.CODE:
            return huge_pages.full(shape, -1, torch.int8, device)
        if self is Stored.FLAG:
            return huge_pages.full(shape, False, torch.bool, device)
        return huge_pages.full(shape, float("nan"), dtype, device)


FORWARD = -1
"""A trailing size that is the number of forward models (4), or 0 when they are off."""


@dataclass(frozen=True)
class Recorded:
    """The declaration of one recorded quantity (a field of :class:`~torchtool.agent.StepRecord`).

    Attributes:
        stored: how it is kept per iteration.
        shape: its trailing shape after the agent dimension; :data:`FORWARD` for one entry per forward model.
        logged: whether the phase-1 record keeps it for every iteration.
        columns: the table column of each component (of a 1-D quantity), for :mod:`torchtool.metrics`.
    """

    stored: Stored
    shape: tuple[int, ...] = ()
    logged: bool = True
    columns: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.columns and (len(self.shape) != 1 or self.shape[0] != len(self.columns)):
            raise ValueError(
                f"recorded: {len(self.columns)} table columns {self.columns} for a quantity of trailing shape "
                f"{self.shape}: expected one column per component of a 1-D quantity"
            )

    def trailing(self, forward: bool) -> tuple[int, ...]:
        """The trailing shape, :data:`FORWARD` resolved (4 with the forward models on, else 0)."""
        return tuple((4 if forward else 0) if size == FORWARD else size for size in self.shape)


_DECLARED = "torchtool.recorded"


def recorded(
    stored: Stored, *shape: int, logged: bool = True, columns: tuple[str, ...] = ()
) -> Any:  # a dataclasses.Field
    """Declare a recorded quantity (see :class:`Recorded`) as a dataclass field."""
    return dataclasses.field(metadata={_DECLARED: Recorded(stored, tuple(shape), logged, columns)})


@functools.cache
def declared(cls: type) -> dict[str, Recorded]:
    """Every field of a record class with its declaration, in declaration order.

    Raises:
        TypeError: for a field declared without :func:`recorded`.
    """
    found = {}
    for item in dataclasses.fields(cls):
        if _DECLARED not in item.metadata:
            raise TypeError(f"{cls.__name__}.{item.name}: not declared; declare it with torchtool.recorded.recorded()")
        found[item.name] = item.metadata[_DECLARED]
    return found


def logged(cls: type) -> dict[str, Recorded]:
    """The declared quantities that the phase-1 record keeps for every iteration."""
    return {name: d for name, d in declared(cls).items() if d.logged}
