"""The traversal-order planner ("ours") and the nearest-neighbour baseline.

Ours works in three stages, each measured on its own by ``multipick route``:

1. **Policy**: the learned constructive policy decodes greedily from every start point in the 8
   symmetries of the square (``8 n`` tours, one batched pass of the network, no search); the
   ``keep`` shortest distinct ones go on. On 100 instances of 49 points (policy trained 5 min on
   one core) the shortest is 3.7 % above the optimum, against 24 % for nearest neighbour alone.
2. **Local search**: each kept tour is brought to a 2-opt + Or-opt local optimum and the shortest
   is kept. This removes the crossings and misplaced points the greedy decode leaves: 0.30 %
   above the optimum (nearest neighbour + the same search: 1.66 %).
3. **Iterated local search**: ``kicks`` double-bridge kicks, each followed by 2-opt + Or-opt,
   from that tour, escaping its local optimum: 0.10 % after 30 kicks, 0.03 % after the default
   300. The policy's start is what makes a short search enough: from nearest neighbour + local
   search the same kicks give 0.46 % after 30 and 0.03 % after 300, so at 300 kicks on 49 points
   the search, not the start, decides the result.

The baseline *nearest neighbour + local search* drives to the closest unvisited point from the
first picking point, then runs the same 2-opt + Or-opt.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from multipick.planners.route.constructive import RoutePolicy, policy_tours
from multipick.planners.route.instances import (
    distance_matrix,
    tour_from_route,
    tour_length,
)
from multipick.planners.route.local_search import iterated_local_search, local_search


@dataclass
class PlannerConfig:
    """Budget of our planner after the policy."""

    keep: int = 8
    """Distinct policy tours (the shortest) each refined by the local search."""
    kicks: int = 300
    """Double-bridge kicks of the final iterated local search (0: none)."""
    seed: int = 0
    """Seed of the kicks."""

    def validate(self) -> None:
        """Raises a one-line ``ValueError`` for a bad value."""
        if self.keep < 1:
            raise ValueError(f"keep={self.keep} must be >= 1")
        if self.kicks < 0:
            raise ValueError(f"kicks={self.kicks} must be >= 0")


def nearest_neighbour(dist: np.ndarray, start: int = 0) -> np.ndarray:
    """The nearest-neighbour tour on ``dist`` from ``start``: always on to the closest unvisited point, ``(n,)``."""
    n = len(dist)
    unvisited = np.ones(n, dtype=bool)
    tour = [start]
    unvisited[start] = False
    for _ in range(n - 1):
        row = np.where(unvisited, dist[tour[-1]], np.inf)
        step = int(np.argmin(row))
        tour.append(step)
        unvisited[step] = False
    return np.asarray(tour, dtype=np.int64)


def nearest_neighbour_route(picking_points: np.ndarray, open: bool = False) -> tuple[np.ndarray, dict]:
    """The nearest-neighbour baseline: from picking point 0, then 2-opt + Or-opt.

    Returns:
        ``(tour, info)``: the tour on the (possibly padded) matrix and ``{"nearest_length", "seconds"}``.
    """
    began = time.perf_counter()
    n = len(picking_points)
    dist = distance_matrix(picking_points, open)
    tour = tour_from_route(nearest_neighbour(dist[:n, :n]), n, open)
    nearest = tour_length(tour, dist)
    tour = local_search(tour, dist)
    return tour, {"nearest_length": nearest, "seconds": time.perf_counter() - began}


def plan_route(
    policy: RoutePolicy, picking_points: np.ndarray, config: PlannerConfig | None = None
) -> tuple[np.ndarray, dict]:
    """Our planner: the policy's best tours, refined by 2-opt + Or-opt, then an iterated local search.

    Args:
        policy: The trained constructive policy (its ``open`` decides the kind of route).
        picking_points: ``(n, 2)`` coordinates.
        config: Budget after the policy (defaults: :class:`PlannerConfig`).

    Returns:
        ``(tour, info)``: the tour on the (possibly padded) distance matrix, and per stage its
        length and wall seconds: ``policy_tour`` (the policy's shortest tour), ``policy_length``,
        ``policy_seconds``, ``refined_tour``, ``refined_length``, ``refined_seconds``, ``final_length``,
        ``search_seconds``, ``seconds`` (all three).
    """
    config = config or PlannerConfig()
    config.validate()
    open = policy.config.open
    n = len(picking_points)
    dist = distance_matrix(picking_points, open)

    # 1. The policy: greedy from every start and symmetry, the shortest distinct tours
    began = time.perf_counter()
    tours = [tour_from_route(route, n, open) for route in policy_tours(policy, picking_points, keep=config.keep)]
    policy_seconds = time.perf_counter() - began
    policy_length = tour_length(tours[0], dist)

    # 2. 2-opt + Or-opt on each, the shortest kept
    refined = [local_search(tour, dist) for tour in tours]
    lengths = [tour_length(tour, dist) for tour in refined]
    best = refined[int(np.argmin(lengths))]
    refined_length = float(min(lengths))
    refined_seconds = time.perf_counter() - began - policy_seconds

    # 3. Iterated local search from it
    final, _ = iterated_local_search(best, dist, config.kicks, seed=config.seed)
    seconds = time.perf_counter() - began
    return final, {
        "policy_tour": tours[0],
        "policy_length": policy_length,
        "policy_seconds": policy_seconds,
        "refined_tour": best,
        "refined_length": refined_length,
        "refined_seconds": refined_seconds,
        "final_length": tour_length(final, dist),
        "search_seconds": seconds - policy_seconds - refined_seconds,
        "seconds": seconds,
    }
