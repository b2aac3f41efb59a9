"""Local search on tours: 2-opt and Or-opt to a local optimum, and an iterated local search with double-bridge kicks.

Both neighbourhoods are scanned in full with numpy at every step (a 49-point tour has about 1,100
2-opt moves and 900 Or-opt moves per segment length, a few hundred microseconds per scan) and the
best improving move of either kind is applied, until none improves by more than ``EPSILON``.

* **2-opt** removes two edges ``(a_i, a_{i+1})``, ``(a_j, a_{j+1})`` and reconnects the tour as
  ``(a_i, a_j)``, ``(a_{i+1}, a_{j+1})``, reversing the part between them.
* **Or-opt** moves a segment of 1, 2 or 3 consecutive points to between two other neighbours,
  in its own orientation or reversed.

A local optimum of both is then kicked by a *double bridge* (the tour cut into four parts
``A B C D`` and rejoined as ``A C B D``, a move 2-opt and Or-opt cannot undo in one step) and
searched again; the iterated local search keeps the shorter tour each time.
"""

from __future__ import annotations

import time
from functools import lru_cache

import numpy as np

from multipick.planners.route.instances import tour_length

# A move improves when it shortens the tour by more than this (length units).
EPSILON = 1e-9
# Segment lengths Or-opt moves.
OR_OPT_SEGMENTS = (1, 2, 3)


@lru_cache(maxsize=64)
def _two_opt_mask(n: int) -> np.ndarray:
    """Valid 2-opt position pairs ``i < j`` whose edges do not touch, ``(n, n)`` bool."""
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))  # the first and last edge share point 0
    mask = np.zeros((n, n), dtype=bool)
    mask[i[keep], j[keep]] = True
    return mask


@lru_cache(maxsize=64)
def _or_opt_mask(n: int, segment: int) -> np.ndarray:
    """Valid Or-opt pairs (segment start ``i``, insertion edge ``j``): the edge does not touch the segment, ``(n, n)``."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return (j - (i - 1)) % n > segment


def best_two_opt(tour: np.ndarray, dist: np.ndarray) -> tuple[float, int, int]:
    """The best 2-opt move: ``(delta, i, j)``; applying it reverses ``tour[i+1 : j+1]``."""
    n = len(tour)
    a, b = tour, np.roll(tour, -1)
    edge = dist[a, b]  # (n,) length of edge i = (a_i, a_{i+1})
    delta = dist[a[:, None], a[None, :]] + dist[b[:, None], b[None, :]] - edge[:, None] - edge[None, :]  # (n, n)
    delta = np.where(_two_opt_mask(n), delta, np.inf)
    k = int(np.argmin(delta))
    return float(delta.flat[k]), k // n, k % n


def best_or_opt(tour: np.ndarray, dist: np.ndarray) -> tuple[float, int, int, int, bool]:
    """The best Or-opt move: ``(delta, i, segment, j, reversed)``.

    Applying it moves ``tour[i : i+segment]`` (cyclic) to between ``tour[j]`` and ``tour[j+1]``,
    reversed when ``reversed``.
    """
    n = len(tour)
    best = (np.inf, 0, 1, 0, False)
    nxt = np.roll(tour, -1)
    insert_cost = dist[tour, nxt]  # (n,) length of edge j = (t_j, t_{j+1})
    for segment in OR_OPT_SEGMENTS:
        if segment > n - 3:
            break
        first, last = tour, np.roll(tour, -(segment - 1))  # segment i runs first[i] .. last[i]
        before, after = np.roll(tour, 1), np.roll(tour, -segment)
        removal = dist[before, first] + dist[last, after] - dist[before, after]  # (n,) saved by taking it out
        mask = _or_opt_mask(n, segment)
        forward = dist[first[:, None], tour[None, :]] + dist[last[:, None], nxt[None, :]]  # (n, n) c-first … last-d
        candidates = [(forward, False)]
        if segment > 1:
            backward = dist[last[:, None], tour[None, :]] + dist[first[:, None], nxt[None, :]]  # c-last … first-d
            candidates.append((backward, True))
        for added, reverse in candidates:
            delta = np.where(mask, added - insert_cost[None, :] - removal[:, None], np.inf)
            k = int(np.argmin(delta))
            if delta.flat[k] < best[0]:
                best = (float(delta.flat[k]), k // n, segment, k % n, reverse)
    return best


def apply_two_opt(tour: np.ndarray, i: int, j: int) -> np.ndarray:
    """The tour with ``tour[i+1 : j+1]`` reversed."""
    out = tour.copy()
    out[i + 1 : j + 1] = tour[i + 1 : j + 1][::-1]
    return out


def apply_or_opt(tour: np.ndarray, i: int, segment: int, j: int, reverse: bool) -> np.ndarray:
    """The tour with the segment ``tour[i : i+segment]`` moved after ``tour[j]`` (reversed if ``reverse``)."""
    n = len(tour)
    rotated = np.roll(tour, -i)  # the segment first
    moved, rest = rotated[:segment], rotated[segment:]
    if reverse:
        moved = moved[::-1]
    k = (j - i) % n - segment  # position of tour[j] in rest
    return np.concatenate((rest[: k + 1], moved, rest[k + 1 :]))


def local_search(tour: np.ndarray, dist: np.ndarray, max_moves: int | None = None) -> np.ndarray:
    """2-opt and Or-opt to a local optimum: the best improving move of either kind, until none improves.

    Args:
        tour: Start tour, ``(n,)`` permutation.
        dist: ``(n, n)`` distance matrix.
        max_moves: Stop after this many moves (None: at the local optimum).

    Returns:
        A tour no longer than ``tour``, ``(n,)`` int64.
    """
    tour = np.asarray(tour, dtype=np.int64).copy()
    if len(tour) < 4:
        return tour
    moves = 0
    while max_moves is None or moves < max_moves:
        gain_2, i, j = best_two_opt(tour, dist)
        gain_or, s, segment, t, reverse = best_or_opt(tour, dist)
        if min(gain_2, gain_or) >= -EPSILON:
            break
        if gain_2 <= gain_or:
            tour = apply_two_opt(tour, i, j)
        else:
            tour = apply_or_opt(tour, s, segment, t, reverse)
        moves += 1
    return tour


def double_bridge(tour: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The tour cut at three random places into ``A B C D`` and rejoined as ``A C B D``."""
    n = len(tour)
    a, b, c = np.sort(rng.choice(np.arange(1, n), size=3, replace=False))
    return np.concatenate((tour[:a], tour[b:c], tour[a:b], tour[c:]))


def iterated_local_search(
    tour: np.ndarray,
    dist: np.ndarray,
    kicks: int,
    seed: int = 0,
    seconds: float | None = None,
    target: float | None = None,
) -> tuple[np.ndarray, dict]:
    """Iterated local search: local optimum, then repeatedly a double-bridge kick and local search again.

    The kicked tour replaces the current one when it is no longer (equal lengths are accepted, so
    the search drifts across plateaus); the shortest tour seen is returned.

    Args:
        tour: Start tour, ``(n,)``.
        dist: ``(n, n)`` distance matrix.
        kicks: Number of kicks.
        seed: Seed of the kicks' random cut points.
        seconds: Also stop after this much wall time (None: no limit).
        target: Also stop once a tour this short is found (e.g. a proven optimum; None: never).

    Returns:
        ``(tour, info)``: the shortest tour found and ``{"kicks", "improvements", "seconds"}``.
    """
    rng = np.random.default_rng(seed)
    began = time.perf_counter()
    current = local_search(tour, dist)
    current_length = tour_length(current, dist)
    best, best_length = current, current_length
    done, improvements = 0, 0
    if len(current) >= 8:
        for done in range(1, kicks + 1):
            candidate = local_search(double_bridge(current, rng), dist)
            length = tour_length(candidate, dist)
            if length <= current_length + EPSILON:
                current, current_length = candidate, length
                if length < best_length - EPSILON:
                    best, best_length = candidate, length
                    improvements += 1
            if seconds is not None and time.perf_counter() - began > seconds:
                break
            if target is not None and best_length <= target + EPSILON:
                break
    return best, {"kicks": done, "improvements": improvements, "seconds": time.perf_counter() - began}
