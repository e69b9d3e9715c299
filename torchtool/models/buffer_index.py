"""The search indexes kept beside memory buffers: one per (buffer, kind of index), valid while the buffer only grows.

An index (a per-agent k-d tree, ``kd_index.KdIndex``, or grid, ``grid_index.GridIndex``) is found by its buffer's
memory address, shape, strides and dtype, and only while the tensor it was first made for is alive. It holds, per
agent, how many of the buffer's points it covers; a search first checks them against the counts (``count >= built``
per agent). Appends beyond the counts need no notice; :func:`forget` (called by ``memory.truncate_``, the one place
where items are forgotten, through ``neighbours.forget``) drops what a truncation invalidates.
"""

from __future__ import annotations

import enum
import math
import weakref
from typing import Protocol, TypeVar

import numpy as np
import torch


class BufferIndex(Protocol):
    """What a kind of index provides: an empty one for a buffer's shape, and forgetting agents' points."""

    @staticmethod
    def shapes(
        num_agents: int, dim: int, capacity: int, dtype: np.dtype
    ) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """The shape and dtype of each array of :meth:`empty` (its size, known without allocating it)."""

    @staticmethod
    def empty(num_agents: int, dim: int, capacity: int, dtype: np.dtype) -> BufferIndex:
        """An index for a buffer (A, D, N) of this dtype that covers no point yet."""

    def forget(self, new_count: np.ndarray | None) -> None:
        """Drop what covers points beyond ``new_count`` (A,) (everything for None)."""


Index = TypeVar("Index", bound=BufferIndex)


class IndexKind(enum.Enum):
    """A kind of index that a searched buffer gets beside it, as ``AgentState.indexed_buffers`` declares.

    The searches make them (``neighbours``): the declaration is what ``footprint`` counts before a run, and a test
    checks that the searches of a run make exactly the declared ones.
    """

    KD_TREE = "k-d trees"
    """``kd_index.KdIndex``: the nearest-neighbour searches (``neighbours.nearest``)."""
    GRID = "grids"
    """``grid_index.GridIndex``: the radius searches over 2-D points (contexts, contextual goals)."""

    def index_class(self) -> type[BufferIndex]:
        """The index's class (its module imported here: numba compiles its kernels on first use)."""
        if self is IndexKind.KD_TREE:
            from torchtool.models.kd_index import KdIndex

            return KdIndex
        from torchtool.models.grid_index import GridIndex

        return GridIndex

    def bytes_per_agent(self, dim: int, capacity: int, dtype: torch.dtype) -> int:
        """The bytes of one agent's index over a buffer (A, ``dim``, ``capacity``) of ``dtype`` (none allocated)."""
        shapes = self.index_class().shapes(1, dim, capacity, torch.empty(0, dtype=dtype, device="cpu").numpy().dtype)
        return sum(math.prod(shape) * kind.itemsize for shape, kind in shapes.values())


def forget_built(built: np.ndarray, new_count: np.ndarray | None) -> None:
    """An index forgets, in place: what it covers per agent (``built`` (A,)) drops to 0 beyond ``new_count``.

    ``new_count`` (A,), or None for every agent; an agent's index is rebuilt at its next search.
    """
    if new_count is None:
        built[:] = 0
    else:
        built[built > new_count] = 0


_INDEXES: dict[tuple, tuple[weakref.ref, BufferIndex, tuple[int, int]]] = {}


def _place(buffer: torch.Tensor) -> tuple:
    return (buffer.data_ptr(), tuple(buffer.shape), tuple(buffer.stride()), buffer.dtype)


def _extent(buffer: torch.Tensor) -> tuple[int, int]:
    """The byte range [start, stop) that a tensor's elements occupy."""
    span = 1 + sum((size - 1) * stride for size, stride in zip(buffer.shape, buffer.stride(), strict=True))
    return buffer.data_ptr(), buffer.data_ptr() + span * buffer.element_size()


def has_index(kind: type[BufferIndex], buffer: torch.Tensor) -> bool:
    """Whether a buffer has an index of this kind (built for some agents or not)."""
    found = _INDEXES.get((kind, *_place(buffer)))
    return found is not None and found[0]() is buffer


def index_for(kind: type[Index], buffer: torch.Tensor) -> Index:
    """The index of this kind of a CPU buffer (A, D, N), created empty on first use."""
    key = (kind, *_place(buffer))
    found = _INDEXES.get(key)
    if found is not None and found[0]() is not None:
        return found[1]
    num, dim, capacity = buffer.shape
    index = kind.empty(num, dim, capacity, buffer.detach().numpy().dtype)

    def drop(ref: weakref.ref, key: tuple = key) -> None:
        if _INDEXES.get(key, (None,))[0] is ref:
            del _INDEXES[key]

    _INDEXES[key] = (weakref.ref(buffer, drop), index, _extent(buffer))
    return index


def forget(buffer: torch.Tensor, new_count: torch.Tensor) -> None:
    """A buffer was truncated to ``new_count`` (A,): drop what covers forgotten points.

    The indexes of this very buffer forget, per agent, what lies beyond the new count; any other index over
    overlapping memory (a view of some of its agents, or its base) is dropped whole.
    """
    if not _INDEXES or buffer.device.type != "cpu":
        return
    place = _place(buffer)
    start, stop = _extent(buffer)
    for key, (_, index, (other_start, other_stop)) in list(_INDEXES.items()):
        if key[1:] == place:
            index.forget(new_count.detach().numpy())
        elif other_start < stop and start < other_stop:
            index.forget(None)
