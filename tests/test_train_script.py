"""experiments/train.py resumed exactly after signals, and experiments/phase2.py from one of its checkpoints."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch
from test_experiments import PHASE2_COLUMNS, ROOT, SCRIPTS, _check_columns, run_main, run_main_ok

from torchtool import checkpoint, files


def _arguments(folder: Path) -> list[str]:
    """train.py's arguments for the runs of this file: 6 agents, 600 iterations, a checkpoint every 50."""
    return [
        "--conditions",
        "MI",
        "GC",
        "--agents",
        "3",
        "--iterations",
        "600",
        "--checkpoint-every",
        "50",
        "--checkpoints",
        str(folder),
        "--run-name",
        "run",
    ]


def _train(folder: Path) -> list[str]:
    """The command that runs train.py as a script (the signals' tests need a process of its own to interrupt)."""
    return [sys.executable, str(SCRIPTS / "train.py"), *_arguments(folder)]


def _final(folder: Path) -> checkpoint.ProtocolRun:
    run = checkpoint.load(folder / "run")
    assert run.iteration == 600
    return run


def _assert_same_run(a, b) -> None:
    for name in ("motor", "sensory", "space", "controller", "model_interest"):
        assert torch.equal(getattr(a.record, name), getattr(b.record, name)), name
    for name, value in a.state.snapshot().tensors.items():
        assert torch.equal(value, b.state.snapshot().tensors[name]), name
    assert torch.equal(a.state.samples.motor, b.state.samples.motor)
    assert torch.equal(a.state.stick_toy_interest.goals, b.state.stick_toy_interest.goals)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """The folder of one uninterrupted training run, with its last checkpoints (every 50 iterations, 3 kept); run in
    this process, which has torch imported and the kernels loaded already."""
    folder = tmp_path_factory.mktemp("plain")
    run_main_ok("train", *_arguments(folder))
    return folder


@pytest.fixture(scope="module")
def uninterrupted(trained) -> checkpoint.ProtocolRun:
    return _final(trained)


@pytest.mark.parametrize(
    "signal_number",
    [
        pytest.param(signal.SIGINT, marks=pytest.mark.slow),
        signal.SIGTERM,
        pytest.param(signal.SIGKILL, marks=pytest.mark.slow),
    ],
    ids=["SIGINT", "SIGTERM", "SIGKILL"],
)  # SIGINT takes SIGTERM's handler; the fast suite resumes after the handled signal, CI after all three
def test_train_resumes_exactly_after_a_signal(tmp_path, uninterrupted, signal_number):
    process = subprocess.Popen(_train(tmp_path), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline:  # wait for a checkpoint beyond the start, then interrupt mid-segment
        found = checkpoint.latest(tmp_path / "run")
        if found is not None and int(found.name.split("-")[1]) >= 100:
            break
        time.sleep(0.05)
    time.sleep(0.3)
    process.send_signal(signal_number)
    out, err = process.communicate(timeout=120)
    if signal_number == signal.SIGKILL:
        assert process.returncode == -signal.SIGKILL
    else:
        assert process.returncode == 128 + signal_number, err
        assert "interrupted at iteration" in out and "Traceback" not in err
        stopped = checkpoint.load(tmp_path / "run")
        assert 100 <= stopped.iteration < 600
    assert "resuming" in run_main_ok("train", *_arguments(tmp_path), "--resume")
    _assert_same_run(_final(tmp_path), uninterrupted)


def test_train_called_in_a_process_leaves_its_signal_handlers_as_they_were(tmp_path):
    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}

    def elsewhere(number, frame):  # a handler of the calling program's own
        raise AssertionError("not to be called")

    signal.signal(signal.SIGTERM, elsewhere)
    try:
        run_main_ok("train", "--agents", "1", "--iterations", "0", "--checkpoints", str(tmp_path), "--run-name", "r")
        assert signal.getsignal(signal.SIGTERM) is elsewhere
        assert signal.getsignal(signal.SIGINT) == handlers[signal.SIGINT]
    finally:
        for number, handler in handlers.items():
            signal.signal(number, handler)


def test_phase2_from_a_checkpoint(tmp_path, trained):
    middle = checkpoint.list_checkpoints(trained / "run")[0]
    assert int(middle.name.split("-")[1]) < 600
    out = tmp_path / "phase2"
    run_main_ok("phase2", "--from", str(middle), "--out", str(out), "--attempts", "10")
    table = pd.read_parquet(out / "phase2.parquet")
    _check_columns(table, PHASE2_COLUMNS)
    assert len(table) == 6 * 3 and set(table["experience"]) == {int(middle.name.split("-")[1])}
    assert (out / "summary.md").exists() and (out / "manifest.json").exists()


def test_train_refuses_a_used_run_folder_unless_told_and_a_held_one_always(tmp_path):
    arguments = ["--agents", "1", "--iterations", "0", "--checkpoints", str(tmp_path), "--run-name", "r"]
    run_main_ok("train", *arguments)
    first = checkpoint.list_checkpoints(tmp_path / "r")
    status, _, stderr = run_main("train", *arguments)
    assert status == 2 and "already holds checkpoints; pass --resume to continue or --overwrite" in stderr, stderr
    (tmp_path / "r" / "stray.txt").write_text("left by hand")
    run_main_ok("train", *arguments, "--overwrite")
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == sorted(p.name for p in first)  # nothing else
    with files.FolderLock(tmp_path / "r"):  # another train.py writing into this run's folder
        for extra in ([], ["--resume"], ["--overwrite"]):
            status, _, stderr = run_main("train", *arguments, *extra)
            assert status == 2 and f"--run-name: {tmp_path / 'r'} is in use: another run" in stderr, stderr
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == sorted(p.name for p in first)  # untouched


def test_phase2_refuses_an_output_folder_that_another_run_holds(tmp_path, trained):
    out = tmp_path / "phase2"
    with files.FolderLock(out):
        status, _, stderr = run_main("phase2", "--from", str(trained / "run"), "--out", str(out))
    assert status == 2 and f"--out: {out} is in use: another run" in stderr, stderr
    assert list(out.iterdir()) == []


def test_train_resume_refuses_other_agents_another_dtype_or_configuration_in_one_line(tmp_path):
    arguments = ["--conditions", "MI", "GC", "--agents", "2", "--checkpoints", str(tmp_path), "--run-name", "r"]
    run_main_ok("train", *arguments, "--iterations", "0")
    refused = {
        ("--agents", "3"): "its agents differ from the expected ones: 4 agents, expected 6",
        ("--seed", "7"): "its agents differ from the expected ones: their seeds differ",
        ("--conditions", "GC", "MI"): "conditions MI x 2, GC x 2, expected GC x 2, MI x 2",
        ("--dtype", "float64"): "dtype float32, expected float64",
        ("--iterations", "5"): "its configuration differs from the expected one in ['protocol.experience'",
    }
    for extra, message in refused.items():
        status, _, stderr = run_main("train", *arguments, "--iterations", "0", "--resume", *extra)
        lines = stderr.strip().splitlines()
        assert status == 2 and len(lines) == 1 and message in lines[0], (extra, stderr)
        assert "pass --overwrite to start afresh" in lines[0]
    assert "resuming" in run_main_ok("train", *arguments, "--iterations", "0", "--resume")


def test_train_names_a_checkpoints_folder_that_cannot_be_one(tmp_path):
    (tmp_path / "a_file").write_text("")
    for given in (tmp_path / "a_file", tmp_path / "a_file" / "below"):
        arguments = ["--agents", "1", "--iterations", "0", "--checkpoints", str(given)]
        status, _, stderr = run_main("train", *arguments)
        expected = f"train.py: error: --checkpoints: cannot use {given} as a folder ({tmp_path / 'a_file'} is a file)"
        assert status == 2 and stderr.strip().splitlines() == [expected]


def test_train_resume_without_a_checkpoint_says_it_starts_the_run(tmp_path):
    arguments = ["--agents", "1", "--iterations", "0", "--checkpoints", str(tmp_path), "--run-name", "new"]
    killed = tmp_path / "new" / ".ckpt-0000000-00.tmp-4242-0a1b2c3d"  # a save killed part-way, in an earlier run
    (killed / "inner").mkdir(parents=True)
    printed = run_main_ok("train", *arguments, "--resume")
    assert f"--resume: no checkpoint in {tmp_path / 'new'} yet: starting the run" in printed
    assert checkpoint.list_checkpoints(tmp_path / "new") and not killed.exists()
