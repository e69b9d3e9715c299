"""Files written so that nothing is lost: atomic writes (a temporary sibling, then a rename) and content digests."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pandas as pd


def atomic_path(path: Path) -> Path:
    """A temporary sibling of ``path`` to write into before :func:`os.replace`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def write_parquet(frame: pd.DataFrame, path: Path) -> None:
    """Write a table atomically."""
    temporary = atomic_path(path)
    frame.to_parquet(temporary, index=False)
    os.replace(temporary, path)


def write_csv(frame: pd.DataFrame, path: Path) -> None:
    """Write a table as CSV atomically."""
    temporary = atomic_path(path)
    frame.to_csv(temporary, index=False)
    os.replace(temporary, path)


def write_text(text: str, path: Path) -> None:
    """Write a text file atomically."""
    temporary = atomic_path(path)
    temporary.write_text(text)
    os.replace(temporary, path)


def write_json(data: object, path: Path) -> None:
    """Write JSON atomically."""
    write_text(json.dumps(data, indent=1, default=str) + "\n", path)


def sha256(path: Path) -> str:
    """The SHA-256 of a file's contents, as hex."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 22), b""):
            digest.update(chunk)
    return digest.hexdigest()
