"""Comparing the two learning-progress signals of a run: the paper's (Eq. 3-6) and the forward models' (tables).

On a run with forward models on, every phase-1 iteration records both interests of the four models
(``Phase1Record.model_interest`` and ``Phase1Record.forward_interest``). These functions turn them into tables:

* :func:`traces_table` — one row per (agent, traced iteration): both interests of every model and space; every
  iteration for a few agents per condition, every 10th for all.
* :func:`correlations` — per agent, the Pearson correlation over time of the two signals for each model and space.
* :func:`onsets` — per agent, signal and space, the first iteration at which the interest reaches a fraction of its
  maximum: the order in which the hand, the stick and the toy become interesting.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from torchtool import recorded
from torchtool.agent import StepRecord
from torchtool.config import is_integer
from torchtool.interest import space_interest
from torchtool.metrics import RunLabels
from torchtool.protocol import ProtocolResult

MODELS = recorded.declared(StepRecord)["model_interest"].columns
"""The four sensorimotor models, in order (model.md §2.1): the interests table's names for them."""
SPACES = recorded.declared(StepRecord)["space_interest"].columns
"""The three goal spaces; the toy's interest is the sum of models 3 and 4 (model.md §2.6)."""
KINDS = ("goal", "forward")
"""The two signals: ``goal`` the paper's interest models, ``forward`` the forward models' prediction progress."""
QUANTITIES = tuple(f"{kind}_{name}" for kind in KINDS for name in (*MODELS, *SPACES))
"""The columns of a traces table that hold interests."""


def traces_table(
    result: ProtocolResult, labels: RunLabels, signal: str, *, every: int = 10, detailed: int = 2
) -> pd.DataFrame:
    """Both signals' interests of every model and space over phase 1.

    Every iteration for the first ``detailed`` agents of each condition (``detailed`` column True); every
    ``every``-th iteration (and the last) for all agents, the rows of that common grid marked ``on_grid`` (averages
    over agents and the per-agent measures below use only those).

    Args:
        result: a run with forward models on.
        labels: the agents' labels.
        signal: which signal drove behaviour in this run (``goal`` or ``forward``), kept as a column.
        every: the period of the common grid.
        detailed: agents per condition traced at every iteration.

    Raises:
        ValueError: if the run has no forward-model record, or for ``every`` not a positive integer or ``detailed``
            not a non-negative one.
    """
    if not is_integer(every) or every < 1:
        raise ValueError(f"traces_table: every: expected a positive integer, got {every!r}")
    if not is_integer(detailed) or detailed < 0:
        raise ValueError(f"traces_table: detailed: expected a non-negative integer, got {detailed!r}")
    record = result.phase1
    if record.forward_interest.shape[-1] == 0:
        raise ValueError("traces_table: the run has no forward models (agent.forward.enabled is False)")
    total = record.iterations
    conditions = np.asarray(labels.conditions)
    detailed_agents = np.zeros(len(conditions), dtype=bool)
    for name in dict.fromkeys(labels.conditions):
        detailed_agents[np.flatnonzero(conditions == name)[:detailed]] = True
    t = np.arange(1, total + 1)
    on_grid = (t % every == 0) | (t == total)  # (T,)
    keep = on_grid[None, :] | detailed_agents[:, None]  # (A, T)
    agent, step = np.nonzero(keep)
    goal = record.model_interest[:, :total][agent, step].double()  # (rows, 4)
    forward = record.forward_interest[:, :total][agent, step].double()
    columns = {
        "profile": np.full(len(agent), labels.profile),
        "signal": np.full(len(agent), signal),
        "condition": conditions[agent],
        "seed": np.asarray(labels.seeds, dtype=np.int64)[agent],
        "agent": agent,
        "iteration": t[step],
        "detailed": detailed_agents[agent],
        "on_grid": on_grid[step],
    }
    for kind, values in (("goal", goal), ("forward", forward)):
        for index, name in enumerate(MODELS):
            columns[f"{kind}_{name}"] = values[:, index].cpu().numpy()
        for index, name in enumerate(SPACES):
            columns[f"{kind}_{name}"] = space_interest(values)[:, index].cpu().numpy()
    return pd.DataFrame(columns)


AGENT_KEY = ["profile", "signal", "condition", "seed", "agent"]


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation; NaN where either series is constant or too short."""
    if len(x) < 3 or np.std(x) == 0 or np.std(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def correlations(traces: pd.DataFrame) -> pd.DataFrame:
    """Per agent and quantity (each model and space), the correlation over time of the two signals' interests."""
    rows = []
    for key, agent in traces[traces["on_grid"]].groupby(AGENT_KEY, sort=False):
        for name in (*MODELS, *SPACES):
            goal, forward = agent[f"goal_{name}"].to_numpy(), agent[f"forward_{name}"].to_numpy()
            rows.append(
                {**dict(zip(AGENT_KEY, key, strict=True)), "quantity": name, "correlation": _pearson(goal, forward)}
            )
    return pd.DataFrame(rows)


def correlation_summary(per_agent: pd.DataFrame) -> pd.DataFrame:
    """Mean, standard deviation and count of the per-agent correlations per (profile, signal, condition, quantity)."""
    grouped = per_agent.groupby(["profile", "signal", "condition", "quantity"], sort=False)["correlation"]
    return grouped.agg(mean="mean", std="std", agents="count").reset_index()


def onsets(traces: pd.DataFrame, fraction: float = 0.5) -> pd.DataFrame:
    """When each space becomes interesting: per agent, signal kind and space, the first traced iteration.

    The onset is the first iteration where the interest reaches ``fraction`` of its maximum over the run (NaN for
    an interest that stays 0).

    Raises:
        ValueError: for a ``fraction`` outside (0, 1] (above 1 nothing would reach it; at 0 or below, everything).
    """
    if not 0 < fraction <= 1:  # NaN fails too
        raise ValueError(f"onsets: fraction is a share of the maximum in (0, 1], got {fraction}")
    rows = []
    for key, agent in traces[traces["on_grid"]].groupby(AGENT_KEY, sort=False):
        iterations = agent["iteration"].to_numpy()
        for kind in KINDS:
            for space in SPACES:
                values = agent[f"{kind}_{space}"].to_numpy()
                peak = values.max() if len(values) else 0.0
                onset = float(iterations[np.argmax(values >= fraction * peak)]) if peak > 0 else float("nan")
                rows.append({**dict(zip(AGENT_KEY, key, strict=True)), "kind": kind, "space": space, "onset": onset})
    return pd.DataFrame(rows)
