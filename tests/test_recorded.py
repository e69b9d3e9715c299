"""The recorded quantities, declared once on StepRecord: the phase-1 record and the tables are built from them."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from torchtool import metrics, protocol, recorded
from torchtool.agent import StepRecord
from torchtool.config import Config
from torchtool.protocol import Phase1Record, ProtocolRun
from torchtool.recorded import FORWARD, Stored
from torchtool.rng import derive_seeds


def test_the_phase1_record_has_one_column_per_logged_quantity():
    logged = recorded.logged(StepRecord)
    assert set(logged) < {f.name for f in dataclasses.fields(StepRecord)}
    assert "tool_outcome" not in logged and "forward_progress" not in logged  # per step only
    for forward, size in ((False, 0), (True, 4)):
        record = Phase1Record.empty(3, 7, torch.float32, "cpu", forward)
        assert list(record.columns) == list(logged)
        for name, declared in logged.items():
            column = getattr(record, name)
            trailing = tuple(size if s == FORWARD else s for s in declared.shape)
            assert column.shape == (3, 7, *trailing), name
            expected = {Stored.CODE: torch.int8, Stored.FLAG: torch.bool, Stored.REAL: torch.float32}
            assert column.dtype == expected[declared.stored], name
    assert Phase1Record.empty(1, 2, torch.float64, "cpu").motor.isnan().all()
    with pytest.raises(AttributeError, match="Phase1Record has no column 'nothing'"):
        Phase1Record.empty(1, 2, torch.float64, "cpu").nothing  # noqa: B018


def test_an_undeclared_record_field_fails_loudly():
    @dataclasses.dataclass(frozen=True)
    class _Record:
        space: torch.Tensor = recorded.recorded(Stored.CODE)
        extra: torch.Tensor = dataclasses.field(default=None)

    with pytest.raises(TypeError, match=r"_Record\.extra: not declared"):
        recorded.declared(_Record)


def test_table_columns_must_name_each_component_of_a_1d_quantity():
    assert recorded.Recorded(Stored.REAL, (3,), columns=("a", "b", "c")).columns == ("a", "b", "c")
    for shape in ((2,), (3, 2), ()):
        with pytest.raises(ValueError, match=r"recorded: 3 table columns \('a', 'b', 'c'\) for a quantity of"):
            recorded.Recorded(Stored.REAL, shape, columns=("a", "b", "c"))


def test_steps_are_written_into_the_record_as_declared(monkeypatch):
    config = Config.for_profile("paper", phase1_iterations=12, experience=(12,))
    run = ProtocolRun.start(config, derive_seeds(3, 2), ["GC", "MI"])
    captured = {}
    original = protocol.step

    def spy(*args, **kwargs):
        captured["last"] = original(*args, **kwargs)
        return captured["last"]

    monkeypatch.setattr(protocol, "step", spy)
    run.run_phase1()
    last = captured["last"]
    for name, column in run.record.columns.items():
        expected = getattr(last, name).to(column.dtype)
        torch.testing.assert_close(column[:, 11], expected, rtol=0, atol=0, equal_nan=True, msg=name)
    assert run.record.iterations == 12
    labels = metrics.RunLabels.of("paper", run.state)
    table = metrics.interests_table(run.result(), labels, every=1)
    declared = recorded.declared(StepRecord)
    for name in ("space_interest", "model_interest"):
        for component, column in enumerate(declared[name].columns):
            values = getattr(run.record, name)[:, :, component].double().flatten().numpy()
            assert (table[column].to_numpy() == values).all(), column
