"""Ground-station planning benchmark: TSP solver times and leg-planner quality.

Usage::

    .venv/bin/python benchmarks/bench_ground_station.py tsp
    .venv/bin/python benchmarks/bench_ground_station.py rrt --runs 5 --budget 1.0

``tsp``: Held-Karp / fast_tsp through :func:`ground_station.tsp.solve` at n = 8, 12, 20,
200 beside the paper's brute force at n = 8, 9 in the same run (random targets in
20 × 20 m, median of repeats). Bars (issue 5): n = 12 exact < 250 ms; n = 200 within 1 %
of the best known (here: of elkai/LKH on a mm matrix, if installed) in < 0.5 s.

``rrt-random``: 20 random free start/goal pairs (z in [0.5, 1.8] m) in the same forest
without clear discs, one planner (``--planner``): failures, first-solution times and
length / straight-line ratios.

``rrt``: the paper forest (seed 0, 200 trunks, 20 × 20 m, ≥ 1 m spacing, 1 m clear
discs at the two corners), inflation 0.3 m, corner-to-corner query (0.5, 0.5, 1) →
(19.5, 19.5, 1), for each planner: first-solution time (median / p90) and the length
after the budget + simplification against the straight line (26.87 m). Bars: first
solution median ≤ 0.25 s, length ≤ 1.03 × straight after 1 s.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time

import numpy as np

from ground_station import geometry, rrt, tsp
from ground_station.forest_gen import paper_forest

logger = logging.getLogger("bench")


def _bench_tsp(repeats: int) -> None:
    rng = np.random.default_rng(0)
    for n in (8, 9, 12, 20, 200):
        times, bf_times, gaps = [], [], []
        for _ in range(repeats):
            pts, start = rng.uniform(0, 20, (n, 2)), rng.uniform(0, 20, 2)
            t0 = time.perf_counter()
            tour = tsp.solve(pts, start)
            times.append(time.perf_counter() - t0)
            if n <= 9:
                t0 = time.perf_counter()
                bf = tsp.brute_force(pts, start)
                bf_times.append(time.perf_counter() - t0)
                gaps.append(tour.length_m / bf.length_m - 1)
            elif n == 200:
                best = _elkai_length(pts, start)
                if best is not None:
                    gaps.append(tour.length_m / best - 1)
        line = f"tsp n={n:3d} {tour.method:10s} median {1e3 * np.median(times):7.1f} ms"
        if bf_times:
            line += f" | brute force median {1e3 * np.median(bf_times):7.1f} ms"
        if gaps:
            line += f" | gap vs reference max {100 * max(gaps):+.3f} %"
        print(line)


def _elkai_length(pts: np.ndarray, start: np.ndarray) -> float | None:
    try:
        import elkai
    except ImportError:
        return None
    nodes = np.vstack([start, pts])
    d = np.rint(tsp.distance_matrix(nodes) * 1000).astype(int)
    cycle = elkai.DistanceMatrix(d.tolist()).solve_tsp(runs=10)
    order = tsp._rotate_to_start(list(cycle[:-1]) if cycle[0] == cycle[-1] else list(cycle))
    return tsp.tour_length(pts, start, order)


def _bench_rrt(runs: int, budget_s: float) -> None:
    forest = paper_forest(0, clear_xy_m=[(0.5, 0.5), (19.5, 19.5)])
    start, goal = np.array([0.5, 0.5, 1.0]), np.array([19.5, 19.5, 1.0])
    straight = float(np.linalg.norm(goal - start))
    for planner in rrt.PLANNERS:
        firsts, lengths, totals = [], [], []
        for k in range(runs):
            p = rrt.plan_path(forest, start, goal, inflation_m=0.3, time_budget_s=budget_s,
                              planner=planner, seed=k + 1)  # fmt: skip
            firsts.append(p.first_solution_s)
            lengths.append(p.length_m)
            totals.append(p.planning_s)
        print(
            f"rrt {planner:16s} runs {runs} budget {budget_s:.2f} s | first median "
            f"{np.median(firsts):.3f} s p90 {np.quantile(firsts, 0.9):.3f} s | length median "
            f"{np.median(lengths):.2f} m ({np.median(lengths) / straight:.4f} x straight, "
            f"max {max(lengths) / straight:.4f}) | call {np.median(totals):.2f} s"
        )


def _bench_rrt_random(queries: int, budget_s: float, planner: str) -> None:
    forest = paper_forest(0)
    trunks = geometry.InflatedTrunks.from_forest(forest, 0.3)
    rng = np.random.default_rng(1)

    def free_point() -> np.ndarray:
        while True:
            p = rng.uniform([0.3, 0.3, 0.5], [19.7, 19.7, 1.8])
            if not geometry.point_in_cylinders(p, trunks.centers_xy_m, trunks.radii_m,
                                          trunks.tops_m).any():  # fmt: skip
                return p

    firsts, ratios, failures = [], [], 0
    for k in range(queries):
        a, b = free_point(), free_point()
        try:
            p = rrt.plan_path(forest, a, b, inflation_m=0.3, time_budget_s=budget_s,
                              planner=planner, query=f"q{k}")  # fmt: skip
        except rrt.PlanningError as exc:
            failures += 1
            print(f"  {exc}")
            continue
        firsts.append(p.first_solution_s)
        ratios.append(p.length_m / float(np.linalg.norm(b - a)))
    print(
        f"rrt random {planner} {queries} queries budget {budget_s:.2f} s | failures {failures} | "
        f"first median {np.median(firsts):.3f} s p90 {np.quantile(firsts, 0.9):.3f} s "
        f"max {max(firsts):.3f} s | length / straight median {np.median(ratios):.4f} "
        f"max {max(ratios):.4f}"
    )


def main() -> None:
    """Entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["tsp", "rrt", "rrt-random", "all"])
    parser.add_argument("--planner", default=rrt.DEFAULT_PLANNER, choices=rrt.PLANNERS)
    parser.add_argument("--queries", type=int, default=20)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--budget", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.what in {"tsp", "all"}:
        _bench_tsp(args.repeats)
    if args.what in {"rrt", "all"}:
        _bench_rrt(args.runs, args.budget)
    if args.what in {"rrt-random", "all"}:
        _bench_rrt_random(args.queries, args.budget, args.planner)
    sys.stdout.flush()
    os._exit(0)  # skip nanobind's exit-time leak report (planning.md §1.4-9)


if __name__ == "__main__":
    main()
