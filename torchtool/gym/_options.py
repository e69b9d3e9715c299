"""Reading an option given as an enum member or its value, with an error that names the allowed values."""

from __future__ import annotations

import enum
from typing import TypeVar

E = TypeVar("E", bound=enum.Enum)


def parse_option(kind: type[E], value: object, name: str) -> E:
    """The member of ``kind`` that ``value`` is or names.

    Raises:
        ValueError: naming the option and the allowed values, if ``value`` is neither a member nor a member's value.
    """
    if isinstance(value, kind):
        return value
    for member in kind:
        if value == member.value:
            return member
    allowed = ", ".join(repr(member.value) for member in kind)
    raise ValueError(f"{name}: unknown value {value!r}; allowed: {allowed}")
