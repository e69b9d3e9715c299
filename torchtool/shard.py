"""One shard of a sweep: one batched protocol run over a group of agents of one configuration, written atomically.

A shard's outputs live in ``<root>/shards/<key>/``: ``phase1.parquet``, ``phase2.parquet``, ``attempts.parquet``,
``interests.parquet`` (the tables of :mod:`torchtool.metrics`, with the cell's columns and the agents numbered as in
the whole cell) and, written last, ``complete.json``, which lists every file with its size and SHA-256 and records
the task. The folder is filled under a temporary name (``.<key>.partial-<id>``) and renamed into place, so a shard
killed part-way leaves only a partial folder, which is never taken as complete (:func:`is_complete`) and is cleared
by the next run of the sweep.

:func:`run_shard` is what a worker executes: a plain function of a picklable :class:`ShardTask`, importable by
Dask workers and process pools alike.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import torch

from torchtool import metrics, worker
from torchtool.config import Config, from_dict, parse_condition, to_dict
from torchtool.files import make_folder, replace_folder, sha256
from torchtool.protocol import ProtocolRun
from torchtool.sweep_plan import Shard, SweepSpec

TABLES = ("phase1", "phase2", "attempts", "interests")
"""The tables every shard writes (``<name>.parquet``) and a sweep merges."""
MARKER = "complete.json"
PARTIAL = ".partial-"


@dataclass(frozen=True)
class ShardTask:
    """Everything a worker needs to run one shard, as plain values.

    Attributes:
        key: the shard's stable name (its folder).
        profile: the cell's base profile (the tables' ``profile`` column).
        columns: (name, value) pairs added to every row: the cell index, its name and the swept fields' values.
        config: the cell's configuration as JSON (:func:`~torchtool.config.to_dict`).
        condition: the condition of the shard's agents.
        first_agent: the position of the shard's first agent in its condition (agents ``first_agent ..``).
        agent_offset: the number of the shard's first agent in the cell (conditions one after another).
        seeds: the agents' seeds.
        interests_every: phase-1 interests kept every this many iterations.
        threads: torch and numba threads in the worker; 0 leaves the worker's default.
    """

    key: str
    profile: str
    columns: tuple[tuple[str, object], ...]
    config: str
    condition: str
    first_agent: int
    agent_offset: int
    seeds: tuple[int, ...]
    interests_every: int = 100
    threads: int = 0

    @staticmethod
    def of(shard: Shard, spec: SweepSpec, threads: int = 0) -> ShardTask:
        """The task of one of the sweep's planned shards."""
        return ShardTask(
            key=shard.key,
            profile=shard.cell.profile.value,
            columns=tuple(shard.cell.columns(spec.swept).items()),
            config=json.dumps(to_dict(shard.cell.config), sort_keys=True),
            condition=shard.condition.value,
            first_agent=shard.start,
            agent_offset=spec.conditions.index(shard.condition) * spec.agents + shard.start,
            seeds=tuple(int(s) for s in shard.seeds),
            interests_every=spec.interests_every,
            threads=threads,
        )

    def describe(self) -> str:
        """One line naming the shard's configuration and seeds (for error reports)."""
        cell = dict(self.columns)
        seeds = f"{self.seeds[0]} .. {self.seeds[-1]}" if len(self.seeds) > 2 else ", ".join(map(str, self.seeds))
        return (
            f"shard {self.key}: cell {cell.get('cell')} ({cell.get('variant')}), condition {self.condition}, agents "
            f"{self.first_agent}..{self.first_agent + len(self.seeds) - 1}, seeds {seeds}"
        )


def folder(root: Path, key: str) -> Path:
    """The folder of a complete shard."""
    return Path(root) / "shards" / key


def is_complete(root: Path, key: str) -> bool:
    """Whether the shard's outputs are all there and intact (sizes and SHA-256 as its marker records)."""
    where = folder(root, key)
    try:
        marker = json.loads((where / MARKER).read_text())
        files = marker["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    if not isinstance(files, dict) or sorted(files) != sorted(f"{name}.parquet" for name in TABLES):
        return False
    for name, entry in files.items():
        path = where / name
        try:
            if path.stat().st_size != entry["bytes"] or sha256(path) != entry["sha256"]:
                return False
        except (OSError, KeyError, TypeError):  # a damaged marker's entry: not complete
            return False
    return True


def partial_folders(root: Path, key: str | None = None) -> list[Path]:
    """The partial folders left by shards that did not finish (of one shard, or of all)."""
    shards = Path(root) / "shards"
    pattern = f".{key}{PARTIAL}*" if key is not None else f".*{PARTIAL}*"
    return sorted(shards.glob(pattern)) if shards.is_dir() else []


def tables(run: ProtocolRun, task: ShardTask, config: Config) -> dict[str, pd.DataFrame]:
    """The tables of a finished protocol run, with the cell's columns first and agents numbered within the cell.

    Used by shards and by a whole cell run in one process alike (a task with ``first_agent`` = ``agent_offset`` = 0).
    """
    result = run.result()
    labels = metrics.RunLabels.of(task.profile, run.state)
    frames = {
        "phase1": metrics.phase1_table(result, labels, config),
        "phase2": metrics.phase2_table(result, labels, config),
        "attempts": metrics.attempts_table(result, labels, config),
        "interests": metrics.interests_table(
            result, labels, every=task.interests_every, first_position=task.first_agent
        ),
    }
    for name, frame in frames.items():
        frame["agent"] = frame["agent"] + task.agent_offset
        cell = pd.DataFrame({column: [value] * len(frame) for column, value in task.columns}, index=frame.index)
        frames[name] = pd.concat([cell, frame], axis=1)
    return frames


def run_shard(task: ShardTask, root: str | os.PathLike) -> dict:
    """Run one shard unless it is complete; returns what happened (``skipped`` or ``ran``, seconds, host).

    Raises whatever the run raises (its partial folder removed): the caller reports it with
    :meth:`ShardTask.describe`. A killed worker leaves its partial folder, naming its process (``worker.pid``).
    """
    root = Path(root)
    if is_complete(root, task.key):
        return {"key": task.key, "status": "skipped"}
    if task.threads > 0:
        worker.use_threads(task.threads)
    start = time.perf_counter()
    partial = Path(root) / "shards" / f".{task.key}{PARTIAL}{uuid.uuid4().hex[:8]}"
    make_folder(partial.parent)
    partial.mkdir()
    (partial / "worker.pid").write_text(f"{os.getpid()}\n")  # which process is running it (tests kill it)
    try:
        return _run_into(task, root, partial, start)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise


def _run_into(task: ShardTask, root: Path, partial: Path, start: float) -> dict:
    """:func:`run_shard`'s run, its tables and marker written into ``partial``, then renamed into place."""
    config = from_dict(json.loads(task.config))
    seeds = torch.tensor(task.seeds, dtype=torch.int64)
    run = ProtocolRun.start(config, seeds, [parse_condition(task.condition)] * len(task.seeds))
    run.run_phase1()
    run.run_phase2()
    files = {}
    frames = tables(run, task, config)
    for name, frame in frames.items():
        path = partial / f"{name}.parquet"
        frame.to_parquet(path, index=False)
        files[path.name] = {"bytes": path.stat().st_size, "sha256": sha256(path)}
    seconds = time.perf_counter() - start
    marker = {
        "key": task.key,
        "files": files,
        "task": {
            "condition": task.condition,
            "columns": dict(task.columns),
            "first_agent": task.first_agent,
            "seeds": list(task.seeds),
        },
        "seconds": round(seconds, 2),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "run": uuid.uuid4().hex,
    }
    (partial / "worker.pid").unlink()
    (partial / MARKER).write_text(json.dumps(marker, indent=1) + "\n")
    target = folder(root, task.key)
    if target.exists():
        if is_complete(root, task.key):  # another worker finished it meanwhile (a retried task): keep theirs
            shutil.rmtree(partial, ignore_errors=True)
            return {"key": task.key, "status": "skipped"}
        shutil.rmtree(target)  # an incomplete leftover
    try:
        replace_folder(partial, target)
    except OSError:
        if not is_complete(root, task.key):
            raise
        shutil.rmtree(partial, ignore_errors=True)  # another run of the same task renamed its folder first
        return {"key": task.key, "status": "skipped"}
    return {"key": task.key, "status": "ran", "seconds": round(seconds, 2), "host": marker["host"]}
