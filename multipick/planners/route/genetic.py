"""The genetic-algorithm baseline of the source paper, vectorised with numpy over the population.

* **Encoding**: an individual is a permutation of the matrix's indices (a closed tour).
* **Selection**: tournaments of 5 individuals drawn at random (with replacement); the shortest
  tour of each tournament becomes a parent.
* **Crossover**: order crossover (OX) with probability 0.95: the child copies a random slice
  ``[a, b]`` of the first parent and fills the other positions, starting after ``b`` and
  wrapping around, with the second parent's remaining points in the order they appear in it
  from position ``b + 1`` on. Without crossover the child is a copy of the first parent.
* **Mutation**: with probability 0.1 per child, an *inversion*: a random slice of the child is
  reversed (for a symmetric tour this is a random 2-opt move).
* **Elitism**: the best individual of each generation passes unchanged into the next; the other
  ``population - 1`` places go to children.

The settings are the paper's (population 100, tournament 5, crossover 0.95, mutation 0.1). The
generation budget is not stated there; the default of 5,000 generations (500,000 tour
evaluations, about 1.4 s per 49-point instance on one CPU core) runs the GA well past the point
where it stops improving: on ``multipick route``'s 100 instances of 49 points its mean best length
is 3621.3 after 1,000 generations, 3617.8 after 2,000 and 5,000, and 3617.6 after 20,000. The
GA is run to convergence, not cut short.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


@dataclass
class GeneticConfig:
    """Settings of the genetic algorithm (the paper's, except the generation budget it does not state)."""

    population: int = 100
    """Individuals per generation."""
    tournament: int = 5
    """Individuals per selection tournament."""
    crossover: float = 0.95
    """Probability that a child is made by order crossover (else it copies its first parent)."""
    mutation: float = 0.1
    """Probability that a child's random slice is reversed (inversion mutation)."""
    generations: int = 5000
    """Generations to run."""
    seed: int = 0
    """Seed of ``numpy.random.default_rng``: the same seed gives the same run."""

    def validate(self) -> None:
        """Raises a one-line ``ValueError`` for a bad value."""
        if self.population < 2:
            raise ValueError(f"population={self.population} must be >= 2")
        if not 1 <= self.tournament <= self.population:
            raise ValueError(f"tournament={self.tournament} must be in [1, population={self.population}]")
        for name in ("crossover", "mutation"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name}={value} must be in [0, 1]")
        if self.generations < 0:
            raise ValueError(f"generations={self.generations} must be >= 0")


def population_lengths(population: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Closed-tour lengths of a population ``(p, n)`` on ``dist``: ``(p,)``."""
    return dist[population, np.roll(population, -1, axis=1)].sum(axis=1)


def order_crossover(first: np.ndarray, second: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Order crossover (OX) of parent pairs, one child per pair.

    Args:
        first: First parents, ``(c, n)`` permutations; each child keeps a random slice of its own.
        second: Second parents, ``(c, n)``; they give the order of the other points.
        rng: Random generator.

    Returns:
        Children, ``(c, n)`` permutations.
    """
    c, n = first.shape
    rows = np.arange(c)[:, None]  # (c, 1)
    cuts = np.sort(rng.integers(0, n, size=(c, 2)), axis=1)
    a, b = cuts[:, :1], cuts[:, 1:]  # (c, 1) slice [a, b] inclusive
    positions = np.arange(n)[None, :]  # (1, n)
    in_slice = (positions >= a) & (positions <= b)  # (c, n) by position
    kept = np.zeros((c, n), dtype=bool)  # (c, n) by point: in the copied slice
    kept[rows, first] = in_slice

    # Positions and the second parent's points, both read from b + 1 on, wrapping around
    order = (b + 1 + positions) % n  # (c, n)
    donors = second[rows, order]  # (c, n)
    free = ~in_slice[rows, order]  # (c, n) positions still to fill, in that order
    fill = ~kept[rows, donors]  # (c, n) donor points not yet in the child, in that order
    child = np.where(in_slice, first, -1)
    target_rows = np.broadcast_to(rows, (c, n))
    child[target_rows[free], order[free]] = donors[fill]  # both masks have n - |slice| per row, row-major
    return child


def invert_slices(children: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Every child with a random slice ``[a, b]`` reversed, ``(c, n)``."""
    c, n = children.shape
    cuts = np.sort(rng.integers(0, n, size=(c, 2)), axis=1)
    a, b = cuts[:, :1], cuts[:, 1:]
    positions = np.arange(n)[None, :]
    source = np.where((positions >= a) & (positions <= b), a + b - positions, positions)  # (c, n)
    return np.take_along_axis(children, source, axis=1)


def genetic_algorithm(dist: np.ndarray, config: GeneticConfig | None = None) -> tuple[np.ndarray, dict]:
    """Runs the GA on a distance matrix.

    Args:
        dist: ``(n, n)`` distances (with the dummy node for open paths).
        config: Settings (defaults: :class:`GeneticConfig`).

    Returns:
        ``(tour, info)``: the best tour of the last generation, ``(n,)``, and ``{"best_by_generation"
        (generations + 1 lengths: the best after each generation, the first for the random start),
        "seconds"}``.
    """
    config = config or GeneticConfig()
    config.validate()
    rng = np.random.default_rng(config.seed)
    began = time.perf_counter()
    n, p = len(dist), config.population
    population = np.argsort(rng.random((p, n)), axis=1)  # (p, n) random permutations
    lengths = population_lengths(population, dist)  # (p,)
    best_by_generation = [float(lengths.min())]

    for _ in range(config.generations):
        # Tournament selection of two parents per child
        children_count = p - 1
        entrants = rng.integers(0, p, size=(2, children_count, config.tournament))  # (2, c, t)
        winners = np.take_along_axis(entrants, np.argmin(lengths[entrants], axis=-1)[..., None], axis=-1)[..., 0]
        first, second = population[winners[0]], population[winners[1]]  # (c, n) each

        # Order crossover with its probability, else a copy of the first parent
        children = first.copy()
        crossed = rng.random(children_count) < config.crossover
        if crossed.any():
            children[crossed] = order_crossover(first[crossed], second[crossed], rng)

        # Inversion mutation with its probability per child
        mutated = rng.random(children_count) < config.mutation
        if mutated.any():
            children[mutated] = invert_slices(children[mutated], rng)

        # Elitism: the best individual survives
        elite = int(np.argmin(lengths))
        population = np.concatenate((population[elite : elite + 1], children))
        lengths = np.concatenate((lengths[elite : elite + 1], population_lengths(children, dist)))
        best_by_generation.append(float(lengths.min()))

    best = int(np.argmin(lengths))
    return population[best].copy(), {"best_by_generation": best_by_generation, "seconds": time.perf_counter() - began}
