"""Helpers for the tests that compare agent states: copies of every tensor of a state, and their exact equality."""

from __future__ import annotations

import torch


def all_tensors(state) -> dict[str, torch.Tensor]:
    """Copies of every tensor of an agent state (:meth:`~torchtool.agent.AgentState.every_tensor`)."""
    return {name: value.clone() for name, value in state.every_tensor().items()}


def assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    """The same tensors by name, bit for bit (NaN equal to NaN)."""
    assert a.keys() == b.keys()
    for name in a:
        torch.testing.assert_close(a[name], b[name], rtol=0, atol=0, equal_nan=True, msg=name)
