"""The proven least makespan of a fleet mission's split, against the one the planner ships.

`canopy plan` splits a fleet mission's targets with OR-Tools beyond
``ground_station.fleet.EXACT_MAX_TARGETS`` (8) targets: not proven optimal. This script plans
*every* pair of nodes (each vehicle's start and every target) with the fleet's own leg planner
and cost model (``ground_station.fleet._LegBook``: the nominal reference time of the planned
leg plus the dwell), then solves the min-max split exactly on that complete matrix:

1. Held-Karp per vehicle, vectorised over the subsets of one size at a time (numpy): the least
   closed route time ``best_k[S]`` from vehicle k's start through every target subset S.
2. The least makespan T*: the smallest value ``best_k[S]`` takes for which the targets can be
   partitioned into one subset per vehicle with ``best_k[S_k] ≤ T``, found by bisection over
   those values; each feasibility check is a chain of subset convolutions (the ranked zeta /
   Möbius transform, O(2^M M²) per vehicle) of the per-vehicle indicator sets.

``ground_station.fleet.exact_split`` computes the same optimum but refuses more than 14
targets (pure Python, with a 3^M partition DP and the routes' orders); fleet-forest has 16,
so the values alone are computed here, vectorised, and the tests check that both give the
same makespan where both apply.

It prints T*, the planner's split on the same run (``plan_fleet``), the single vehicle's
optimum from vehicle 1's start on the same matrix (a lower bound on the one-vehicle baseline,
which ``plan_fleet`` plans without the other starts' columns) and the ratios; then the same two
optima for an *ideal* reference that flies every planned path at the cruise speed throughout
(no acceleration, turn or corner time: length / speed plus the dwell), the ratio a smoother
reference could approach at best on these paths. Everything is on
the nominal reference (no flight); the leg planner is seeded, but OMPL's timing makes the legs
differ slightly between runs.

    python benchmarks/fleet_optimum.py [--mission canopy/scenarios/fleet-forest.toml] [--json F]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ground_station import fleet as fl
from ground_station.mission import load_mission

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

DEFAULT_MISSION = Path(__file__).resolve().parents[1] / "canopy" / "scenarios" / \
    "fleet-forest.toml"
MAX_TARGETS = 18
"""Largest target count solved here (memory: 2^M × M floats per vehicle)."""


def popcounts(m: int) -> IntArray:
    """Bits set in each of the 2^m masks."""
    counts = np.zeros(1 << m, dtype=np.int64)
    for i in range(m):
        counts[1 << i:1 << (i + 1)] = counts[:1 << i] + 1
    return counts


def route_times(cost: FloatArray, n_vehicles: int, vehicle: int, *,
                closed: bool = True) -> FloatArray:
    """``best[S]``: the least time from ``vehicle``'s start through every target in mask S
    (and back when ``closed``), s; ``best[0] = 0``.

    ``cost`` is the fleet's matrix: node k < N vehicle k's start, node N + i target i.
    """
    m = cost.shape[0] - n_vehicles
    if m > MAX_TARGETS:
        raise ValueError(f"at most {MAX_TARGETS} targets, got {m}")
    full = 1 << m
    tt = cost[n_vehicles:, n_vehicles:]
    counts = popcounts(m)
    bits = (np.arange(full)[:, None] >> np.arange(m)[None, :]) & 1  # (2^m, m)
    # dp[S, j]: least time from the start through S, ending at j ∈ S.
    dp = np.full((full, m), np.inf)
    for j in range(m):
        dp[1 << j, j] = cost[vehicle, n_vehicles + j]
    for size in range(2, m + 1):
        masks = np.flatnonzero(counts == size)
        for j in range(m):
            has = masks[bits[masks, j] == 1]
            prev = has ^ (1 << j)  # S without j; its ends are the other members of S
            dp[has, j] = np.min(dp[prev] + tt[:, j][None, :], axis=1)
    back = cost[n_vehicles:, vehicle] if closed else np.zeros(m)
    best = np.min(dp + back[None, :], axis=1)
    best[0] = 0.0
    return best


def _zeta(ranked: IntArray, m: int) -> IntArray:
    """Ranked zeta transform over the subsets (sum over T ⊆ S), in place, shape (m+1, 2^m)."""
    for i in range(m):
        view = ranked.reshape(m + 1, -1, 2, 1 << i)
        view[:, :, 1, :] += view[:, :, 0, :]
    return ranked


def _mobius(ranked: IntArray, m: int) -> IntArray:
    """Inverse of :func:`_zeta`, in place."""
    for i in range(m):
        view = ranked.reshape(m + 1, -1, 2, 1 << i)
        view[:, :, 1, :] -= view[:, :, 0, :]
    return ranked


def disjoint_union(a: npt.NDArray[np.bool_], b: npt.NDArray[np.bool_], m: int,
                   counts: IntArray) -> npt.NDArray[np.bool_]:
    """``out[S]``: S splits into disjoint T ∪ (S \\ T) with ``a[T]`` and ``b[S \\ T]``
    (subset convolution in the (or, and) semiring, by ranked transforms)."""
    def ranked(x: npt.NDArray[np.bool_]) -> IntArray:
        r = np.zeros((m + 1, 1 << m), dtype=np.int64)
        r[counts, np.arange(1 << m)] = x.astype(np.int64)
        return _zeta(r, m)

    fa, fb = ranked(a), ranked(b)
    h = np.zeros_like(fa)
    for k in range(m + 1):
        h[k] = np.einsum("is,is->s", fa[:k + 1], fb[k::-1])
    h = _mobius(h, m)
    return h[counts, np.arange(1 << m)] > 0


def partition_feasible(best: list[FloatArray], limit_s: float, m: int,
                       counts: IntArray) -> bool:
    """Whether the targets split into one subset per vehicle, each route ≤ ``limit_s``."""
    reach = best[0] <= limit_s
    for b in best[1:]:
        reach = disjoint_union(reach, b <= limit_s, m, counts)
    return bool(reach[-1])


def least_makespan(best: list[FloatArray], m: int) -> float:
    """The least makespan T* over every split (bisection over the route times), s."""
    counts = popcounts(m)
    values = np.unique(np.concatenate([b[np.isfinite(b)] for b in best]))
    lo, hi = 0, len(values) - 1  # values[hi] is feasible (the longest single route)
    if not partition_feasible(best, float(values[hi]), m, counts):
        raise ValueError("no split covers every target")
    while lo < hi:
        mid = (lo + hi) // 2
        if partition_feasible(best, float(values[mid]), m, counts):
            hi = mid
        else:
            lo = mid + 1
    return float(values[lo])


def full_matrix(mission_path: Path, options: fl.FleetOptions
                ) -> tuple[FloatArray, FloatArray, int, float]:
    """Every pair planned: (the fleet's cost matrix; the same legs at the cruise speed with no
    acceleration, turn or corner time — only length / speed plus the dwell; N; planning wall
    time s)."""
    mission = load_mission(mission_path)
    task, poses = fl._targets(mission)
    n = mission.vehicles
    nodes = [fl._Node(np.array([s.xy_m[0], s.xy_m[1], options.takeoff_alt_m]), s.yaw_enu_rad,
                      0.0) for s in mission.start_poses]
    nodes += [fl._Node(np.array(p.pos_world_m, dtype=float), p.yaw_enu_rad, task.dwell_s)
              for p in poses]
    book = fl._LegBook(mission, nodes, n, options)
    started = time.perf_counter()
    ideal = np.zeros_like(book.cost)
    for a in range(len(nodes)):
        for b in range(a + 1, len(nodes)):
            if b >= n:
                book.plan(a, b)
                flight_s = book.paths[(a, b)].length_m / mission.cruise_speed_m_s
                ideal[a, b] = flight_s + nodes[b].dwell_s
                ideal[b, a] = flight_s + nodes[a].dwell_s
    return book.cost.copy(), ideal, n, time.perf_counter() - started


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", type=Path, default=DEFAULT_MISSION)
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    options = fl.FleetOptions()
    cost, ideal, n, planning_s = full_matrix(args.mission, options)
    m = cost.shape[0] - n
    started = time.perf_counter()
    best = [route_times(cost, n, k) for k in range(n)]
    optimum = least_makespan(best, m)
    solve_s = time.perf_counter() - started
    single = float(best[0][-1])
    ideal_best = [route_times(ideal, n, k) for k in range(n)]
    ideal_optimum = least_makespan(ideal_best, m)
    ideal_single = float(ideal_best[0][-1])
    shipped = fl.plan_fleet(load_mission(args.mission), options)
    shipped_split = max(fl.route_time_s(cost, k, r, n) for k, r in enumerate(shipped.split.routes))
    out = {
        "mission": str(args.mission), "vehicles": n, "targets": m,
        "pairs_planned_s": round(planning_s, 2), "exact_solve_s": round(solve_s, 2),
        "optimum_makespan_s": round(optimum, 3),
        "shipped_split_on_this_matrix_s": round(shipped_split, 3),
        "shipped_split_gap": round(shipped_split / optimum - 1.0, 4),
        "shipped_makespan_s": round(shipped.makespan_s, 3),
        "shipped_baseline_s": shipped.baseline_makespan_s,
        "shipped_ratio": shipped.makespan_ratio,
        "single_vehicle_optimum_s": round(single, 3),
        "optimum_over_shipped_baseline": (round(optimum / shipped.baseline_makespan_s, 4)
                                          if shipped.baseline_makespan_s else None),
        "optimum_over_single_optimum": round(optimum / single, 4),
        "ideal_optimum_makespan_s": round(ideal_optimum, 3),
        "ideal_single_vehicle_optimum_s": round(ideal_single, 3),
        "ideal_optimum_over_single_optimum": round(ideal_optimum / ideal_single, 4),
    }
    for key, value in out.items():
        print(f"{key:34s} {value}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
