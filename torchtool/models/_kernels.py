"""Numba kernels for the nearest-neighbour searches on CPU; see :mod:`torchtool.models.neighbours` for the rules.

Each kernel handles one agent per (parallel) loop iteration, in one pass over its feature-major buffer (A, D, N) (the
radius queries and the nearest good context: over the cells of the agent's grid that the query reaches, ``grid_index``,
where it has one), for the listed agents only (``rows``), and writes into preallocated outputs. Distances are computed a
chunk of slots at a time into a small local buffer (a loop that vectorises), then scanned. Distances and sums are
computed in the buffers' dtype, and float parameters come in a ``params`` array of that dtype; a distance's square
root, and the competence and interest derived from it and interest_pt's means, are float64 (numba promotes them),
rounded once when stored. ``neighbours.py`` says where its torch operations can differ in the last bits.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from torchtool.models import grid_index
from torchtool.models._scan import CHUNK, _chunk_distances, _kth_smallest, _uniform_rank, check_indexes, kernel


@nb.njit
def _nearest_one(points, count, query, a, random, draw, scale):
    """(slot, squared distance) of agent a's nearest point to query (D,), by the tie rule; (-1, inf) if empty."""
    num = count[a]
    buffer = np.empty(CHUNK, points.dtype)
    best = np.inf
    first = -1
    ties = 0
    for start in range(0, num, CHUNK):
        stop = min(start + CHUNK, num)
        _chunk_distances(points, a, start, stop, query, scale, buffer)
        chunk_min = buffer[0]
        for j in range(1, stop - start):
            chunk_min = min(chunk_min, buffer[j])
        if chunk_min > best:
            continue
        for j in range(stop - start):
            s = buffer[j]
            if s < best:
                best = s
                first = start + j
                ties = 1
            elif s == best:
                ties += 1
    if random and ties > 1 and best < np.inf:  # points at +inf (overflowed distances) are never found, as by torch
        wanted = _uniform_rank(draw, ties)
        seen = 0
        for start in range(0, num, CHUNK):
            stop = min(start + CHUNK, num)
            _chunk_distances(points, a, start, stop, query, scale, buffer)
            done = False
            for j in range(stop - start):
                if buffer[j] == best:
                    if seen == wanted:
                        first = start + j
                        done = True
                        break
                    seen += 1
            if done:
                break
    return first, best


@nb.njit
def _nearest_near(points, count, query, a, random, draw, scale, built, start, slots, coords):
    """:func:`_nearest_one` over 2-D points through agent a's grid: the points within a cell's side of the query.

    If any lies within that reach, the nearest and every point tied with it do too: ``grid_index.within`` misses no
    point within its limit, and any point it leaves out is farther than the limit, hence than the nearest. The
    ties are ranked by slot, as a scan ranks them. Otherwise (or without a grid) it is a scan.
    """
    if built[a] > 0:
        num = count[a]
        index = np.empty(num, np.int64)
        sq = np.empty(num, points.dtype)
        limit = scale * (grid_index.CELL * grid_index.CELL)
        found = grid_index.within(
            points, count, query, a, limit, np.bool_(True), np.float64(scale), np.bool_(False),
            built, start, slots, coords, index, sq,
        )  # fmt: skip
        if found > 0:
            best = sq[0]
            for i in range(1, found):
                best = min(best, sq[i])
            return _pick_by_slot(index[:found][sq[:found] == best], random, draw), best
    return _nearest_one(points, count, query, a, random, draw, scale)


@nb.njit
def _pick_by_slot(tied, random, draw):
    """The slot the tie rule picks among distinct tied slots (T,) >= 1, in any order: by rank in ascending order."""
    if tied.shape[0] == 1:
        return tied[0]
    if not random:
        return tied.min()
    return _kth_smallest(tied, _uniform_rank(draw, tied.shape[0]))


@nb.njit
def _keep_capped(sq, index, num, cap, offset_draw, random, keep):
    """keep[:num] = the ``cap`` nearest of sq[:num], boundary ties chosen by the tie rule; returns how many kept.

    The candidates' slots are index[:num], in any order: the tied ones are ranked by slot, as a scan lists them.
    """
    if cap < 0 or num <= cap:
        for i in range(num):
            keep[i] = True
        return num
    boundary = _kth_smallest(sq[:num], cap - 1)  # the cap-th smallest
    closer = 0
    tied = 0
    for i in range(num):
        keep[i] = sq[i] < boundary
        if sq[i] < boundary:
            closer += 1
        elif sq[i] == boundary:
            tied += 1
    need = cap - closer
    if need == tied:  # all of them, whatever their ranks
        for i in range(num):
            keep[i] = keep[i] or sq[i] == boundary
        return cap
    ties = np.empty(tied, np.int64)  # the tied candidates' slots
    found = 0
    for i in range(num):
        if sq[i] == boundary:
            ties[found] = index[i]
            found += 1
    # Ranked by slot, the tied kept are ranks offset, offset + 1, ... (need of them, cyclically): the slots from the
    # offset-th smallest to the (offset + need - 1)-th, wrapping past the largest; the slots are distinct.
    offset = _uniform_rank(offset_draw, tied) if random else 0
    last = (offset + need - 1) % tied
    low = _kth_smallest(ties, offset)
    high = _kth_smallest(ties, last)
    wraps = last < offset
    for i in range(num):
        if sq[i] == boundary:
            slot = index[i]
            keep[i] = (slot >= low or slot <= high) if wraps else (low <= slot <= high)
    return cap


@nb.njit
def _half_difference(competence, a, index, keep, found, kept):
    """|mean of the second half - mean of the first half| of the kept competences, in time order (interest_pt)."""
    half = kept // 2
    first = competence[a, 0] * 0
    second = competence[a, 0] * 0
    seen = 0
    for i in range(found):
        if keep[i]:
            if seen < half:
                first += competence[a, index[i]]
            else:
                second += competence[a, index[i]]
            seen += 1
    zero = competence[a, 0] * 0  # with the int64 counts numba divides in float64 (rounded once when stored)
    return abs(second / (zero + (kept - half)) - first / (zero + half))


@nb.njit(inline="always")
def _known_score(competence, a, slot, sq, penalised, toy_norm):
    """A known-context candidate's score: point competence, minus distance / normaliser if penalised."""
    score = competence[a, slot]
    if penalised:
        score = score - np.sqrt(sq) / toy_norm
    return score


@nb.njit
def _best_known(competence, a, index, sq, keep, found, penalised, toy_norm, random, draw):
    """The slot of the best kept candidate: best score, then nearest, exact ties on both by the tie rule.

    The candidates (index[:found]) may come in any order: the tied ones are ranked by slot.
    """
    best_score = -np.inf
    best_sq = np.inf
    best = -1
    ties = 0
    for i in range(found):
        if not keep[i]:
            continue
        score = _known_score(competence, a, index[i], sq[i], penalised, toy_norm)
        if score > best_score or (score == best_score and sq[i] < best_sq):
            best_score = score
            best_sq = sq[i]
            best = index[i]
            ties = 1
        elif score == best_score and sq[i] == best_sq:
            ties += 1
    if ties <= 1:
        return best
    tied = np.empty(ties, np.int64)
    seen = 0
    for i in range(found):
        if not keep[i] or sq[i] != best_sq:
            continue
        if _known_score(competence, a, index[i], sq[i], penalised, toy_norm) == best_score:
            tied[seen] = index[i]
            seen += 1
    return _pick_by_slot(tied, random, draw)


@kernel
def nearest(points, count, query, rows, random, draw, scale, out_index, out_sq):
    """Nearest point of each listed agent: points (A, D, N), query (A, D); writes out_index (A,), out_sq (A,)."""
    check_indexes(count, points.shape[2], rows, out_index.shape[0])
    for r in nb.prange(rows.shape[0]):
        a = rows[r]
        index, best = _nearest_one(points, count, query[a], a, random, np.float64(draw[a]), scale[0])
        out_index[a] = index
        out_sq[a] = best


@kernel
def context_measures(
    context,
    competence,
    count,
    good_context,
    good_count,
    query,
    rows,
    agent_of,
    params,
    cap,
    min_samples,
    random,
    draw_good,
    draw_interest,
    grid_policy,
    grid_built,
    grid_start,
    grid_slots,
    grid_coords,
    good_policy,
    good_built,
    good_start,
    good_slots,
    good_coords,
    out_good_slot,
    out_good_distance,
    out_competence,
    out_interest,
):
    """Nearest good context, competence_for_context and interest_pt of one contextual model for listed queries.

    Query a (of ``rows``; query, draws and outputs indexed by a) searches the memory of agent ``agent_of[a]``, so
    many queries can share one agent's memory. params = (interest radius^2, toy normaliser, interest-distance
    normaliser, value at zero distance, empty value, competence without good context). The radius query goes
    through the grids of ``context`` (``grid_index``; ``GridIndex.none`` arrays for a scan), and the nearest good
    context through those of ``good_context`` (:func:`_nearest_near`); both are brought up to date first, one agent
    at a time, since queries may share an agent's grids.
    """
    radius_sq, toy_norm, interest_norm = np.float64(params[0]), params[1], params[2]
    at_zero, empty, no_grasp = params[3], params[4], params[5]
    one = good_context.dtype.type(1)  # the scale, in the dtype that ``nearest`` passes its own in
    check_indexes(count, context.shape[2], rows, out_good_slot.shape[0])
    check_indexes(good_count, good_context.shape[2], rows[:0], out_good_slot.shape[0])
    for r in range(rows.shape[0]):
        m = agent_of[rows[r]]
        grid_index.refresh(context, count, m, grid_policy, grid_built, grid_start, grid_slots, grid_coords)
        grid_index.refresh(good_context, good_count, m, good_policy, good_built, good_start, good_slots, good_coords)
    for r in nb.prange(rows.shape[0]):
        a = rows[r]
        m = agent_of[a]
        slot, good_sq = _nearest_near(
            good_context, good_count, query[a], m, random, np.float64(draw_good[a]), one,
            good_built, good_start, good_slots, good_coords,
        )  # fmt: skip
        distance = np.sqrt(good_sq) if slot >= 0 else np.inf
        out_good_slot[a] = slot
        out_good_distance[a] = distance
        num = count[m]
        if num == 0:
            out_competence[a] = -np.inf
            out_interest[a] = empty
            continue
        out_competence[a] = -distance / toy_norm if slot >= 0 else no_grasp
        index = np.empty(num, np.int64)
        sq = np.empty(num, context.dtype)
        found = grid_index.within(
            context, count, query[a], m, radius_sq, np.bool_(False), np.float64(1), np.bool_(True),
            grid_built, grid_start, grid_slots, grid_coords, index, sq,
        )  # fmt: skip
        keep = np.empty(found, np.bool_)
        kept = _keep_capped(sq, index, found, cap, draw_interest[a], random, keep)
        if kept >= min_samples:
            out_interest[a] = _half_difference(competence, m, index, keep, found, kept)
        elif slot >= 0:
            scaled = distance / interest_norm
            out_interest[a] = at_zero if scaled == 0 else 1 / scaled
        else:
            out_interest[a] = empty


@kernel
def contextual_choice(
    context,
    competence,
    count,
    query,
    rows,
    params,
    cap,
    penalised,
    random,
    draw_cap,
    draw_pick,
    grid_policy,
    grid_built,
    grid_start,
    grid_slots,
    grid_coords,
    out_slot,
    out_new,
):
    """The known-context sample a contextual inverse replays, for listed agents; -1 and new=True for a new context.

    params = (known radius^2, toy normaliser). The radius query goes through the grids of ``context``.
    """
    radius_sq, toy_norm = np.float64(params[0]), params[1]
    check_indexes(count, context.shape[2], rows, out_slot.shape[0])
    for r in nb.prange(rows.shape[0]):
        a = rows[r]
        num = count[a]
        grid_index.refresh(context, count, a, grid_policy, grid_built, grid_start, grid_slots, grid_coords)
        index = np.empty(num, np.int64)
        sq = np.empty(num, context.dtype)
        found = grid_index.within(
            context, count, query[a], a, radius_sq, np.bool_(True), np.float64(1), np.bool_(False),
            grid_built, grid_start, grid_slots, grid_coords, index, sq,
        )  # fmt: skip
        if found == 0:
            out_slot[a] = -1
            out_new[a] = True
            continue
        out_new[a] = False
        keep = np.empty(found, np.bool_)
        _keep_capped(sq, index, found, cap if penalised else -1, draw_cap[a], random, keep)
        out_slot[a] = _best_known(competence, a, index, sq, keep, found, penalised, toy_norm, random, draw_pick[a])


@kernel
def identical_min(
    goals,
    competence,
    count,
    nearest_slot,
    rows,
    params,
    cap,
    random,
    draw,
    grid_policy,
    grid_built,
    grid_start,
    grid_slots,
    grid_coords,
    out_min,
):
    """Minimum competence among the (<= cap) goals within a radius of the nearest goal, 5-D (scale 2) distances.

    goals (A, 2, N); params = (radius^2,). The radius query goes through the grids of ``goals``.
    """
    radius_sq = np.float64(params[0])
    check_indexes(count, goals.shape[2], rows, out_min.shape[0])
    for r in range(rows.shape[0]):
        if nearest_slot[rows[r]] < 0 or nearest_slot[rows[r]] >= goals.shape[2]:
            raise ValueError("identical_min: the listed agents' nearest_slot must lie in [0, the buffer's capacity)")
    for r in nb.prange(rows.shape[0]):
        a = rows[r]
        num = count[a]
        centre = goals[a, :, nearest_slot[a]].copy()
        grid_index.refresh(goals, count, a, grid_policy, grid_built, grid_start, grid_slots, grid_coords)
        index = np.empty(num, np.int64)
        sq = np.empty(num, goals.dtype)
        found = grid_index.within(
            goals, count, centre, a, radius_sq, np.bool_(False), np.float64(2), np.bool_(False),
            grid_built, grid_start, grid_slots, grid_coords, index, sq,
        )  # fmt: skip
        keep = np.empty(found, np.bool_)
        _keep_capped(sq, index, found, cap, draw[a], random, keep)
        lowest = np.inf
        for i in range(found):
            if keep[i] and competence[a, index[i]] < lowest:
                lowest = competence[a, index[i]]
        out_min[a] = lowest


@kernel
def stored_exactly(buffer, count, value, rows, out):
    """out[r] = whether value[a] (D,) equals, coordinate by coordinate, one of buffer[a, :, :count[a]], a = rows[r].

    buffer (A, D, N); coordinate 0 is compared first and the others only where it matches.
    """
    dims = buffer.shape[1]
    check_indexes(count, buffer.shape[2], rows, buffer.shape[0])
    for r in nb.prange(rows.shape[0]):
        a = rows[r]
        first = value[a, 0]
        for j in range(count[a]):
            if buffer[a, 0, j] != first:
                continue
            same = True
            for k in range(1, dims):
                if buffer[a, k, j] != value[a, k]:
                    same = False
                    break
            if same:
                out[r] = True
                break
