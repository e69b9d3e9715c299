"""The up-front size of a run, against the tensors a real run allocates, and the refusal of a run that cannot fit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from torchtool import footprint, sweep, sweep_plan
from torchtool.config import Config, ContextualProgress, ForwardModelConfig, ProgressSignal
from torchtool.models import buffer_index
from torchtool.models.buffer_index import IndexKind
from torchtool.models.neighbours import use_backend
from torchtool.protocol import ProtocolRun, condition_seeds, init_agents


def _bytes_found(value, seen: set[int] | None = None) -> int:
    """Bytes of every distinct tensor reachable from ``value`` through dataclass fields, dicts and sequences."""
    seen = set() if seen is None else seen
    if isinstance(value, torch.Tensor):
        if id(value) in seen:
            return 0
        seen.add(id(value))
        return value.numel() * value.element_size()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return sum(_bytes_found(getattr(value, f.name), seen) for f in dataclasses.fields(value))
    if isinstance(value, dict):
        return sum(_bytes_found(v, seen) for v in value.values())
    if isinstance(value, list | tuple):
        return sum(_bytes_found(v, seen) for v in value)
    return 0


def _config(iterations: int, forward: bool = False, **overrides) -> Config:
    config = Config.for_profile("paper", phase1_iterations=iterations, experience=(iterations,), **overrides)
    if forward:
        config = dataclasses.replace(config, agent=dataclasses.replace(config.agent, forward=ForwardModelConfig(True)))
    return config


@pytest.mark.parametrize(
    ("iterations", "agents", "forward", "dtype"),
    [(30, 1, False, torch.float32), (120, 5, False, torch.float64), (60, 3, True, torch.float32)],
)
def test_the_sizes_are_those_of_a_started_runs_state_and_record(iterations, agents, forward, dtype):
    config = _config(iterations, forward, attempts=4)
    seeds, labels = condition_seeds(0, ["GC", "MI"], agents)
    run = ProtocolRun.start(config, seeds, labels, dtype=dtype)
    assert footprint.state_bytes(config, len(labels), dtype) == _bytes_found(run.state)
    assert footprint.record_bytes(config, len(labels), dtype) == _bytes_found(run.record)


def _indexes_made(state) -> dict[tuple[str, IndexKind], int]:
    """The indexes that searches made beside the state's tensors, by (dotted path, kind), with their bytes."""
    made = {}
    for path, tensor in state.every_tensor().items():
        for kind in IndexKind:
            if buffer_index.has_index(kind.index_class(), tensor):
                index = buffer_index.index_for(kind.index_class(), tensor)
                made[path, kind] = sum(v.nbytes for v in vars(index).values() if isinstance(v, np.ndarray))
    return made


@pytest.mark.parametrize(
    ("profile", "agent", "dtype"),
    [
        ("paper", {}, torch.float32),
        ("icdl2016", {"forward": ForwardModelConfig(True)}, torch.float64),  # nn-delta searches the samples' motors
        ("icdl2016", {"forward": ForwardModelConfig(True, signal=ProgressSignal.WINDOW)}, torch.float32),
        ("paper", {"contextual_progress": ContextualProgress.SIGNED_EQ3}, torch.float32),  # no identical goals
    ],
)
def test_the_indexes_counted_are_those_a_runs_searches_make(profile, agent, dtype):
    """Every search through its index (``indexed``): each declared buffer gets its indexes, and no other buffer."""
    config = Config.for_profile(profile, phase1_iterations=80, experience=(80,), attempts=2)
    config = dataclasses.replace(config, agent=dataclasses.replace(config.agent, **agent))
    conditions = ["GC", "MC", "GI", "MI", "RANDOM"] + (["GFI", "MFI"] if config.agent.forward.enabled else [])
    seeds, labels = condition_seeds(0, conditions, 1)
    with use_backend("indexed"):
        run = ProtocolRun.start(config, seeds, labels, dtype=dtype)
        run.run_phase1()
        run.run_phase2()
    declared = run.state.indexed_buffers(config.agent)
    made = _indexes_made(run.state)
    assert sorted(made, key=str) == sorted(((path, k) for path, (_, kinds) in declared.items() for k in kinds), key=str)
    assert footprint.index_bytes(config, len(labels), dtype) == sum(made.values())


def test_the_size_grows_linearly_with_the_agents_the_iterations_and_the_attempts():
    def size(iterations: int, agents: int = 10, attempts: int = 200) -> int:
        config = _config(iterations, attempts=attempts)
        return footprint.state_bytes(config, agents) + footprint.record_bytes(config, agents)

    assert size(100, agents=20) == 2 * size(100)
    assert size(1900) - size(1000) == size(1000) - size(100) > 0
    assert size(100, attempts=1200) - size(100, attempts=700) == size(100, attempts=700) - size(100) > 0

    def indexes(iterations: int, agents: int = 10) -> int:
        return footprint.index_bytes(_config(iterations), agents)

    assert indexes(100, agents=20) == 2 * indexes(100)
    assert indexes(1900) > indexes(1000) > indexes(100) > 0  # a k-d tree's nodes double at some capacities
    config = _config(1000)
    together = sum(f(config, 7) for f in (footprint.state_bytes, footprint.index_bytes, footprint.record_bytes))
    assert footprint.check_fits(config, 7) == together
    assert footprint.check_fits(config, 7, device="meta") == together - footprint.index_bytes(config, 7)  # CPU only


def test_a_run_that_cannot_fit_is_refused_with_what_it_needs_and_what_there_is():
    config = _config(1000)
    needed = footprint.check_fits(config, 7)
    assert footprint.check_fits(config, 7, available=needed) == needed
    with pytest.raises(
        footprint.TooLarge,
        match=r"7 agents with memories of 1,\d{3} movements and a phase-1 record",
    ):
        footprint.check_fits(config, 7, available=needed - 1)
    with pytest.raises(MemoryError, match=r"need 0\.0 GiB \(their search indexes included\), and cpu memory is 0\.0"):
        footprint.check_fits(config, 7, record=False, available=1)
    assert footprint.machine_bytes("cpu") > 2**28  # some memory is known here, so the default check is on


def test_starting_an_absurdly_long_run_is_refused_before_anything_is_allocated():
    config = _config(10**11)  # within the draw counters' range (2**38 movements), beyond any memory
    seeds, labels = condition_seeds(0, ["GC"], 2)
    with pytest.raises(footprint.TooLarge, match="phase1_iterations"):
        ProtocolRun.start(config, seeds, labels)
    with pytest.raises(footprint.TooLarge, match=r"movements need .* GiB \(their search indexes included\)"):
        init_agents(config, seeds, labels)


def test_a_sweep_whose_shards_cannot_fit_here_is_refused_before_its_folder_is_made(monkeypatch, tmp_path):
    """Read anywhere (a remote cluster's workers may have more memory), refused where its shards would run here."""
    text = 'profile = "paper"\nagents = 4\nshard_agents = 2\nexperience = [30]\n[vary]\n"protocol.attempts" = [5, 9]\n'
    spec = sweep_plan.parse(text)
    small = footprint.check_fits(sweep_plan.cells(spec)[0].config, 2)
    monkeypatch.setattr(footprint, "machine_bytes", lambda device="cpu": small)  # the 5 attempts' cell fits, 9 not
    assert sweep_plan.parse(text) == spec
    message = r"cell 'protocol.attempts = 9': its shards do not fit \(memory: 2 agents"
    with pytest.raises(sweep_plan.SweepError, match=message):
        sweep.check_fits(spec)
    with pytest.raises(sweep_plan.SweepError, match=message):
        sweep.execute(spec, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_runs_side_by_side_must_fit_together():
    assert footprint.check_side_by_side([5, 3, 2], 2, available=8) == 8  # the two largest
    assert footprint.check_side_by_side([5, 3, 2], 1, available=5) == 5
    with pytest.raises(footprint.TooLarge, match=r"memory: 3 runs side by side need .* GiB together.*--jobs"):
        footprint.check_side_by_side([5, 3, 2], 3, available=9)


def test_reproduce_paper_refuses_profiles_that_fit_alone_but_not_side_by_side(monkeypatch, tmp_path):
    from test_experiments import run_main

    one = footprint.check_fits(Config.for_profile("paper", phase1_iterations=60, experience=(60,)), 5 * 2)
    monkeypatch.setattr(footprint, "machine_bytes", lambda device="cpu": int(1.5 * one))
    common = ("--agents", "2", "--experience", "60", "--out", str(tmp_path / "out"))
    status, _, stderr = run_main("reproduce_paper", *common, "--jobs", "2")
    assert status == 2 and "2 runs side by side need" in stderr and len(stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_a_sweeps_shards_must_fit_side_by_side_on_its_workers(monkeypatch, tmp_path):
    text = 'profile = "paper"\nagents = 4\nshard_agents = 2\nexperience = [30]\nconditions = ["GC"]\n'
    spec = sweep_plan.parse(text)  # two shards of two agents
    one = footprint.check_fits(sweep_plan.cells(spec)[0].config, 2)
    monkeypatch.setattr(footprint, "machine_bytes", lambda device="cpu": int(1.5 * one))  # one fits, not two
    sweep.check_fits(spec, workers=1)
    with pytest.raises(sweep_plan.SweepError, match=r"the shards side by side do not fit \(memory: 2 runs side by"):
        sweep.check_fits(spec, workers=2)
    with pytest.raises(sweep_plan.SweepError, match="side by side"):
        sweep.execute(spec, tmp_path / "out", workers=2, progress=False)
    assert not (tmp_path / "out").exists()
