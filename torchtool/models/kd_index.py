"""Per-agent k-d trees over append-only buffers: exact nearest-neighbour search in sub-linear time (CPU).

A buffer ``(A, D, N)`` of which the first ``count[a]`` slots are filled (``torchtool.memory``) gets, per agent, a
balanced k-d tree over its first ``built[a]`` points, rebuilt when the points appended since (the "tail", scanned
by brute force) outnumber a fraction of it: the tree's size grows geometrically, so the total build cost stays
proportional to N log N, while a query costs a tree descent plus a scan of at most ``built / TAIL_FRACTION`` points.

Exactness. The distances of the candidate points are computed by the brute-force kernels' own routine
(``_scan._chunk_distances``: squared differences summed coordinate 0 first, in the buffer's dtype), so the
nearest point, its distance and the set of exactly tied points are bit-identical to a full scan. A subtree is
skipped only when its lower bound is *strictly* greater than the best distance so far; the bound (the squared
distance to the subtree's bounding box) is computed with the same operations in the same order and dtype, and
correctly rounded arithmetic is monotone, so it never exceeds the computed distance of any point inside the box:
no point at the minimum distance, tied ones included, is ever skipped. The tied points are then ordered by slot
and chosen by the tie rule exactly as the brute force does.

Memory. A late query reads a few dozen nodes and leaves, and the other agents' queries have evicted them from the
caches since, so the descent asks (``_prefetch``) for the boxes of the nearer child's children and grandchildren, or
for its points if it is a leaf, before it goes on: those loads then overlap the work in between. A hint changes no
value.

Validity. The trees are kept beside their buffer and stay valid while it only grows (``buffer_index``): a query
checks ``count >= built`` per agent, and ``buffer_index.forget`` drops what a truncation invalidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import torch

from torchtool.models import buffer_index
from torchtool.models._prefetch import prefetch_range
from torchtool.models._scan import CHUNK, _chunk_distances, _select, _uniform_rank, check_indexes, kernel

LEAF_SIZE = 32
"""Points per leaf (at most), apart from leaves of identical points."""

SPLIT, LEAF, DUPLICATES = 0, 1, 2
"""Node kinds: split in two halves; a leaf; a leaf of identical points (any number, slots sorted)."""

MIN_BUILD = 256
"""An agent's tree is first built when it has this many points (fewer: a brute-force scan is as fast); read at
each search, so tests may lower it."""

TAIL_FRACTION = 4
"""The tree is rebuilt when more than ``built / TAIL_FRACTION`` points were appended since it was built."""


def _depth(capacity: int) -> int:
    """Depth of the tree over ``capacity`` points: halvings until a node holds at most LEAF_SIZE points."""
    depth, size = 0, capacity
    while size > LEAF_SIZE:
        size = (size + 1) // 2
        depth += 1
    return depth


@dataclass
class KdIndex:
    """The k-d trees of one buffer (A, D, N), per agent; arrays written in place by the kernels.

    Attributes:
        built: (A,) int64 the number of points in each agent's tree (0: none).
        order: (A, N) int32 the slots of the tree's points, in tree order.
        points: (A, D, N) the tree's points in tree order (a copy, contiguous per leaf).
        box: (A, nodes, 2, D) each node's bounding box (low corner, high corner).
        kind: (A, nodes) int8 each node's kind (SPLIT, LEAF or DUPLICATES).
    """

    built: np.ndarray
    order: np.ndarray
    points: np.ndarray
    box: np.ndarray
    kind: np.ndarray

    @staticmethod
    def shapes(
        num_agents: int, dim: int, capacity: int, dtype: np.dtype
    ) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """Each array's shape and dtype for a buffer (A, D, N) of ``dtype``: what :meth:`empty` allocates."""
        nodes = 2 ** (_depth(capacity) + 1) - 1
        return {
            "built": ((num_agents,), np.dtype(np.int64)),
            "order": ((num_agents, capacity), np.dtype(np.int32)),
            "points": ((num_agents, dim, capacity), np.dtype(dtype)),
            "box": ((num_agents, nodes, 2, dim), np.dtype(dtype)),
            "kind": ((num_agents, nodes), np.dtype(np.int8)),
        }

    @staticmethod
    def empty(num_agents: int, dim: int, capacity: int, dtype: np.dtype) -> KdIndex:
        """No tree yet for any agent."""
        shapes = KdIndex.shapes(num_agents, dim, capacity, dtype)
        return KdIndex(**{name: np.zeros(shape, kind) for name, (shape, kind) in shapes.items()})

    def forget(self, new_count: np.ndarray | None) -> None:
        """Drop the trees that hold points beyond ``new_count`` (A,) (all of them for None)."""
        buffer_index.forget_built(self.built, new_count)


def has_index(buffer: torch.Tensor) -> bool:
    """Whether a buffer has k-d trees (built for some agents or not)."""
    return buffer_index.has_index(KdIndex, buffer)


def index_for(buffer: torch.Tensor) -> KdIndex:
    """The k-d trees of a CPU buffer (A, D, N), created empty on first use."""
    return buffer_index.index_for(KdIndex, buffer)


@nb.njit(inline="always")
def _box_bound(box, a, node, query, scale, scratch):
    """Squared distance from query to node's box, by the operations and in the dtype of _chunk_distances."""
    for k in range(query.shape[0]):
        q = query[k]
        low = box[a, node, 0, k]
        high = box[a, node, 1, k]
        below = low - q
        above = q - high
        zero = q - q
        gap = (below if below > zero else zero) + (above if above > zero else zero)  # one of them is 0: exact
        if k == 0:
            scratch[0] = gap * gap
        else:
            scratch[0] += gap * gap
    if scale != 1:
        scratch[0] *= scale
    return scratch[0]


@nb.njit
def _build(points, a, num, built, order, tree_points, box, kind):
    """Agent a's tree over its first num points (balanced: each node splits its range in halves).

    A node whose points are all identical becomes a leaf whatever its size (kind DUPLICATES), its slots sorted.
    """
    dim = points.shape[1]
    for i in range(num):
        order[a, i] = i
    stack = np.empty((64, 3), np.int64)
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, 0, num
    top = 1
    while top > 0:
        top -= 1
        node, lo, hi = stack[top, 0], stack[top, 1], stack[top, 2]
        widest = 0
        spread = points[a, 0, 0] * 0 - 1
        identical = hi - lo > 1
        for k in range(dim):
            low = points[a, k, order[a, lo]]
            high = low
            for i in range(lo + 1, hi):
                v = points[a, k, order[a, i]]
                if v < low:
                    low = v
                if v > high:
                    high = v
                if v != v:
                    identical = False
            box[a, node, 0, k] = low
            box[a, node, 1, k] = high
            if not high - low == 0:
                identical = False
            if high - low > spread:
                spread = high - low
                widest = k
        if identical:
            kind[a, node] = DUPLICATES
            order[a, lo:hi].sort()
            continue
        if hi - lo <= LEAF_SIZE:
            kind[a, node] = LEAF
            continue
        kind[a, node] = SPLIT
        mid = (lo + hi) // 2
        _select(points[a, widest], order[a], lo, hi, mid)
        stack[top, 0], stack[top, 1], stack[top, 2] = 2 * node + 2, mid, hi
        stack[top + 1, 0], stack[top + 1, 1], stack[top + 1, 2] = 2 * node + 1, lo, mid
        top += 2
    for k in range(dim):
        for i in range(num):
            tree_points[a, k, i] = points[a, k, order[a, i]]
    built[a] = num


@nb.njit
def _refresh(points, count, a, min_build, built, order, tree_points, box, kind):
    """Rebuild agent a's tree if it is stale (points forgotten) or its tail has grown too long."""
    num = count[a]
    have = built[a]
    if have > num:
        built[a] = 0
        have = 0
    if num >= min_build and (num - have) * TAIL_FRACTION > have:
        _build(points, a, num, built, order, tree_points, box, kind)


@nb.njit
def _tied_slot(order, a, tied, singles, tree_singles, runs, num_runs, rank):
    """The rank-th smallest (0-based) of the tied slots.

    They are ``singles`` in ``tied`` (the first ``tree_singles`` from the tree, the rest from the tail, ascending and
    above every tree slot) and the sorted runs order[a, lo:hi] of ``runs``.
    """
    in_runs = 0
    for r in range(num_runs):
        in_runs += runs[r, 1] - runs[r, 0]
    in_tree = tree_singles + in_runs
    if rank >= in_tree:
        return tied[rank - in_tree + tree_singles]
    if num_runs == 1 and tree_singles == 0:
        return order[a, runs[0, 0] + rank]
    merged = np.empty(in_tree, np.int64)
    merged[:tree_singles] = tied[:tree_singles]
    at = tree_singles
    for r in range(num_runs):
        size = runs[r, 1] - runs[r, 0]
        merged[at : at + size] = order[a, runs[r, 0] : runs[r, 1]]
        at += size
    merged.sort()
    return merged[rank]


@nb.njit(inline="always")
def _prefetch_ahead(box, tree_points, a, node, lo, hi):
    """Ask for what the descent reads after it pops ``node`` (range lo:hi).

    A leaf's points, or the boxes of the node's children and grandchildren, whose bounds it computes next and after
    (``_prefetch`` explains why).
    """
    if hi - lo <= LEAF_SIZE:
        dim, capacity = tree_points.shape[1], tree_points.shape[2]
        for k in range(dim):
            prefetch_range(tree_points, (a * dim + k) * capacity + lo, (a * dim + k) * capacity + hi)
        return
    nodes, dim = box.shape[1], box.shape[3]
    first = 2 * node + 1  # the children, then the grandchildren, each generation consecutive in ``box``
    for last in (2 * node + 2, 4 * node + 6 if (hi - lo) // 2 > LEAF_SIZE else -1):
        if first <= last < nodes:
            prefetch_range(box, (a * nodes + first) * 2 * dim, (a * nodes + last + 1) * 2 * dim)
        first = 2 * first + 1


# One piece on purpose: the descent and the scan share six running scalars (best, tie counts, stack top) that helpers
# would have to hand back as tuples on the innermost search loop.
@nb.njit
def _indexed_nearest_one(points, count, query, a, random, draw, scale, built, order, tree_points, box, kind):
    """(slot, squared distance) of agent a's nearest point, as _kernels._nearest_one returns it."""
    num = count[a]
    buffer = np.empty(max(CHUNK, LEAF_SIZE), points.dtype)
    scratch = np.empty(1, points.dtype)
    tied = np.empty(max(num, 1), np.int64)
    best = np.inf
    singles = np.int64(0)  # tied points listed one by one in ``tied``
    num_runs = np.int64(0)  # tied duplicate leaves, as ranges of ``order``
    have = built[a]
    runs = np.empty((max(have // 2, 1), 2), np.int64)
    if have > 0:
        stack = np.empty(64, np.int64)
        ranges = np.empty((64, 2), np.int64)
        bounds = np.empty(64, points.dtype)
        stack[0] = 0
        ranges[0, 0], ranges[0, 1] = 0, have
        bounds[0] = _box_bound(box, a, 0, query, scale, scratch)
        top = 1
        while top > 0:
            top -= 1
            if bounds[top] > best:
                continue
            node = stack[top]
            lo, hi = ranges[top, 0], ranges[top, 1]
            what = kind[a, node]
            if what == LEAF:
                _chunk_distances(tree_points, a, lo, hi, query, scale, buffer)
                for j in range(hi - lo):
                    d = buffer[j]
                    if d < best:
                        best = d
                        tied[0] = order[a, lo + j]
                        singles = 1
                        num_runs = 0
                    elif d == best:
                        tied[singles] = order[a, lo + j]
                        singles += 1
                continue
            if what == DUPLICATES:
                _chunk_distances(tree_points, a, lo, lo + 1, query, scale, buffer)
                d = buffer[0]
                if d < best:
                    best = d
                    singles = 0
                    num_runs = 0
                if d == best:
                    runs[num_runs, 0], runs[num_runs, 1] = lo, hi
                    num_runs += 1
                continue
            mid = (lo + hi) // 2
            left = _box_bound(box, a, 2 * node + 1, query, scale, scratch)
            right = _box_bound(box, a, 2 * node + 2, query, scale, scratch)
            # ask for what the nearer child leads to; push the farther child first so that the nearer is searched first
            if left <= right:
                _prefetch_ahead(box, tree_points, a, 2 * node + 1, lo, mid)
                stack[top], ranges[top, 0], ranges[top, 1], bounds[top] = 2 * node + 2, mid, hi, right
                stack[top + 1], ranges[top + 1, 0], ranges[top + 1, 1], bounds[top + 1] = 2 * node + 1, lo, mid, left
            else:
                _prefetch_ahead(box, tree_points, a, 2 * node + 2, mid, hi)
                stack[top], ranges[top, 0], ranges[top, 1], bounds[top] = 2 * node + 1, lo, mid, left
                stack[top + 1], ranges[top + 1, 0], ranges[top + 1, 1], bounds[top + 1] = 2 * node + 2, mid, hi, right
            top += 2
    tree_singles = singles
    for start in range(have, num, CHUNK):
        stop = min(start + CHUNK, num)
        _chunk_distances(points, a, start, stop, query, scale, buffer)
        for j in range(stop - start):
            d = buffer[j]
            if d < best:
                best = d
                tied[0] = start + j
                singles = 1
                tree_singles = 0
                num_runs = 0
            elif d == best:
                tied[singles] = start + j
                singles += 1
    ties = singles
    for r in range(num_runs):
        ties += runs[r, 1] - runs[r, 0]
    if ties == 0 or best == np.inf:  # the brute force records a first point only below +inf
        return -1, best
    if random and ties > 1:
        return _tied_slot(order, a, tied, singles, tree_singles, runs, num_runs, _uniform_rank(draw, ties)), best
    return _tied_slot(order, a, tied, singles, tree_singles, runs, num_runs, np.int64(0)), best


@kernel
def nearest(
    points, count, query, rows, random, draw, scale, min_build, built, order, tree_points, box, kind, out_index, out_sq
):
    """As ``_kernels.nearest``, through the agents' trees; first (re)builds those that need it (``min_build``)."""
    check_indexes(count, points.shape[2], rows, out_index.shape[0])
    for r in nb.prange(rows.shape[0]):
        a = rows[r]
        _refresh(points, count, a, min_build, built, order, tree_points, box, kind)
        index, best = _indexed_nearest_one(
            points, count, query[a], a, random, draw[a], scale[0], built, order, tree_points, box, kind
        )
        out_index[a] = index
        out_sq[a] = best
