"""Files written so that nothing is lost: atomic writes (a temporary sibling, then a rename) and content digests.

Every file and folder the project writes goes through here. A write goes to a temporary sibling in the same folder
(so that the rename stays on one file system) and is renamed over the target only when complete: a reader sees the
old file or the new one, never a half-written one, and an interrupted write leaves the old file as it was (and no
temporary behind, unless the process itself is killed: then the next run that holds the folder removes it,
:func:`remove_leftovers`). Temporary names hold the process id and a random part, so no two writes share one.

Writes are also durable: a file's or a folder's contents are flushed to the disk (``fsync``) before its rename, and
the rename itself after it (the parent folder's entry). So a machine that loses power or crashes leaves, as a killed
process does, the old version or the new one, never a renamed file whose contents never reached the disk (which a
resumed run would find damaged, and a finished one would find empty).

A run that writes into an output folder holds a :class:`FolderLock` on it, so that a second run started on the same
folder stops at once instead of writing into it too (two runs in one folder remove each other's temporaries).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import uuid
import warnings
from collections.abc import Callable
from pathlib import Path

import pandas as pd

try:
    import fcntl
except ImportError:  # not a POSIX system (Windows): FolderLock cannot lock
    fcntl = None


def atomic_path(path: Path, suffix: str = "") -> Path:
    """A temporary sibling of ``path`` to write into before :func:`os.replace`, its folder created.

    ``suffix`` is appended for writers that choose the format by the file's extension (``".png"``) or add one
    (``".npz"``).
    """
    path = Path(path)
    make_folder(path.parent)
    return path.with_name(f".{path.name}.tmp-{_unique()}{suffix}")


def make_folder(folder: str | os.PathLike) -> None:
    """Create ``folder`` and its missing parents, each new folder's entry flushed to the disk in its own parent."""
    missing, folder = [], Path(folder)
    while not folder.is_dir() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    for new in reversed(missing):
        new.mkdir(exist_ok=True)
        sync(new.parent)


def _unique() -> str:
    """The process id and a random part: no two writes share a temporary, even in two threads of one process."""
    return f"{os.getpid()}-{uuid.uuid4().hex[:8]}"


LEFTOVER = re.compile(r"\..+\.(tmp|old)-\d+(-[0-9a-f]{8})?(\.[A-Za-z0-9]+)?")
"""The names of this module's temporaries (:func:`atomic_path`, :func:`replace_folder`'s old folder), with or without
the random part that older versions did not add."""


def remove_leftovers(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporaries that killed processes left anywhere under ``folder``; returns what was removed.

    Only for a folder that this process holds (a :class:`FolderLock`): another writer's temporaries would go too.
    """
    removed = []
    for root, folders, names in os.walk(folder):
        for name in [*names, *folders]:
            if LEFTOVER.fullmatch(name):
                path = Path(root) / name
                shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
                removed.append(path)
        folders[:] = [name for name in folders if not LEFTOVER.fullmatch(name)]
    return removed


def write_atomic(path: str | os.PathLike, write: Callable[[Path], object], suffix: str = "") -> Path:
    """Write a file atomically: ``write(temporary)`` writes it, then it is renamed to ``path``; returns ``path``.

    If ``write`` raises, the temporary is removed and ``path`` is left as it was.
    """
    path = Path(path)
    temporary = atomic_path(path, suffix)
    try:
        write(temporary)
        sync(temporary)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    sync(path.parent)
    return path


def sync(path: str | os.PathLike) -> None:
    """Flush a file's contents, or a folder's entries, to the disk (``fsync``).

    A folder that cannot be opened for it (Windows) is left to the system.
    """
    try:
        descriptor = os.open(path, os.O_RDONLY)
    except (IsADirectoryError, PermissionError):
        if Path(path).is_dir():
            return
        raise
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def sync_tree(folder: str | os.PathLike) -> None:
    """:func:`sync` every file and folder under ``folder``, then ``folder`` itself."""
    for root, folders, names in os.walk(folder, topdown=False):
        for name in (*names, *folders):
            sync(Path(root) / name)
    sync(folder)


def write_parquet(frame: pd.DataFrame, path: Path) -> None:
    """Write a table atomically."""
    write_atomic(path, lambda temporary: frame.to_parquet(temporary, index=False))


def write_csv(frame: pd.DataFrame, path: Path) -> None:
    """Write a table as CSV atomically."""
    write_atomic(path, lambda temporary: frame.to_csv(temporary, index=False))


def write_text(text: str, path: Path) -> None:
    """Write a text file atomically."""
    write_atomic(path, lambda temporary: temporary.write_text(text, encoding="utf-8"))


def write_json(data: object, path: Path) -> None:
    """Write JSON atomically."""
    write_text(json.dumps(data, indent=1, default=str) + "\n", path)


def temporary_folder(target: str | os.PathLike) -> Path:
    """A fresh, empty temporary sibling folder of ``target`` to fill before :func:`replace_folder`."""
    target = Path(target)
    temporary = atomic_path(target)
    if temporary.exists():
        shutil.rmtree(temporary)
    temporary.mkdir()
    return temporary


def replace_folder(temporary: str | os.PathLike, target: str | os.PathLike) -> None:
    """Put the complete folder ``temporary`` in place of ``target`` (which may exist).

    An existing target is first renamed aside and removed only once the new folder is in place, so that at every
    moment one complete folder (the old or the new) exists, apart from the instant between the two renames. The new
    folder's contents reach the disk before it is renamed, and the rename before the old folder is removed.
    """
    temporary, target = Path(temporary), Path(target)
    sync_tree(temporary)
    if not target.exists():
        os.replace(temporary, target)
        sync(target.parent)
        return
    old = target.with_name(f".{target.name}.old-{_unique()}")
    os.replace(target, old)
    os.replace(temporary, target)
    sync(target.parent)
    shutil.rmtree(old)


def sha256(path: Path) -> str:
    """The SHA-256 of a file's contents, as hex."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 22), b""):
            digest.update(chunk)
    return digest.hexdigest()


class FolderInUse(RuntimeError):
    """The folder's :class:`FolderLock` is held by another run (or by another lock in this process)."""


class FolderLock:
    """An exclusive lock on a folder, held while one run writes into it; a second holder fails at once.

    The lock is the operating system's advisory ``flock`` on the folder itself, so no lock file appears among the
    outputs, and it ends when its holder releases it or when the holding process ends, even killed: a dead run never
    leaves a stale lock behind. It is not re-entrant: a second lock on the same folder fails in the same process too.
    A child process started by ``fork`` would share the lock until it ends; the project starts its workers by
    ``spawn``, which passes no descriptor on.
    Where the file system has no such locks (some network file systems; Windows), the run goes on unlocked, with a
    warning.

    Use as a context manager (``with FolderLock(out):``), or :meth:`acquire` and :meth:`release`.
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self._held = False
        self._descriptor: int | None = None  # None while not held, and where the file system cannot lock

    @property
    def held(self) -> bool:
        """Whether this lock is held (acquired and not yet released)."""
        return self._held

    def acquire(self) -> None:
        """Create the folder if missing and lock it.

        Raises:
            FolderInUse: another lock on the folder is held.
        """
        if self._held:
            raise RuntimeError(f"{self.folder}: this FolderLock is held already")
        make_folder(self.folder)
        if fcntl is None:
            warnings.warn(
                f"{self.folder}: no folder locks on this system; nothing stops a second run here", stacklevel=2
            )
            self._held = True
            return
        descriptor = os.open(self.folder, os.O_RDONLY)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(descriptor)
            raise FolderInUse(
                f"{self.folder} is in use: another run is writing into it; wait for it to end, or choose another folder"
            ) from None
        except OSError as error:  # the file system cannot lock (ENOLCK, EOPNOTSUPP, ...)
            os.close(descriptor)
            warnings.warn(f"{self.folder}: cannot lock ({error}); nothing stops a second run here", stacklevel=2)
            self._held = True
            return
        self._descriptor, self._held = descriptor, True

    def release(self) -> None:
        """Unlock the folder (closing the descriptor releases the lock); nothing if not held."""
        descriptor, self._descriptor, self._held = self._descriptor, None, False
        if descriptor is not None:
            os.close(descriptor)

    def __enter__(self) -> FolderLock:
        self.acquire()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.release()
