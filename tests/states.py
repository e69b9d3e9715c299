"""Helpers for the tests that compare agent states: copies of every tensor of a state, and their exact equality."""

from __future__ import annotations

import dataclasses

import torch


def all_tensors(state) -> dict[str, torch.Tensor]:
    """Copies of every tensor of an agent state: its own by name (``"context"``), its parts' as ``"<part>.<field>"``."""
    found = {name: value.clone() for name, value in state.tensors().items()}
    for owner, part in state.parts().items():
        found.update({f"{owner}.{item.name}": getattr(part, item.name).clone() for item in dataclasses.fields(part)})
    return found


def assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    """The same tensors by name, bit for bit (NaN equal to NaN)."""
    assert a.keys() == b.keys()
    for name in a:
        torch.testing.assert_close(a[name], b[name], rtol=0, atol=0, equal_nan=True, msg=name)
