"""Inspection-target ordering: the paper's TSP, a closed tour from and back to the vehicle.

The problem is 2-D Euclidean in the world ENU frame (z and yaw ignored): node 0 is the
vehicle's position, nodes 1..n the targets; the tour starts and ends at node 0.

Solver choice (automatic, reported in :attr:`Tour.method`):

* ``n <= HELD_KARP_MAX_N`` (16): exact Held-Karp dynamic programme, vectorised with
  numpy over whole subset layers (``O(2^n n^2)`` work, ``n^2`` Python iterations), in
  float64, so the tour is optimal for the real distances (``exact=True``).
* larger ``n``: ``fast_tsp.find_tour`` (an Or-opt/2-opt local search with
  perturbation; planning.md §4.2 found it next to the best-known tour at n = 200) on an
  integer distance matrix scaled to fit ``uint16``; ``exact=False``. If ``fast_tsp`` is
  not installed, a numpy 2-opt from a nearest-neighbour tour is used instead (a few per
  cent worse; a warning is logged).

Timings (``benchmarks/bench_ground_station.py tsp``) are in the README's Planning table.
"""

from __future__ import annotations

import functools
import itertools
import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

logger = logging.getLogger(__name__)

#: Largest target count solved by exact Held-Karp: its time and its 2^n × n float64 table
#: (8 MiB at n = 16) more than double with every target beyond.
HELD_KARP_MAX_N = 16
#: Time budget of the heuristic for larger instances, s.
DEFAULT_HEURISTIC_TIME_S = 0.1
_UINT16_SAFE = 60_000


@dataclass(frozen=True, slots=True)
class Tour:
    """A closed tour from the start through every target and back.

    Attributes:
        order: Indices into ``points_xy`` in visiting order (the start excluded).
        length_m: Length of the closed tour start → targets → start, m.
        exact: True when the tour is proven optimal (exact solver).
        method: Which solver produced it (``"held_karp"``, ``"fast_tsp"``, ...).
    """

    order: tuple[int, ...]
    length_m: float
    exact: bool
    method: str


def distance_matrix(nodes_xy: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Pairwise Euclidean distances of an (m, 2) array of points, m."""
    p = np.asarray(nodes_xy, dtype=np.float64)
    return np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=-1))


def tour_length(points_xy: npt.ArrayLike, start_xy: npt.ArrayLike, order: tuple[int, ...]) -> float:
    """Length of the closed tour ``start → points[order] → start``, m."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    start = np.asarray(start_xy, dtype=np.float64).reshape(2)
    path = np.vstack([start, pts[list(order)], start]) if order else np.vstack([start, start])
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def solve(
    points_xy: npt.ArrayLike,
    start_xy: npt.ArrayLike,
    *,
    heuristic_time_s: float = DEFAULT_HEURISTIC_TIME_S,
    exact_max_n: int = HELD_KARP_MAX_N,
) -> Tour:
    """Order the targets: shortest closed tour from ``start_xy`` through all of them.

    Args:
        points_xy: (n, 2) target positions (x, y), world ENU, m.
        start_xy: (2,) vehicle position (x, y), world ENU, m; the tour starts and ends here.
        heuristic_time_s: Time budget of the heuristic when ``n > exact_max_n``, s.
        exact_max_n: Largest n solved exactly (Held-Karp; memory and time grow as 2^n).

    Returns:
        The tour (order, closed length, exactness, method).

    Raises:
        ValueError: Wrong shapes or non-finite coordinates.
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    if pts.size == 0:
        pts = pts.reshape(0, 2)
    start = np.asarray(start_xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points_xy must have shape (n, 2), got {pts.shape}")
    if start.shape != (2,):
        raise ValueError(f"start_xy must have shape (2,), got {start.shape}")
    if not (np.isfinite(pts).all() and np.isfinite(start).all()):
        raise ValueError("points_xy and start_xy must be finite")
    if exact_max_n > 20:
        raise ValueError(f"exact_max_n must be <= 20 (2^n memory), got {exact_max_n}")

    n = len(pts)
    dist = distance_matrix(np.vstack([start, pts]))
    if n <= exact_max_n:
        order = _held_karp(dist)
        method, exact = "held_karp", True
    else:
        order, method = _heuristic(dist, heuristic_time_s)
        exact = False
    length = tour_length(pts, start, order)
    logger.debug("tsp n=%d: %s, %.3f m", n, method, length)
    return Tour(order=order, length_m=length, exact=exact, method=method)


def _held_karp(dist: npt.NDArray[np.float64]) -> tuple[int, ...]:
    """Exact closed tour from node 0 over all nodes of ``dist``; returns targets 0-based.

    ``cost[S, j]``: shortest path from node 0 through the target set ``S`` (bit k is
    target k, node k + 1), ending at target j ∈ S. Layers of equal popcount are filled
    with one vectorised min per end target j.
    """
    n = dist.shape[0] - 1
    if n <= 1:
        return tuple(range(n))
    d = dist[1:, 1:]  # target-to-target
    d0 = dist[0, 1:]  # start-to-target
    full = 1 << n
    cost = np.full((full, n), np.inf)
    parent = np.full((full, n), -1, dtype=np.int8)
    singles = 1 << np.arange(n)
    cost[singles, np.arange(n)] = d0

    masks = np.arange(full, dtype=np.int64)
    popcount = np.zeros(full, dtype=np.int64)
    for k in range(n):
        popcount += (masks >> k) & 1
    for size in range(2, n + 1):
        layer = masks[popcount == size]
        for j in range(n):
            with_j = layer[(layer >> j) & 1 == 1]
            prev = with_j ^ (1 << j)
            cand = cost[prev] + d[:, j]  # (m, n): come from target i to j
            best = np.argmin(cand, axis=1)
            cost[with_j, j] = cand[np.arange(len(with_j)), best]
            parent[with_j, j] = best

    last = int(np.argmin(cost[full - 1] + d0))
    order = [last]
    mask = full - 1
    while True:
        p = int(parent[mask, order[-1]])
        mask ^= 1 << order[-1]
        if p < 0:
            break
        order.append(p)
    order.reverse()
    return tuple(order)


def _heuristic(dist: npt.NDArray[np.float64], time_s: float) -> tuple[tuple[int, ...], str]:
    try:
        import fast_tsp
    except ImportError:  # pragma: no cover - depends on the environment
        logger.warning("fast_tsp is not installed: falling back to numpy 2-opt (weaker tours)")
        return _two_opt(dist), "nearest_neighbour+2opt"
    scale = _UINT16_SAFE / max(float(dist.max()), 1e-9)
    scale = min(scale, 1000.0)  # millimetres at most: finer adds nothing
    int_dist = np.rint(dist * scale).astype(np.int64).tolist()
    cycle = fast_tsp.find_tour(int_dist, duration_seconds=float(time_s))
    return _rotate_to_start(cycle), "fast_tsp"


def _rotate_to_start(cycle: list[int]) -> tuple[int, ...]:
    """Turn a node cycle (any rotation) into a target order starting after node 0."""
    i = cycle.index(0)
    nodes = cycle[i + 1 :] + cycle[:i]
    return tuple(int(v) - 1 for v in nodes)


def _two_opt(dist: npt.NDArray[np.float64]) -> tuple[int, ...]:
    """Nearest-neighbour tour from node 0, improved by first-improvement 2-opt."""
    m = dist.shape[0]
    unvisited = set(range(1, m))
    tour = [0]
    while unvisited:
        last = tour[-1]
        nxt = min(unvisited, key=lambda v: dist[last, v])
        tour.append(nxt)
        unvisited.remove(nxt)
    t = np.array([*tour, 0])
    improved = True
    while improved:
        improved = False
        for i in range(1, m - 1):
            a, b = t[i - 1], t[i]
            c, d = t[i + 1 : m], t[i + 2 : m + 1]
            gain = dist[a, b] + dist[c, d] - dist[a, c] - dist[b, d]
            k = int(np.argmax(gain))
            if gain[k] > 1e-12:
                j = i + 1 + k
                t[i : j + 1] = t[i : j + 1][::-1].copy()
                improved = True
    return tuple(int(v) - 1 for v in t[1:-1])


@functools.cache
def _permutations(n: int) -> npt.NDArray[np.int64]:
    """All orders of nodes 1..n, one per row (cached: n = 9 is 362,880 rows)."""
    return np.array(list(itertools.permutations(range(1, n + 1))), dtype=np.int64)


def brute_force(points_xy: npt.ArrayLike, start_xy: npt.ArrayLike) -> Tour:
    """Exhaustive search over all n! orders (the paper's method); a test oracle, n <= 10.

    Args:
        points_xy: (n, 2) targets, world ENU, m.
        start_xy: (2,) start, world ENU, m.

    Returns:
        An optimal tour (``method="brute_force"``).
    """
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    n = len(pts)
    if n > 10:
        raise ValueError(f"brute force is for n <= 10, got {n}")
    if n == 0:
        return Tour(order=(), length_m=0.0, exact=True, method="brute_force")
    dist = distance_matrix(np.vstack([np.asarray(start_xy, dtype=np.float64), pts]))
    perms = _permutations(n)
    lengths = dist[0, perms[:, 0]] + dist[perms[:, -1], 0]
    if n > 1:
        lengths = lengths + dist[perms[:, :-1], perms[:, 1:]].sum(axis=1)
    best = int(np.argmin(lengths))
    order = tuple(int(v) - 1 for v in perms[best])
    return Tour(order=order, length_m=float(lengths[best]), exact=True, method="brute_force")
