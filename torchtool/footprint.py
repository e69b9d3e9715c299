"""The memory a run allocates, known before it allocates: a run the machine cannot hold is refused.

An agent keeps every movement it makes (its memories hold ``protocol.capacity`` movements, model.md §3) and a
protocol run's phase-1 record keeps every iteration (``Phase1Record``). Both are allocated whole when the run starts,
and both grow linearly: in the agents, and in the capacity or the iterations. So their size is measured on one agent
at two lengths and extrapolated, which stays true as the state's layout changes. The searches' indexes (k-d trees
and grids, ``buffer_index``) are allocated for a buffer's whole capacity at its first indexed search: they are
counted from the buffers the state declares searched (:meth:`AgentState.indexed_buffers`), each index's size taken
from an empty one of one agent. A run whose size exceeds the machine's memory would fail at its first allocation
with the allocator's message (or, under overcommit, be killed later); :func:`check_fits` says instead what was asked
for and what the machine has, and :func:`check_side_by_side` the same for runs in processes side by side
(reproduce_paper's profiles).

What is checked is a lower bound of the peak: phase 2's records come on top of it (a checkpoint's write adds at most
``tensor_file.SLAB_BYTES``: it copies no buffer whole), and so do the libraries' own memory (torch, numba: about
0.5 GB) and other programs on the machine.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence

import torch

from torchtool.agent import AgentState
from torchtool.config import Config

GIB = 1024**3


class TooLarge(MemoryError):
    """A run whose up-front allocation exceeds the machine's memory (:func:`check_fits`)."""


def _linear(nbytes: Callable[[int], int]) -> tuple[int, int]:
    """(fixed, per unit) bytes of a size that grows linearly with a length: ``nbytes`` measured at lengths 1 and 2."""
    one, two = nbytes(1), nbytes(2)
    return 2 * one - two, two - one


def _total(tensors: Iterable[torch.Tensor]) -> int:
    return sum(t.numel() * t.element_size() for t in tensors)


def state_bytes(config: Config, num_agents: int, dtype: torch.dtype = torch.float32) -> int:
    """Bytes of ``num_agents`` agents' state with memories of ``config.protocol.capacity`` movements."""
    one = torch.zeros(1, dtype=torch.int64, device="cpu")  # measured on the CPU, whatever the default device

    def agent(capacity: int) -> int:
        state = AgentState.empty(one, one, capacity, dtype, "cpu", config.agent.forward)
        return _total(state.every_tensor().values())

    fixed, per_movement = _linear(agent)
    return num_agents * (fixed + per_movement * config.protocol.capacity)


def index_bytes(config: Config, num_agents: int, dtype: torch.dtype = torch.float32) -> int:
    """Bytes of the search indexes that ``num_agents`` agents' searches keep beside their memories, at the most.

    Each buffer that :meth:`AgentState.indexed_buffers` names gets, once its searches use them, k-d trees or grids
    for its whole capacity (``buffer_index``); each holds a copy of the buffer's points and more. The buffers' sizes
    grow linearly with the capacity (measured at capacities 1 and 2, as :func:`state_bytes`), the indexes' not
    quite (a k-d tree's nodes double at some capacities): each is sized at the run's capacity, allocating nothing.
    """
    one = torch.zeros(1, dtype=torch.int64, device="cpu")

    def buffers(capacity: int) -> dict[str, tuple[torch.Tensor, tuple]]:
        state = AgentState.empty(one, one, capacity, dtype, "cpu", config.agent.forward)
        return state.indexed_buffers(config.agent)

    small, larger = buffers(1), buffers(2)
    capacity = config.protocol.capacity
    per_agent = 0
    for path, (buffer, kinds) in small.items():
        grows = larger[path][0].shape[-1] - buffer.shape[-1]
        slots = buffer.shape[-1] + grows * (capacity - 1)  # the buffer's last axis at the run's capacity
        per_agent += sum(kind.bytes_per_agent(buffer.shape[1], slots, dtype) for kind in kinds)
    return num_agents * per_agent


def record_bytes(config: Config, num_agents: int, dtype: torch.dtype = torch.float32) -> int:
    """Bytes of the phase-1 record of ``num_agents`` agents over ``config.protocol.phase1_iterations`` iterations."""
    from torchtool.protocol import Phase1Record  # here, as the protocol checks its runs with this module

    forward = config.agent.forward.enabled

    def record(iterations: int) -> int:
        return _total(Phase1Record.empty(1, iterations, dtype, "cpu", forward).columns.values())

    fixed, per_iteration = _linear(record)
    return num_agents * (fixed + per_iteration * config.protocol.phase1_iterations)


def machine_bytes(device: torch.device | str = "cpu") -> int | None:
    """The memory of the machine (CPU) or of the CUDA device; None where it cannot be read."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_properties(device).total_memory
    if device.type != "cpu":
        return None
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # not POSIX, or the names are unknown
        return None


def check_fits(
    config: Config,
    num_agents: int,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
    *,
    record: bool = True,
    available: int | None = None,
) -> int:
    """Refuse a run whose agents' state, search indexes (and, with ``record``, phase-1 record) exceed the memory.

    Args:
        config: the run's configuration (its capacity and phase-1 iterations; its forward models, if enabled).
        num_agents: A.
        dtype: the state's floating dtype.
        device: where the run allocates.
        record: also count the phase-1 record (a :class:`~torchtool.protocol.ProtocolRun` keeps one).
        available: bytes to compare with (default: :func:`machine_bytes` of ``device``; no check where unknown).

    Returns:
        The bytes the run allocates up front: a lower bound of its peak (checkpoints and phase 2 add to it).

    Raises:
        TooLarge: naming the agents, the capacity and the iterations asked for, what they need and what there is.
    """
    on_cpu = torch.device(device).type == "cpu"  # the indexes are the CPU searches' (a GPU's searches scan)
    needed = state_bytes(config, num_agents, dtype) + (index_bytes(config, num_agents, dtype) if on_cpu else 0)
    needed += record_bytes(config, num_agents, dtype) if record else 0
    available = machine_bytes(device) if available is None else available
    if available is not None and needed > available:
        protocol = config.protocol
        recorded = f" and a phase-1 record of {protocol.phase1_iterations:,} iterations" if record else ""
        raise TooLarge(
            f"memory: {num_agents:,} agents with memories of {protocol.capacity:,} movements{recorded} need "
            f"{needed / GIB:,.1f} GiB{' (their search indexes included)' if on_cpu else ''}, and "
            f"{torch.device(device).type} memory is {available / GIB:,.1f} GiB; lower the agents, phase1_iterations "
            "(the largest experience level), or attempts"
        )
    return needed


def check_side_by_side(
    needs: Sequence[int], processes: int, device: torch.device | str = "cpu", *, available: int | None = None
) -> int:
    """Refuse runs that, ``processes`` of them at a time side by side, exceed the memory together.

    Args:
        needs: the bytes of each run (:func:`check_fits`, which checks each alone).
        processes: how many run at once (the largest ``processes`` of ``needs`` are added up).
        device: where they allocate.
        available: bytes to compare with (default: :func:`machine_bytes` of ``device``; no check where unknown).

    Returns:
        The bytes the runs side by side allocate up front at most.

    Raises:
        TooLarge: naming the processes, what they need together and what there is.
    """
    together = sum(sorted(needs, reverse=True)[: max(1, processes)])
    available = machine_bytes(device) if available is None else available
    if available is not None and together > available:
        raise TooLarge(
            f"memory: {processes} runs side by side need {together / GIB:,.1f} GiB together, and "
            f"{torch.device(device).type} memory is {available / GIB:,.1f} GiB; run fewer at once (--jobs) or lower "
            "the agents"
        )
    return together
