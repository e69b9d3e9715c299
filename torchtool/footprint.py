"""The memory a run allocates up front, known before it allocates: a run the machine cannot hold is refused.

An agent keeps every movement it makes (its memories hold ``protocol.capacity`` movements, model.md §3) and a
protocol run's phase-1 record keeps every iteration (``Phase1Record``). Both are allocated whole when the run starts,
and both grow linearly: in the agents, and in the capacity or the iterations. So their size is measured on one agent
at two lengths and extrapolated, which stays true as the state's layout changes. A run whose size exceeds the
machine's memory would fail at its first allocation with the allocator's message (or, under overcommit, be killed
later); :func:`check_fits` says instead what was asked for and what the machine has, and
:func:`check_side_by_side` the same for runs in processes side by side (reproduce_paper's profiles).

What is checked is allocated up front, a lower bound of the peak: phase 2's records come on top of it (a checkpoint's
write adds at most ``tensor_file.SLAB_BYTES``: it copies no buffer whole), and other programs on the machine are not
counted.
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
    """Refuse a run whose agents' state (and, with ``record``, phase-1 record) exceeds the memory available.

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
    needed = state_bytes(config, num_agents, dtype) + (record_bytes(config, num_agents, dtype) if record else 0)
    available = machine_bytes(device) if available is None else available
    if available is not None and needed > available:
        protocol = config.protocol
        recorded = f" and a phase-1 record of {protocol.phase1_iterations:,} iterations" if record else ""
        raise TooLarge(
            f"memory: {num_agents:,} agents with memories of {protocol.capacity:,} movements{recorded} need "
            f"{needed / GIB:,.1f} GiB, and {torch.device(device).type} memory is {available / GIB:,.1f} GiB; lower "
            "the agents, phase1_iterations (the largest experience level), or attempts"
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
