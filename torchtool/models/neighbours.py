"""Exact, batched nearest-neighbour queries with a defined tie rule (spec §2.2).

Points are stored feature-major, ``(A, D, N)``: each agent's buffer of N slots, of which the first ``count[a]`` are
filled. Unfilled slots hold :data:`SENTINEL`, so that their distance to any query is astronomically large and no
masking pass is needed; queries on an empty buffer are recognised from the count.

Distances are exact squared Euclidean distances accumulated one coordinate at a time (the order of the sum is fixed:
coordinate 0 first), so identical points have identical distances and exact ties are detected as such.

Tie rule (:class:`~torchtool.config.TieRule`), for a query that must choose ``need`` of ``t`` points tied at the
boundary distance:

* ``LOWEST_INDEX``: the ``need`` oldest of the tied points.
* ``RANDOM``: with the agent's draw u in [0, 1), offset ``r = floor(u t)``; the tied points whose rank among the tied
  (0-based, in index order) satisfies ``(rank - r) mod t < need``. For ``need = 1`` this is the r-th tied point: each
  is equally likely.
"""

from __future__ import annotations

import torch

from torchtool.config import TieRule

SENTINEL = 1.0e15
"""Coordinate value of an unfilled slot. Squared distances to it (~1e30 per coordinate) stay finite in float32."""


def squared_distances(points: torch.Tensor, query: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """Squared distances ``(A, n)`` from each agent's query ``(A, D)`` to its points ``(A, D, n)``.

    ``scale`` multiplies the result (e.g. 2 for the 5-D distance between two S_Block goals (c, 0, -c), which is
    sqrt(2) times the distance between their contexts).
    """
    delta = points[:, 0, :] - query[:, 0:1]
    total = delta * delta
    for d in range(1, points.shape[1]):
        torch.sub(points[:, d, :], query[:, d : d + 1], out=delta)
        total.addcmul_(delta, delta)
    if scale != 1.0:
        total.mul_(scale)
    return total


def _uniform_rank(draw: torch.Tensor, num: torch.Tensor) -> torch.Tensor:
    """floor(draw * num), clamped into [0, num - 1], as int64 (draw is float64 in [0, 1))."""
    return torch.minimum((draw * num.to(torch.float64)).long(), (num - 1).clamp(min=0))


def pick_one(mask: torch.Tensor, tie_rule: TieRule, draw: torch.Tensor) -> torch.Tensor:
    """One True position per row of ``mask`` (A, n) by the tie rule; -1 where a row has none.

    Args:
        mask: (A, n) bool, the candidates.
        tie_rule: the rule.
        draw: (A,) float64 uniform draws in [0, 1), used by ``RANDOM``.
    """
    if mask.shape[1] == 0:
        return torch.full(mask.shape[:1], -1, dtype=torch.int64, device=mask.device)
    num = mask.sum(dim=1)
    if tie_rule is TieRule.LOWEST_INDEX:
        first = mask.to(torch.uint8).argmax(dim=1)
    else:
        wanted = _uniform_rank(draw, num)  # (A,)
        rank = torch.cumsum(mask, dim=1) - 1  # (A, n) rank among the candidates
        first = (mask & (rank == wanted[:, None])).to(torch.uint8).argmax(dim=1)
    return torch.where(num > 0, first, -1)


def nearest(
    sq_dist: torch.Tensor, count: torch.Tensor, tie_rule: TieRule, draw: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The nearest filled point per agent.

    Args:
        sq_dist: (A, n) squared distances, from :func:`squared_distances` over the first n slots.
        count: (A,) filled slots per agent.
        tie_rule: the rule for exactly tied nearest points.
        draw: (A,) float64 uniform draws for the ``RANDOM`` rule.

    Returns:
        ``(index, sq_min)``: (A,) int64 slot of the nearest point (-1 for an empty buffer) and its squared distance
        (+inf for an empty buffer).
    """
    num_agents = sq_dist.shape[0]
    if sq_dist.shape[1] == 0:
        index = torch.full((num_agents,), -1, dtype=torch.int64, device=sq_dist.device)
        return index, torch.full((num_agents,), float("inf"), dtype=sq_dist.dtype, device=sq_dist.device)
    sq_min, index = sq_dist.min(dim=1)  # the first minimal index: the lowest-index rule
    if tie_rule is TieRule.RANDOM:
        tied = sq_dist == sq_min[:, None]
        num_tied = tied.sum(dim=1)
        rows = torch.nonzero(num_tied > 1).flatten()
        if rows.numel() > 0:
            index[rows] = pick_one(tied[rows], tie_rule, draw[rows])
    empty = count == 0
    index = torch.where(empty, -1, index)
    sq_min = torch.where(empty, float("inf"), sq_min)
    return index, sq_min


def within(
    sq_dist: torch.Tensor,
    radius: float,
    *,
    strict: bool,
    cap: int | None,
    tie_rule: TieRule,
    draw: torch.Tensor,
) -> torch.Tensor:
    """The points within ``radius`` of the query, at most ``cap`` of them (the nearest), as a mask (A, n).

    Args:
        sq_dist: (A, n) squared distances (unfilled slots are far away by construction).
        radius: the radius; ``strict`` says whether a point at exactly that distance is excluded.
        cap: keep at most this many, the nearest; points tied at the boundary distance are chosen by the tie rule.
        tie_rule: the rule.
        draw: (A,) float64 uniform draws for the ``RANDOM`` rule.
    """
    limit = radius * radius
    inside = sq_dist < limit if strict else sq_dist <= limit
    if cap is None or inside.shape[1] <= cap:
        return inside
    num_inside = inside.sum(dim=1)
    rows = torch.nonzero(num_inside > cap).flatten()
    if rows.numel() == 0:
        return inside
    candidates = torch.where(inside[rows], sq_dist[rows], float("inf"))  # (R, n)
    boundary = candidates.kthvalue(cap, dim=1).values  # (R,) distance of the cap-th nearest
    closer = candidates < boundary[:, None]
    tied = candidates == boundary[:, None]
    need = cap - closer.sum(dim=1)  # (R,) >= 1
    num_tied = tied.sum(dim=1)
    rank = torch.cumsum(tied, dim=1) - 1
    if tie_rule is TieRule.LOWEST_INDEX:
        chosen = tied & (rank < need[:, None])
    else:
        offset = _uniform_rank(draw[rows], num_tied)
        chosen = tied & (torch.remainder(rank - offset[:, None], num_tied[:, None]) < need[:, None])
    inside[rows] = closer | chosen
    return inside


def gather_points(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """The points at per-agent slots: (A, D, N) and (A,) -> (A, D). A slot of -1 gives slot 0's (ignored) value."""
    slot = index.clamp(min=0)
    return points[torch.arange(points.shape[0], device=points.device), :, slot]
