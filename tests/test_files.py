"""Atomic writes: a complete write replaces the target; an interrupted one leaves the old file and no temporary.
Folder locks: one holder at a time, released however the holder ends."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from torchtool import files


class Interrupted(Exception):
    pass


def _siblings(path):
    return sorted(p.name for p in path.parent.iterdir())


def test_write_atomic_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "deep" / "out.txt"
    assert files.write_atomic(path, lambda temporary: temporary.write_text("new")) == path
    assert path.read_text() == "new" and _siblings(path) == ["out.txt"]


def test_an_interrupted_write_leaves_the_old_file_intact(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")

    def half_written(temporary):
        temporary.write_text("ne")  # part of the new contents, then the process is interrupted
        raise Interrupted

    with pytest.raises(Interrupted):
        files.write_atomic(path, half_written)
    assert path.read_text() == "old" and _siblings(path) == ["out.txt"]
    with pytest.raises(Interrupted):
        files.write_atomic(tmp_path / "absent.txt", half_written)
    assert _siblings(path) == ["out.txt"]  # no new file, no temporary


def test_the_suffix_is_kept_for_writers_that_read_it(tmp_path):
    seen = []
    files.write_atomic(
        tmp_path / "f.png", lambda temporary: (seen.append(temporary), temporary.write_bytes(b"x")), ".png"
    )
    assert seen[0].suffix == ".png" and seen[0].name.startswith(".f.png.tmp-")


def test_table_and_text_writers(tmp_path):
    frame = pd.DataFrame({"a": [1, 2], "b": ["x", "y"]})
    files.write_csv(frame, tmp_path / "t.csv")
    files.write_parquet(frame, tmp_path / "t.parquet")
    files.write_json({"k": [1, 2]}, tmp_path / "t.json")
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "t.csv"), frame)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "t.parquet"), frame)
    assert (tmp_path / "t.json").read_text() == '{\n "k": [\n  1,\n  2\n ]\n}\n'
    assert sorted(os.listdir(tmp_path)) == ["t.csv", "t.json", "t.parquet"]


def test_replace_folder_puts_the_new_folder_in_place_of_the_old(tmp_path):
    target = tmp_path / "run"
    first = files.temporary_folder(target)
    (first / "a.txt").write_text("1")
    files.replace_folder(first, target)
    assert (target / "a.txt").read_text() == "1"
    second = files.temporary_folder(target)
    assert second.exists() and list(second.iterdir()) == []
    (second / "b.txt").write_text("2")
    files.replace_folder(second, target)
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # neither the temporary nor the old copy is left


def test_temporary_folder_is_fresh_even_after_a_killed_write(tmp_path):
    target = tmp_path / "run"
    leftover = files.temporary_folder(target)
    (leftover / "stale.txt").write_text("from a killed process")
    assert list(files.temporary_folder(target).iterdir()) == []


def _record_syncs_and_renames(monkeypatch) -> list[tuple]:
    """Record, in order, what reaches the disk (the paths given to fsync) and the renames."""
    events: list[tuple] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(descriptor):
        events.append(("sync", os.readlink(f"/proc/self/fd/{descriptor}")))
        real_fsync(descriptor)

    def replace(source, destination):
        events.append(("rename", str(source), str(destination)))
        real_replace(source, destination)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    return events


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="the synced paths are read from /proc")
def test_a_file_reaches_the_disk_before_its_rename_and_the_rename_after(tmp_path, monkeypatch):
    events = _record_syncs_and_renames(monkeypatch)
    target = tmp_path / "table.csv"
    files.write_text("a,b\n", target)
    temporary = events[0][1]  # a fresh name per write
    assert Path(temporary).name.startswith(f".table.csv.tmp-{os.getpid()}-")
    assert events == [("sync", temporary), ("rename", temporary, str(target)), ("sync", str(tmp_path))]


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="the synced paths are read from /proc")
def test_the_folders_a_write_creates_reach_the_disk_in_their_parents(tmp_path, monkeypatch):
    events = _record_syncs_and_renames(monkeypatch)
    files.write_text("x\n", tmp_path / "a" / "b" / "c.txt")
    synced = [event[1] for event in events if event[0] == "sync"]
    assert synced[:2] == [str(tmp_path), str(tmp_path / "a")]  # each new folder's entry, before the file's
    assert (tmp_path / "a" / "b" / "c.txt").read_text() == "x\n"


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="the synced paths are read from /proc")
def test_the_folders_a_lock_creates_reach_the_disk_in_their_parents(tmp_path, monkeypatch):
    """A run's --out (made by its lock) and the folders it fills later must survive a crash as its files do."""
    events = _record_syncs_and_renames(monkeypatch)
    with files.FolderLock(tmp_path / "out" / "run"):
        synced = [event[1] for event in events if event[0] == "sync"]
    assert synced[:2] == [str(tmp_path), str(tmp_path / "out")]


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="the synced paths are read from /proc")
def test_a_folder_reaches_the_disk_before_its_rename_and_the_rename_before_the_old_one_goes(tmp_path, monkeypatch):
    target = tmp_path / "ckpt"
    target.mkdir()
    (target / "old.txt").write_text("old")
    temporary = files.temporary_folder(target)
    (temporary / "sub").mkdir()
    for path in (temporary / "meta.json", temporary / "sub" / "tensors"):
        path.write_text("new")
    events = _record_syncs_and_renames(monkeypatch)
    files.replace_folder(temporary, target)
    synced_first = {event[1] for event in events[:4]}
    assert synced_first == {str(temporary / "meta.json"), str(temporary / "sub" / "tensors"), str(temporary / "sub"),
                            str(temporary)} and all(event[0] == "sync" for event in events[:4])  # fmt: skip
    assert events[3] == ("sync", str(temporary))  # the folder after everything in it
    aside = events[4][2]
    assert Path(aside).name.startswith(f".ckpt.old-{os.getpid()}-")
    assert events[4:] == [("rename", str(target), aside), ("rename", str(temporary), str(target)),
                          ("sync", str(tmp_path))]  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"] and (target / "sub" / "tensors").exists()


def test_no_two_writes_share_a_temporary_and_a_killed_writers_leftovers_are_removed(tmp_path):
    target = tmp_path / "t.txt"
    assert files.atomic_path(target) != files.atomic_path(target)  # two threads of one process included
    leftovers = [
        tmp_path / ".t.txt.tmp-123",  # a killed write, before the random part
        tmp_path / ".t.txt.tmp-123-0a1b2c3d.png",
        tmp_path / "checkpoints" / "paper" / ".ckpt-0000030-00.tmp-77-deadbeef",  # a killed checkpoint's folder
        tmp_path / "shards" / ".key.old-99-0a1b2c3d",
    ]
    kept = [tmp_path / ".hidden", tmp_path / "t.tmp-1", tmp_path / "notes.txt.tmp-12", tmp_path / "t.txt"]
    for path in leftovers[:2] + kept:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x")
    for path in leftovers[2:]:
        (path / "inner").mkdir(parents=True)
    assert sorted(files.remove_leftovers(tmp_path)) == sorted(leftovers)
    assert all(path.exists() for path in kept) and not any(path.exists() for path in leftovers)
    files.write_text("é ü\n", target)  # UTF-8, whatever the locale
    assert target.read_bytes() == "é ü\n".encode()


def test_sha256(tmp_path):
    path = tmp_path / "x"
    path.write_bytes(b"abc")
    assert files.sha256(path) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


HOLD = """
import fcntl, os, sys
descriptor = os.open(sys.argv[1], os.O_RDONLY)
fcntl.flock(descriptor, fcntl.LOCK_EX)
print("held", flush=True)
sys.stdin.read()
"""
"""A process that holds a folder's lock as FolderLock takes it, until its stdin closes (or it is killed)."""


def test_a_folder_lock_has_one_holder_and_is_released_however_the_block_ends(tmp_path):
    folder = tmp_path / "new" / "out"
    with files.FolderLock(folder):
        assert folder.is_dir() and list(folder.iterdir()) == []  # created; no lock file among the outputs
        with pytest.raises(files.FolderInUse, match="is in use: another run is writing into it"):
            files.FolderLock(folder).acquire()  # not re-entrant: a second lock in the same process fails too
        files.FolderLock(tmp_path).acquire()  # another folder (here the parent) is not locked
    with pytest.raises(Interrupted), files.FolderLock(folder):
        raise Interrupted
    lock = files.FolderLock(folder)
    lock.acquire()
    with pytest.raises(RuntimeError, match="held already"):
        lock.acquire()
    lock.release()
    lock.release()  # releasing twice is harmless
    with files.FolderLock(folder):
        pass


@pytest.mark.skipif(sys.platform == "win32", reason="no folder locks on Windows")
def test_a_folder_locked_by_another_process_is_refused_until_that_process_ends(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline() == "held\n"
        with pytest.raises(files.FolderInUse):
            files.FolderLock(tmp_path).acquire()
        holder.send_signal(signal.SIGKILL)  # killed, not released: the lock ends with the process
        holder.wait(timeout=30)
    finally:
        holder.kill()
        holder.wait()
    with files.FolderLock(tmp_path):
        pass


def test_a_file_system_without_locks_warns_and_goes_on(tmp_path, monkeypatch):
    def refuse(descriptor, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(files.fcntl, "flock", refuse)
    folder = tmp_path / "out"
    with pytest.warns(UserWarning, match="cannot lock .*nothing stops a second run here"):
        with files.FolderLock(folder) as lock:
            assert folder.is_dir() and lock.held  # held as far as the run knows: a sweep inside it may use it
        assert not lock.held
    monkeypatch.setattr(files, "fcntl", None)  # a system without flock at all
    with pytest.warns(UserWarning, match="no folder locks on this system"), files.FolderLock(folder) as lock:
        assert lock.held
