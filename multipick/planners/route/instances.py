"""Picking points of the platform's traversal problem: random instances, CSV files, distances, lengths and times.

The platform visits every picking point once. A *tour* is a permutation of the point indices; by
default it is closed (the platform returns to where it started). An open route (free ends, the
platform stays at its last point) is solved as a closed tour through one extra *dummy* node at
zero distance from every picking point (:func:`distance_matrix` with ``open=True``): the two
edges at the dummy cost nothing, so a shortest tour through it, cut at the dummy, is a shortest
open path. Every solver in this package therefore works on a distance matrix unchanged.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

# Default side of the square area the picking points lie in (length units).
LOW, HIGH = 100.0, 700.0
# The fewest picking points a route problem has.
MIN_POINTS = 3


def random_picking_points(n: int, seed: int, low: float = LOW, high: float = HIGH) -> np.ndarray:
    """``n`` picking points drawn uniformly in the square ``[low, high]²``.

    Args:
        n: Number of picking points (>= 3).
        seed: Seed of ``numpy.random.default_rng``.
        low: Lower bound of both coordinates.
        high: Upper bound of both coordinates (> ``low``).

    Returns:
        The points, ``(n, 2)`` float64.

    Raises:
        ValueError: for fewer than 3 points or ``low >= high``.
    """
    check_area(n, low, high)
    return np.random.default_rng(seed).uniform(low, high, size=(n, 2))


def random_instances(count: int, n: int, seed: int, low: float = LOW, high: float = HIGH) -> list[np.ndarray]:
    """``count`` random instances; instance ``k`` is drawn from the seed ``[seed, k]``, whatever ``count`` is.

    Returns:
        A list of ``(n, 2)`` arrays.
    """
    if count < 1:
        raise ValueError(f"count={count} must be >= 1")
    check_area(n, low, high)
    return [np.random.default_rng([seed, k]).uniform(low, high, size=(n, 2)) for k in range(count)]


def check_area(n: int, low: float, high: float) -> None:
    """Raises a one-line ``ValueError`` for fewer than 3 points or an empty area."""
    if n < MIN_POINTS:
        raise ValueError(f"points={n} must be >= {MIN_POINTS}")
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ValueError(f"low={low} and high={high}: allowed: finite numbers with low < high")


def read_picking_points(path: str | Path) -> np.ndarray:
    """Reads picking points from a CSV file: one point per line as ``x,y``, an optional header on the first line.

    Blank lines are skipped; a third column or more is an error, so a misread file is never
    silently accepted.

    Returns:
        The points, ``(n, 2)`` float64.

    Raises:
        ValueError: one line naming the file, the line and what is allowed, for a missing file, a
            folder, a line that is not two finite numbers, or fewer than 3 points.
    """
    path = Path(path)
    allowed = "allowed: one picking point per line as two finite numbers x,y, an optional header on line 1"
    if not path.exists():
        raise ValueError(f"{path}: no such file")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; allowed: a CSV file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: cannot be read as text ({error.__class__.__name__}); {allowed}") from None

    # One point per line; a first line that is not numbers is the header
    points = []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        fields = [field.strip() for field in line.split(",")]
        values = _numbers(fields)
        if values is None or len(values) != 2:
            if number == 1 and values is None:
                continue
            shown = line if len(line) <= 40 else line[:37] + "..."
            raise ValueError(f"{path} line {number}: {shown!r} is not a point; {allowed}")
        points.append(values)
    if len(points) < MIN_POINTS:
        raise ValueError(f"{path}: {len(points)} picking points; allowed: at least {MIN_POINTS}")
    return np.asarray(points, dtype=np.float64)


def _numbers(fields: list[str]) -> list[float] | None:
    """The fields as finite floats, or None where one is not."""
    try:
        values = [float(field) for field in fields]
    except ValueError:
        return None
    return values if all(math.isfinite(v) for v in values) else None


def distance_matrix(picking_points: np.ndarray, open: bool = False) -> np.ndarray:
    """Euclidean distances between picking points; with ``open``, one more row and column for the dummy node.

    Args:
        picking_points: ``(n, 2)`` coordinates.
        open: Add the zero-cost dummy node (index ``n``) that turns a closed tour into an open path.

    Returns:
        ``(n, n)`` distances, or ``(n + 1, n + 1)`` with the dummy's row and column zero.
    """
    points = np.asarray(picking_points, dtype=np.float64)
    dist = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(-1))  # (n, n)
    if open:
        dist = np.pad(dist, ((0, 1), (0, 1)))
    return dist


def tour_length(tour: np.ndarray, dist: np.ndarray) -> float:
    """Length of the closed tour ``tour`` (a permutation of ``dist``'s indices) on ``dist``."""
    tour = np.asarray(tour)
    return float(dist[tour, np.roll(tour, -1)].sum())


def route_from_tour(tour: np.ndarray, n: int, open: bool = False) -> np.ndarray:
    """The platform's visiting order of the ``n`` picking points, from a tour on the (possibly padded) matrix.

    Closed: the tour rotated to start at picking point 0. Open: the tour cut at the dummy node
    (index ``n``), so the route runs from the point after the dummy to the point before it.

    Returns:
        ``(n,)`` indices of the picking points in visiting order.
    """
    tour = np.asarray(tour, dtype=np.int64)
    start = int(np.flatnonzero(tour == (n if open else 0))[0])
    rotated = np.roll(tour, -start)
    return rotated[1:] if open else rotated


def tour_from_route(route: np.ndarray, n: int, open: bool = False) -> np.ndarray:
    """The tour on the (possibly padded) matrix of a visiting order: for ``open``, the dummy node appended."""
    route = np.asarray(route, dtype=np.int64)
    return np.append(route, n) if open else route.copy()


def route_length(route: np.ndarray, picking_points: np.ndarray, open: bool = False) -> float:
    """Length of a visiting order computed from the coordinates: a closed tour, or with ``open`` a path."""
    points = np.asarray(picking_points, dtype=np.float64)[np.asarray(route)]
    if not open:
        points = np.vstack((points, points[:1]))
    return float(np.sqrt((np.diff(points, axis=0) ** 2).sum(-1)).sum())


def navigation_time(length: float, n: int, platform_speed: float, pick_time: float = 0.0) -> float:
    """Time the platform needs for a route: driving at ``platform_speed`` plus ``pick_time`` at each of ``n`` points."""
    return length / platform_speed + n * pick_time


def is_permutation(tour: np.ndarray, size: int) -> bool:
    """Whether ``tour`` holds every index ``0..size-1`` exactly once."""
    tour = np.asarray(tour)
    return tour.shape == (size,) and bool(np.array_equal(np.sort(tour), np.arange(size)))
