"""The reference solver: a proven shortest tour from an integer program (``scipy.optimize.milp``, HiGHS).

The program has one binary variable ``x_e`` per undirected edge ``e = {i, j}``, minimises
``Σ d_e x_e`` and asks every point to have degree 2 (``Σ_{e ∋ i} x_e = 2``). Its solutions are
unions of disjoint cycles; subtour elimination cuts are added lazily: solve, find the cycles
(connected components), add ``Σ_{e ⊆ S} x_e <= |S| - 1`` for every component ``S`` that is not
the whole tour, solve again — until the solution is one tour. That tour is then optimal for the
full program (every cut left out is satisfied by it), so it is *proven* optimal.

When the time limit runs out first, the answer is the best tour a long iterated local search
finds, flagged ``proven=False`` ("best known, not proven"), with the integer program's last lower
bound where it has one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import coo_matrix, csr_matrix, vstack
from scipy.sparse.csgraph import connected_components

from multipick.planners.route.instances import tour_length
from multipick.planners.route.local_search import iterated_local_search, local_search


@dataclass
class ExactConfig:
    """Budget of the reference solver."""

    time_limit: float = 120.0
    """Wall seconds for the integer program and its cut rounds, per instance."""
    fallback_kicks: int = 20000
    """Double-bridge kicks of the iterated local search that answers when the time limit is hit."""
    fallback_seconds: float = 120.0
    """Wall seconds that search may take at most."""
    seed: int = 0
    """Seed of the fallback search."""

    def validate(self) -> None:
        """Raises a one-line ``ValueError`` for a bad value."""
        if not self.time_limit > 0:
            raise ValueError(f"time_limit={self.time_limit} must be > 0")
        if self.fallback_kicks < 0 or not self.fallback_seconds > 0:
            raise ValueError("fallback_kicks must be >= 0 and fallback_seconds > 0")


@dataclass
class ExactResult:
    """What the reference solver found for one instance."""

    tour: np.ndarray
    """The tour, ``(n,)`` permutation of the matrix's indices."""
    length: float
    """Its length."""
    proven: bool
    """Whether the tour is a proven optimum (False: best known, not proven)."""
    lower_bound: float | None
    """A proven lower bound on the optimum (the optimum itself when proven; None where unknown)."""
    rounds: int
    """Integer programs solved (one per round of cuts)."""
    cuts: int
    """Subtour elimination cuts added."""
    seconds: float
    """Wall seconds in all."""
    history: list[int] = field(default_factory=list)
    """Number of cycles in each round's solution."""


def edge_list(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n (n - 1) / 2`` undirected edges as two index arrays ``(i, j)`` with ``i < j``."""
    return np.triu_indices(n, k=1)


def solve_exact(dist: np.ndarray, config: ExactConfig | None = None, start_tour: np.ndarray | None = None) -> ExactResult:
    """A shortest tour on a symmetric distance matrix, proven by an integer program with lazy subtour cuts.

    Args:
        dist: ``(n, n)`` symmetric distances (a dummy node for open paths is just another row).
        config: Time limit and fallback budget (defaults: :class:`ExactConfig`).
        start_tour: Where the fallback search starts (None: the identity order).

    Returns:
        The :class:`ExactResult`.
    """
    config = config or ExactConfig()
    config.validate()
    began = time.perf_counter()
    n = len(dist)
    ii, jj = edge_list(n)
    m = len(ii)
    cost = dist[ii, jj]  # (m,)

    # Degree-2 rows: point k touches the edges with i == k or j == k
    rows = np.concatenate((ii, jj))
    cols = np.concatenate((np.arange(m), np.arange(m)))
    degree = coo_matrix((np.ones(2 * m), (rows, cols)), shape=(n, m)).tocsr()
    cut_rows: list[csr_matrix] = []
    cut_bounds: list[float] = []
    history: list[int] = []
    lower_bound: float | None = None

    # Rounds: solve, split into cycles, cut every cycle that is not the whole tour
    while True:
        left = config.time_limit - (time.perf_counter() - began)
        if left <= 0:
            break
        constraints = [LinearConstraint(degree, 2.0, 2.0)]
        if cut_rows:
            constraints.append(LinearConstraint(vstack(cut_rows), -np.inf, np.asarray(cut_bounds)))
        result = milp(
            cost,
            integrality=np.ones(m),
            bounds=Bounds(0.0, 1.0),
            constraints=constraints,
            options={"time_limit": left, "mip_rel_gap": 0.0},
        )
        if result.status != 0 or result.x is None:  # time limit (or no solution) in this round
            bound = getattr(result, "mip_dual_bound", None)
            if bound is not None and np.isfinite(bound):
                lower_bound = max(lower_bound or -np.inf, float(bound))
            break
        lower_bound = float(result.fun)  # every cut is valid, so each round's optimum bounds the tour from below
        chosen = result.x > 0.5
        graph = coo_matrix((np.ones(chosen.sum()), (ii[chosen], jj[chosen])), shape=(n, n))
        count, labels = connected_components(graph, directed=False)
        history.append(int(count))
        if count == 1:
            tour = _tour_of(ii[chosen], jj[chosen], n)
            return ExactResult(
                tour, tour_length(tour, dist), True, tour_length(tour, dist), len(history), len(cut_bounds),
                time.perf_counter() - began, history,
            )  # fmt: skip
        for component in range(count):
            inside = labels == component
            edges = np.flatnonzero(inside[ii] & inside[jj])
            cut_rows.append(csr_matrix((np.ones(len(edges)), (np.zeros(len(edges), dtype=np.int64), edges)), shape=(1, m)))
            cut_bounds.append(float(inside.sum() - 1))

    # Time is up: the best tour a long iterated local search finds, not proven
    start = np.arange(n) if start_tour is None else np.asarray(start_tour)
    start = local_search(start, dist)
    tour, _ = iterated_local_search(
        start, dist, config.fallback_kicks, seed=config.seed, seconds=config.fallback_seconds
    )
    return ExactResult(
        tour, tour_length(tour, dist), False, lower_bound, len(history), len(cut_bounds), time.perf_counter() - began,
        history,
    )  # fmt: skip


def _tour_of(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """The cyclic order of a single cycle given by its ``n`` edges ``(i[k], j[k])``, starting at 0."""
    neighbours = [[] for _ in range(n)]
    for a, b in zip(i.tolist(), j.tolist()):
        neighbours[a].append(b)
        neighbours[b].append(a)
    tour, previous = [0], -1
    while len(tour) < n:
        here = tour[-1]
        step = neighbours[here][0] if neighbours[here][0] != previous else neighbours[here][1]
        tour.append(step)
        previous = here
    return np.asarray(tour, dtype=np.int64)
