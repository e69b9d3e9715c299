"""Preallocated per-agent experience buffers with fill counts, written in place (model.md §2.2, §2.4).

Every buffer has a leading agent dimension and a fixed capacity N (from the protocol's length). Vector-valued
buffers are feature-major, ``(A, D, N)`` (each coordinate's values contiguous, which is what the searches stream
through); scalar ones are ``(A, N)``.
Unfilled slots hold a fill value: :data:`~torchtool.models.neighbours.SENTINEL` for coordinates (so they are never
near anything), -1 for indices. Functions that write end in ``_``. Each memory declares which of its fields are
buffers, which count them and which are small state (:mod:`torchtool.state_part`); rolling back, selecting agents and
checkpointing follow from that declaration.

Models 1 and 2 receive every movement (model.md §2.10), so they share one :class:`SampleMemory`: model 1 is
(motor -> S_Hand) and model 2 is (S_Hand -> S_Stick) over the same samples. Models 3 and 4 each own a
:class:`ContextMemory` of the movements routed to them; it refers to the shared samples by index for the trajectory
(its "motor" part).

Demonstrations (the modeling setting, docs/model.md "Social scaffolding") are rows of the sample memory without a
motor command: (S_Hand, S_Stick) pairs that model 2 searches and model 4 refers to, which model 1 never sees. They
are kept at the end of the buffers, the k-th at slot N - 1 - k, counted by ``SampleMemory.demonstrated``; every
search of model 1 scans only the filled head ``[0, count)``, so it cannot return one.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchtool import huge_pages, spaces
from torchtool import state_part as role
from torchtool.models.neighbours import SENTINEL, gather_rows
from torchtool.state_part import StatePart, state_part
from torchtool.state_part import truncate_ as truncate_


def allocate(
    num_agents: int, dim: int | None, capacity: int, dtype: torch.dtype, fill: float, device: torch.device | str
) -> torch.Tensor:
    """A buffer (A, dim, N), or (A, N) when ``dim`` is None, filled with ``fill``, on huge pages where it can be."""
    shape = (num_agents, capacity) if dim is None else (num_agents, dim, capacity)
    return huge_pages.full(shape, fill, dtype, device)


def append_(
    buffers: Sequence[torch.Tensor], values: Sequence[torch.Tensor], count: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """Write one item per masked agent at its next free slot, in place, and advance ``count``.

    Args:
        buffers: buffers sharing ``count``, each (A, D, N) or (A, N).
        values: one value per buffer, (A, D) or (A,).
        count: (A,) int64 fill counts; incremented in place where ``mask``.
        mask: (A,) bool, the agents that append.

    Returns:
        (A,) int64 the slot written for each agent (its count before the call; meaningless where not masked).

    Raises:
        ValueError: if a masked agent's buffer is full.
    """
    slot = count.clone()
    write_(buffers, values, slot, mask)
    count.add_(mask.to(count.dtype))
    return slot


def write_(
    buffers: Sequence[torch.Tensor], values: Sequence[torch.Tensor], slot: torch.Tensor, mask: torch.Tensor
) -> None:
    """Write each value (A, D) or (A,) into its buffer (A, D, N) or (A, N) at ``slot`` (A,) for the agents in ``mask``.

    On the CPU one numba loop per buffer does it (:mod:`torchtool._memory_kernel`, the same writes); elsewhere, or
    for tensors tracked by autograd, torch's indexed stores do.

    Raises:
        ValueError: if a masked agent's slot lies outside the buffers, or a value, the slots or the mask are not of
            the buffers' agents and sizes (nothing is written).
    """
    from torchtool import _memory_kernel

    capacity = min(buffer.shape[-1] for buffer in buffers)
    if all(t.device.type == "cpu" and not t.requires_grad for t in (*buffers, *values)):
        written = _memory_kernel.write_(buffers, values, slot, mask, capacity)  # checks the shapes on its arrays
    else:
        shapes = [tuple(t.shape) for t in buffers], [tuple(t.shape) for t in values], tuple(slot.shape)
        problem = _memory_kernel.shape_problem(*shapes, tuple(mask.shape))
        if problem is not None:
            raise ValueError(problem)
        written = _indexed_write_(buffers, values, slot, mask, capacity)
    if not written:
        raise _full_error(capacity)


def _full_error(capacity: int) -> ValueError:
    """The error for a write beyond the buffers' ``capacity`` slots (one wording for every memory)."""
    return ValueError(f"memory: a buffer of capacity {capacity} is full; increase the protocol's capacity")


def _indexed_write_(
    buffers: Sequence[torch.Tensor],
    values: Sequence[torch.Tensor],
    slot: torch.Tensor,
    mask: torch.Tensor,
    capacity: int,
) -> bool:
    """:func:`write_` with torch's indexed stores (any device).

    Returns False, having written nothing, if a masked agent's slot lies outside [0, ``capacity``), the buffers' least
    capacity.
    """
    rows = torch.nonzero(mask).flatten()
    if rows.numel() == 0:
        return True
    positions = slot[rows]
    if int(positions.min()) < 0 or int(positions.max()) >= capacity:
        return False
    for buffer, value in zip(buffers, values, strict=True):
        if buffer.dim() == 3:
            buffer[rows, :, positions] = value[rows].to(buffer.dtype)
        else:
            buffer[rows, positions] = value[rows].to(buffer.dtype)
    return True


def _differs_from_last(buffer: torch.Tensor, count: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
    """(A,) bool: the agents with an item whose ``value`` (A, D) differs exactly from their buffer's (A, D, N) last."""
    return (count > 0) & (value.to(buffer.dtype) != gather_rows(buffer, count - 1)).any(dim=1)


@state_part
class SampleMemory(StatePart):
    """Every executed movement: the data of models 1 and 2 (model.md §2.2–§2.3, §2.10).

    Attributes:
        motor: (A, 9, N) the executed motor commands.
        hand: (A, 6, N) their S_Hand outcomes.
        stick: (A, 6, N) their S_Stick outcomes.
        count: (A,) int64 filled slots.
        hand_bootstrapped: (A,) bool, model 1 has seen two different S_Hand outcomes (model.md §2.3).
        stick_bootstrapped: (A,) bool, model 2 has seen two different S_Stick outcomes.
        demonstrated: (A,) int64 demonstrated rows, at slots N - 1, N - 2, ... (motor left at the fill value).
    """

    motor: torch.Tensor = role.buffer(count="count", fill=SENTINEL, tail="demonstrated")
    hand: torch.Tensor = role.buffer(count="count", fill=SENTINEL, tail="demonstrated")
    stick: torch.Tensor = role.buffer(count="count", fill=SENTINEL, tail="demonstrated")
    count: torch.Tensor = role.count()
    hand_bootstrapped: torch.Tensor = role.small()
    stick_bootstrapped: torch.Tensor = role.small()
    demonstrated: torch.Tensor = role.tail_count()

    @staticmethod
    def empty(num_agents: int, capacity: int, dtype: torch.dtype, device: torch.device | str) -> SampleMemory:
        """An empty memory."""
        return SampleMemory(
            motor=allocate(num_agents, spaces.MOTOR_DIM, capacity, dtype, SENTINEL, device),
            hand=allocate(num_agents, 6, capacity, dtype, SENTINEL, device),
            stick=allocate(num_agents, 6, capacity, dtype, SENTINEL, device),
            count=torch.zeros(num_agents, dtype=torch.int64, device=device),
            hand_bootstrapped=torch.zeros(num_agents, dtype=torch.bool, device=device),
            stick_bootstrapped=torch.zeros(num_agents, dtype=torch.bool, device=device),
            demonstrated=torch.zeros(num_agents, dtype=torch.int64, device=device),
        )

    def append_(self, motor: torch.Tensor, sensory: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Store (motor (A, 9), S_Hand, S_Stick of sensory (A, 17)) for the masked agents; returns their slots.

        A model becomes bootstrapped the first time a new outcome differs exactly from the previous one (model.md §2.3).
        """
        self.check_room(mask)
        hand, stick = spaces.hand(sensory), spaces.stick(sensory)
        self.hand_bootstrapped |= mask & _differs_from_last(self.hand, self.count, hand)
        self.stick_bootstrapped |= mask & _differs_from_last(self.stick, self.count, stick)
        return append_((self.motor, self.hand, self.stick), (motor, hand, stick), self.count, mask)

    def check_room(self, mask: torch.Tensor) -> None:
        """Raise, changing nothing, if a masked agent's next row would reach its demonstrated tail or the end.

        :func:`write_` checks only the end; the tail is this memory's own.
        """
        if bool((mask & (self.count + self.demonstrated >= self.motor.shape[-1])).any()):
            raise _full_error(self.motor.shape[-1])

    def demonstrate_(self, sensory: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Store a demonstrated (S_Hand, S_Stick) of sensory (A, 17) for the masked agents, without a motor command.

        The row goes to slot N - 1 - demonstrated (the end of the buffers, outside model 1's head). Model 2 becomes
        bootstrapped if the demonstrated S_Stick differs from the last stored one (model.md §2.3); model 1's flag is
        unchanged. Returns the (A,) slots (meaningless where not masked).
        """
        hand, stick = spaces.hand(sensory), spaces.stick(sensory)
        self.check_room(mask)
        self.stick_bootstrapped |= mask & _differs_from_last(self.stick, self.count, stick)
        slot = self.motor.shape[-1] - 1 - self.demonstrated
        write_((self.hand, self.stick), (hand, stick), slot, mask)
        self.demonstrated.add_(mask.to(self.demonstrated.dtype))
        return slot

    def demonstration_view(self, buffer: torch.Tensor) -> tuple[torch.Tensor, int]:
        """The demonstrated rows of ``buffer`` (A, D, N) as a buffer (A, D, K) in demonstration order, and N.

        K is the most demonstrations of any agent; slot k of the view is slot N - 1 - k of the buffer.
        """
        most = int(self.demonstrated.max()) if self.demonstrated.numel() else 0
        capacity = buffer.shape[-1]
        return buffer[..., capacity - most :].flip(-1), capacity


@state_part
class ContextMemory(StatePart):
    """The samples of a contextual model, model 3 (hand) or 4 (tool) (model.md §2.4).

    Attributes:
        context: (A, 2, N) the context of each sample.
        competence: (A, N) its point competence comp_pt (the negative, normalised cost).
        sample: (A, N) int64 its slot in the :class:`SampleMemory` (for the trajectory, the model's motor part).
        count: (A,) int64 filled slots.
        good_context: (A, 2, N) the contexts of the samples in which the toy moved ("good contexts").
        good_sample: (A, N) int64 their slots in the :class:`SampleMemory`.
        good_count: (A,) int64.
        last_outcome: (A, 5) the S_Block outcome of the most recent sample (for the bootstrapped test).
        bootstrapped: (A,) bool, two different outcomes have been seen (model.md §2.3–§2.4).
        context_was_new: (A,) bool, the flag of the last inverse call; starts True (model.md §2.4).
    """

    context: torch.Tensor = role.buffer(count="count", fill=SENTINEL)
    competence: torch.Tensor = role.buffer(count="count", fill=0.0)
    sample: torch.Tensor = role.buffer(count="count", fill=-1)
    count: torch.Tensor = role.count()
    good_context: torch.Tensor = role.buffer(count="good_count", fill=SENTINEL)
    good_sample: torch.Tensor = role.buffer(count="good_count", fill=-1)
    good_count: torch.Tensor = role.count()
    last_outcome: torch.Tensor = role.small()
    bootstrapped: torch.Tensor = role.small()
    context_was_new: torch.Tensor = role.small()

    @staticmethod
    def empty(num_agents: int, capacity: int, dtype: torch.dtype, device: torch.device | str) -> ContextMemory:
        """An empty memory."""
        return ContextMemory(
            context=allocate(num_agents, 2, capacity, dtype, SENTINEL, device),
            competence=allocate(num_agents, None, capacity, dtype, 0.0, device),
            sample=allocate(num_agents, None, capacity, torch.int64, -1, device),
            count=torch.zeros(num_agents, dtype=torch.int64, device=device),
            good_context=allocate(num_agents, 2, capacity, dtype, SENTINEL, device),
            good_sample=allocate(num_agents, None, capacity, torch.int64, -1, device),
            good_count=torch.zeros(num_agents, dtype=torch.int64, device=device),
            last_outcome=torch.zeros(num_agents, 5, dtype=dtype, device=device),
            bootstrapped=torch.zeros(num_agents, dtype=torch.bool, device=device),
            context_was_new=torch.ones(num_agents, dtype=torch.bool, device=device),
        )

    def append_(
        self,
        outcome: torch.Tensor,
        competence: torch.Tensor,
        sample: torch.Tensor,
        moved: torch.Tensor,
        mask: torch.Tensor,
    ) -> None:
        """Store a sample for the masked agents.

        Args:
            outcome: (A, 5) the S_Block outcome (context x, y, min distance, dx, dy).
            competence: (A,) its point competence.
            sample: (A,) int64 its slot in the sample memory.
            moved: (A,) bool, the toy moved: the context is also stored as a good context.
            mask: (A,) bool, the agents whose movement is routed to this model.
        """
        if bool((mask & (self.count >= self.context.shape[-1])).any()):  # before anything changes, the flags too
            raise _full_error(self.context.shape[-1])  # (the good contexts are never more than the contexts)
        changed = (self.count > 0) & (outcome.to(self.last_outcome.dtype) != self.last_outcome).any(dim=1)
        self.bootstrapped |= mask & changed
        self.last_outcome.copy_(torch.where(mask[:, None], outcome.to(self.last_outcome.dtype), self.last_outcome))
        context = outcome[:, :2]
        append_((self.context, self.competence, self.sample), (context, competence, sample), self.count, mask)
        append_((self.good_context, self.good_sample), (context, sample), self.good_count, mask & moved)
