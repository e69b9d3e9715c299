"""Checkpoints: exact round trip and continuation, atomic writes, clear errors for bad files."""

from __future__ import annotations

import json

import pytest
import torch

from torchtool import checkpoint
from torchtool.config import Config
from torchtool.protocol import ProtocolRun
from torchtool.rng import derive_seeds

CONFIG = Config.for_profile("paper", phase1_iterations=120, experience=(60, 120), attempts=8)


def _run(until: int) -> ProtocolRun:
    run = ProtocolRun.start(CONFIG, derive_seeds(1, 5), ["GC", "MC", "GI", "MI", "RANDOM"])
    run.run_phase1(until=until)
    return run


def _same(a: ProtocolRun, b: ProtocolRun) -> None:
    assert a.iteration == b.iteration and a.config == b.config
    for name, value in a.state.snapshot().tensors.items():
        assert torch.equal(value, b.state.snapshot().tensors[name]), name
    for part_name, part in a.state.parts().items():
        for name in part.__dataclass_fields__:
            assert torch.equal(getattr(part, name), getattr(b.state.parts()[part_name], name)), f"{part_name}.{name}"
    assert a.record.iterations == b.record.iterations
    for name in ("motor", "sensory", "space", "controller", "model_interest", "p_hand"):
        torch.testing.assert_close(getattr(a.record, name), getattr(b.record, name), rtol=0, atol=0, equal_nan=True)


def test_round_trip_and_exact_continuation(tmp_path):
    run = _run(70)  # past the level-60 snapshot
    path = checkpoint.save(run, tmp_path)
    assert path.name == "ckpt-0000070-00" and checkpoint.latest(tmp_path) == path
    loaded = checkpoint.load(tmp_path, expected=CONFIG)
    _same(run, loaded)
    assert sorted(loaded.snapshots) == [60]
    for r in (run, loaded):
        r.run_phase1()
        r.run_phase2()
    _same(run, loaded)
    for x, y in zip(run.result().phase2, loaded.result().phase2, strict=True):
        assert torch.equal(x.chosen, y.chosen) and torch.equal(x.success, y.success)


def test_checkpoint_after_phase2_levels(tmp_path):
    run = _run(120)
    run.run_level(run.level_order()[0])
    loaded = checkpoint.load(checkpoint.save(run, tmp_path))
    assert sorted(loaded.phase2) == [run.level_order()[0]]
    loaded.run_phase2()
    run.run_phase2()
    for x, y in zip(run.result().phase2, loaded.result().phase2, strict=True):
        assert torch.equal(x.chosen, y.chosen)


def test_keep_only_the_latest(tmp_path):
    run = _run(10)
    for until in (20, 30, 40):
        run.run_phase1(until=until)
        checkpoint.save(run, tmp_path, keep=2)
    assert [p.name for p in checkpoint.list_checkpoints(tmp_path)] == ["ckpt-0000030-00", "ckpt-0000040-00"]


def test_an_interrupted_write_leaves_no_checkpoint(tmp_path, monkeypatch):
    run = _run(10)

    def failing(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint, "save_file", failing)
    with pytest.raises(OSError, match="disk full"):
        checkpoint.save(run, tmp_path)
    assert checkpoint.list_checkpoints(tmp_path) == []
    assert checkpoint.latest(tmp_path) is None


def test_corrupted_truncated_and_foreign_checkpoints_are_refused(tmp_path):
    path = checkpoint.save(_run(10), tmp_path / "a")
    tensors = path / checkpoint.TENSORS
    data = tensors.read_bytes()
    tensors.write_bytes(data[: len(data) // 2])
    with pytest.raises(checkpoint.CheckpointError, match=r"tensors\.safetensors: .*truncated or corrupted"):
        checkpoint.load(path)
    tensors.write_bytes(data[:-8] + b"\x00" * 8)
    with pytest.raises(checkpoint.CheckpointError, match="truncated or corrupted"):
        checkpoint.load(path)
    tensors.write_bytes(data)
    meta = json.loads((path / checkpoint.META).read_text())
    (path / checkpoint.META).write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(checkpoint.CheckpointError, match="format version 99, this torchtool reads 1"):
        checkpoint.load(path)
    (path / checkpoint.META).write_text("{not json")
    with pytest.raises(checkpoint.CheckpointError, match=r"meta\.json: unreadable metadata"):
        checkpoint.load(path)
    (path / checkpoint.META).write_text(json.dumps(meta))
    other = Config.for_profile("icdl2016", phase1_iterations=120, experience=(60, 120), attempts=8)
    with pytest.raises(checkpoint.CheckpointError, match=r"differs from the expected one in \[.*agent\.routing"):
        checkpoint.load(path, expected=other)
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint found"):
        checkpoint.load(tmp_path / "empty")
