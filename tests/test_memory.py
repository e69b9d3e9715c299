"""Preallocated per-agent buffers: append in place, capacity, truncation; the agent's snapshot and restore."""

from __future__ import annotations

import pytest
import torch

from torchtool import _memory_kernel, memory
from torchtool.config import Config
from torchtool.memory import ContextMemory, SampleMemory
from torchtool.models.neighbours import SENTINEL
from torchtool.protocol import bootstrap_, init_agents, phase1_
from torchtool.rng import derive_seeds
from torchtool.state_part import layout


def test_append_writes_in_place_per_agent():
    memory = SampleMemory.empty(3, 4, torch.float64, "cpu")
    buffer = memory.hand
    sensory = torch.arange(3 * 17, dtype=torch.float64).reshape(3, 17)
    slot = memory.append_(torch.ones(3, 9), sensory, torch.tensor([True, False, True]))
    assert memory.hand is buffer  # in place
    assert memory.count.tolist() == [1, 0, 1] and slot.tolist() == [0, 0, 0]
    torch.testing.assert_close(memory.hand[0, :, 0], sensory[0, 2:8])
    assert float(memory.hand[1, 0, 0]) == SENTINEL
    memory.append_(torch.ones(3, 9), sensory + 1, torch.tensor([True, True, False]))
    assert memory.count.tolist() == [2, 1, 1]
    assert memory.hand_bootstrapped.tolist() == [True, False, False]  # agent 0 saw two different outcomes


def test_models_bootstrap_on_the_first_outcome_that_differs_from_the_one_before():
    """A model's flag turns on when a stored outcome differs exactly from the agent's previous one, and stays on."""
    memory = SampleMemory.empty(4, 8, torch.float32, "cpu")
    same = torch.zeros(4, 17)
    new_hand, new_stick = same.clone(), same.clone()
    new_hand[:, 2] = 0.5  # an S_Hand coordinate
    new_stick[:, 8] = 0.5  # an S_Stick coordinate
    everyone = torch.ones(4, dtype=torch.bool)
    memory.append_(torch.zeros(4, 9), same, everyone)
    memory.append_(torch.zeros(4, 9), same, everyone)  # a repeat: no model bootstraps
    assert not bool(memory.hand_bootstrapped.any()) and not bool(memory.stick_bootstrapped.any())
    sensory = torch.stack([new_hand[0], new_stick[1], same[2], new_hand[3]])
    memory.append_(torch.zeros(4, 9), sensory, torch.tensor([True, True, True, False]))  # agent 3 does not store
    assert memory.hand_bootstrapped.tolist() == [True, False, False, False]
    assert memory.stick_bootstrapped.tolist() == [False, True, False, False]
    memory.append_(torch.zeros(4, 9), sensory, everyone)  # agents 0-2 repeat; agent 3 differs from its last
    assert memory.hand_bootstrapped.tolist() == [True, False, False, True]
    assert memory.stick_bootstrapped.tolist() == [False, True, False, False]
    memory.append_(torch.zeros(4, 9), new_stick, everyone)  # agent 0's S_Hand changes back: it stays bootstrapped
    assert memory.hand_bootstrapped.tolist() == [True, False, False, True]
    assert memory.stick_bootstrapped.tolist() == [True, True, True, True]


def test_a_full_buffer_is_an_error():
    memory = SampleMemory.empty(1, 1, torch.float32, "cpu")
    memory.append_(torch.zeros(1, 9), torch.zeros(1, 17), torch.tensor([True]))
    with pytest.raises(ValueError, match="memory: a buffer of capacity 1 is full"):
        memory.append_(torch.zeros(1, 9), torch.zeros(1, 17), torch.tensor([True]))


def test_the_head_meeting_the_demonstrated_tail_is_an_error_and_writes_nothing():
    memory = SampleMemory.empty(1, 3, torch.float32, "cpu")
    one, sensory = torch.tensor([True]), torch.ones(1, 17)
    memory.demonstrate_(sensory, one)  # slot 2
    memory.append_(torch.zeros(1, 9), sensory, one)  # slot 0
    memory.append_(torch.zeros(1, 9), sensory, one)  # slot 1: the buffers are now full
    before = [buffer.clone() for buffer in (memory.motor, memory.hand, memory.stick)]
    other = 2 * sensory  # a new outcome: it would bootstrap models 1 and 2 if the rejected write counted
    with pytest.raises(ValueError, match="memory: a buffer of capacity 3 is full"):
        memory.append_(torch.zeros(1, 9), other, one)
    with pytest.raises(ValueError, match="memory: a buffer of capacity 3 is full"):
        memory.demonstrate_(other, one)
    assert memory.count.tolist() == [2] and memory.demonstrated.tolist() == [1]
    assert not bool(memory.hand_bootstrapped.any()) and not bool(memory.stick_bootstrapped.any())
    assert all(torch.equal(a, b) for a, b in zip(before, (memory.motor, memory.hand, memory.stick), strict=True))


def _written_one_by_one(buffers, values, slot, mask):
    """The plain per-agent reference of ``memory.write_``: copies of ``buffers`` with each masked agent's item set."""
    out = [buffer.clone() for buffer in buffers]
    for buffer, value in zip(out, values, strict=True):
        for a in range(buffer.shape[0]):
            if mask[a]:
                buffer[a, ..., int(slot[a])] = value[a].to(buffer.dtype)
    return out


@pytest.mark.parametrize("seed", range(12))
def test_the_loop_and_the_indexed_stores_write_what_a_per_agent_loop_writes(seed):
    """Both ways of writing items (the numba loop on the CPU, torch's indexed stores elsewhere) give the same bits."""
    gen = torch.Generator().manual_seed(seed)
    agents, capacity = int(torch.randint(1, 9, (1,), generator=gen)), int(torch.randint(1, 6, (1,), generator=gen))
    buffers = [
        torch.randn(agents, 3, capacity, generator=gen, dtype=torch.float32),  # gets float64 values: a cast
        torch.randn(agents, capacity, generator=gen, dtype=torch.float64),
        torch.randint(-1, 50, (agents, capacity), generator=gen),
    ]
    values = [
        torch.randn(agents, 5, generator=gen, dtype=torch.float64)[:, 1:4],  # strided, as a slice of an outcome is
        torch.randn(agents, generator=gen, dtype=torch.float64),
        torch.randint(0, 50, (agents,), generator=gen),
    ]
    slot = torch.randint(0, capacity, (agents,), generator=gen)
    mask = torch.rand(agents, generator=gen) < 0.6
    expected = _written_one_by_one(buffers, values, slot, mask)
    for write in (_memory_kernel.write_, memory._indexed_write_):
        written = [buffer.clone() for buffer in buffers]
        assert write(written, values, slot, mask, capacity)
        for got, want in zip(written, expected, strict=True):
            assert got.dtype == want.dtype and torch.equal(got, want)


@pytest.mark.parametrize("write", [_memory_kernel.write_, memory._indexed_write_], ids=["loop", "indexed"])
def test_a_write_outside_the_buffers_writes_nothing(write):
    buffers = [torch.zeros(3, 2, 4), torch.zeros(3, 4)]
    values = [torch.ones(3, 2), torch.ones(3)]
    for slot in ([0, 4, 1], [0, -1, 1]):  # agent 1 outside, the others inside
        assert not write(buffers, values, torch.tensor(slot), torch.ones(3, dtype=torch.bool), 4)
        assert not any(bool(buffer.any()) for buffer in buffers)
    assert write(buffers, values, torch.tensor([0, 4, 1]), torch.tensor([True, False, True]), 4)  # 1 not masked
    assert float(buffers[0].sum()) == 4.0 and float(buffers[1].sum()) == 2.0


def test_a_write_is_bounded_by_the_smallest_buffer():
    buffers = [torch.zeros(2, 2, 4), torch.zeros(2, 3)]
    with pytest.raises(ValueError, match="memory: a buffer of capacity 3 is full"):
        memory.write_(buffers, [torch.ones(2, 2), torch.ones(2)], torch.tensor([3, 0]), torch.ones(2, dtype=torch.bool))
    assert not any(bool(buffer.any()) for buffer in buffers)


def test_append_to_a_full_buffer_is_an_error_and_leaves_the_count():
    buffer, count = torch.zeros(2, 1), torch.tensor([1, 0])
    with pytest.raises(ValueError, match="memory: a buffer of capacity 1 is full"):
        memory.append_((buffer,), (torch.ones(2),), count, torch.tensor([True, True]))
    assert count.tolist() == [1, 0] and not bool(buffer.any())


def test_context_memory_keeps_good_contexts():
    memory = ContextMemory.empty(1, 5, torch.float64, "cpu")
    for moved in (False, True, False, True):
        outcome = torch.tensor([[0.1, 0.2, 0.3, 0.0, 0.5 if moved else 0.0]], dtype=torch.float64)
        memory.append_(
            outcome,
            torch.tensor([-0.1], dtype=torch.float64),
            memory.count.clone(),
            torch.tensor([moved]),
            torch.tensor([True]),
        )
    assert int(memory.count[0]) == 4 and int(memory.good_count[0]) == 2
    assert memory.good_sample[0, :2].tolist() == [1, 3]
    memory.truncate_to_({"count": torch.tensor([2]), "good_count": torch.tensor([1])})
    assert int(memory.count[0]) == 2 and int(memory.good_count[0]) == 1
    assert float(memory.context[0, 0, 2]) == SENTINEL and int(memory.good_sample[0, 1]) == -1


def test_snapshot_and_restore_roll_the_agent_back():
    config = Config.for_profile("paper", phase1_iterations=120, experience=())
    state = init_agents(config, derive_seeds(0, 5), ["GC", "MC", "GI", "MI", "RANDOM"])
    bootstrap_(state, config)
    phase1_(state, config, stop=60)
    snapshot = state.snapshot()
    counts = state.samples.count.clone()
    interest = state.model_interest().clone()
    hand = state.samples.hand.clone()
    phase1_(state, config, start=60, stop=120)
    assert not torch.equal(state.samples.count, counts)
    state.restore_(snapshot)
    assert torch.equal(state.samples.count, counts)
    torch.testing.assert_close(state.model_interest(), interest)
    assert torch.equal(state.samples.hand, hand)  # later items forgotten: back to the fill value
    # Running on after the restore reproduces the same continuation.
    again = init_agents(config, derive_seeds(0, 5), ["GC", "MC", "GI", "MI", "RANDOM"])
    bootstrap_(again, config)
    phase1_(again, config, stop=120)
    phase1_(state, config, start=60, stop=120)
    assert torch.equal(state.samples.motor, again.samples.motor)
    torch.testing.assert_close(state.model_interest(), again.model_interest())


def test_clear_forgets_everything():
    config = Config.for_profile("icdl2016", phase1_iterations=30, experience=())
    state = init_agents(config, derive_seeds(1, 2), ["MI", "GC"])
    bootstrap_(state, config)
    phase1_(state, config)
    state.clear_()
    fresh = init_agents(config, derive_seeds(1, 2), ["MI", "GC"])
    for ours, theirs in (
        (state.samples, fresh.samples),
        (state.hand_toy, fresh.hand_toy),
        (state.stick_toy_interest, fresh.stick_toy_interest),
    ):
        for name in ours.__dataclass_fields__:
            assert torch.equal(getattr(ours, name), getattr(theirs, name)), name


def test_a_full_context_memory_refuses_a_sample_changing_nothing():
    memory = ContextMemory.empty(2, 1, torch.float64, "cpu")
    outcome = torch.tensor([[0.1, 0.2, 0.3, 0.0, 0.5], [0.4, 0.5, 0.6, 0.0, 0.0]], dtype=torch.float64)
    competence, moved, both = torch.full((2,), -0.1, dtype=torch.float64), torch.tensor([True, False]), torch.ones(2)
    memory.append_(outcome, competence, torch.zeros(2, dtype=torch.int64), moved, both.bool())
    before = {name: getattr(memory, name).clone() for name, _ in layout(ContextMemory)}
    with pytest.raises(ValueError, match="memory: a buffer of capacity 1 is full"):
        memory.append_(outcome + 1, competence, torch.ones(2, dtype=torch.int64), moved, torch.tensor([False, True]))
    for name, value in before.items():  # the flags and the last outcome too, not only the buffers
        assert torch.equal(getattr(memory, name), value), name


@pytest.mark.parametrize("device_loop", [True, False], ids=["kernel", "torch"])
def test_a_value_slot_or_mask_of_the_wrong_shape_is_refused_before_anything_is_written(device_loop):
    buffer = torch.zeros(3, 6, 4, requires_grad=not device_loop)  # autograd takes the torch path
    slot, mask = torch.zeros(3, dtype=torch.int64), torch.ones(3, dtype=torch.bool)
    with torch.no_grad():
        for value, s, m, message in (
            (torch.ones(3, 5), slot, mask, r"value 0 must be \(3, 6\) for a buffer \(3, 6, 4\), got \(3, 5\)"),
            (torch.ones(2, 6), slot, mask, r"value 0 must be \(3, 6\)"),
            (torch.ones(3, 6), slot, mask[:2], r"slot and mask must be \(3,\), one per agent, got \(3,\) and \(2,\)"),
            (torch.ones(3, 6), slot[:1], mask, r"slot and mask must be \(3,\)"),
        ):
            with pytest.raises(ValueError, match="memory: " + message):
                memory.write_((buffer,), (value,), s, m)
    assert not bool(buffer.any())
