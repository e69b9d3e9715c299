"""Shared plumbing of the experiment scripts: argument parsing, output folders, atomic writes, manifests."""

from __future__ import annotations

import argparse
import platform
import shutil
import subprocess
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

import torchtool
from torchtool.config import PAPER_CONDITIONS, Condition, parse_condition
from torchtool.files import atomic_path, write_csv, write_json, write_parquet, write_text  # noqa: F401 (re-exported)

ROOT = Path(__file__).resolve().parents[1]


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (what is wrong and what is allowed), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def positive_int(text: str) -> int:
    """An argparse type: a positive integer."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """An argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {value}")
    return value


def condition(text: str) -> Condition:
    """An argparse type: the name of one of the paper's conditions (GC, MC, GI, MI, RANDOM)."""
    allowed = ", ".join(c.value for c in PAPER_CONDITIONS)
    try:
        parsed = parse_condition(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"unknown condition {text!r}; allowed: {allowed}") from None
    if parsed not in PAPER_CONDITIONS:
        raise argparse.ArgumentTypeError(
            f"condition {parsed.value} needs forward models (experiments/compare_lp.py); allowed here: {allowed}"
        )
    return parsed


def prepare_output(parser: Parser, out: Path, *, overwrite: bool, resume: bool, outputs: Sequence[str]) -> None:
    """Create the output folder; refuse an existing non-empty one unless ``overwrite`` (clears the known outputs)
    or ``resume``."""
    if overwrite and resume:
        parser.error("--overwrite and --resume exclude each other: choose one")
    if out.exists() and not out.is_dir():
        parser.error(f"--out: {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if overwrite:
            for name in outputs:
                target = out / name
                if target.is_dir():
                    shutil.rmtree(target)
                elif target.exists():
                    target.unlink()
        elif not resume:
            parser.error(
                f"--out: {out} exists and is not empty; pass --overwrite to replace it or --resume to continue"
            )
    out.mkdir(parents=True, exist_ok=True)


def versions() -> dict[str, str]:
    """Versions of Python and of the packages the results depend on."""
    found = {"python": platform.python_version(), "torchtool": torchtool.__version__}
    for name in ("torch", "numpy", "numba", "pandas", "pyarrow", "matplotlib", "safetensors"):
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = "not installed"
    return found


def git_commit() -> str | None:
    """The checkout's commit, with ``+dirty`` if it has uncommitted changes; None outside git."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
        status = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit.stdout.strip() + ("+dirty" if status.stdout.strip() else "")
