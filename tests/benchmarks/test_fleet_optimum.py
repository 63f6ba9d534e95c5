"""The exact min-max split of benchmarks/fleet_optimum.py against the planner's exact DP."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from types import ModuleType

import numpy as np
import pytest

from ground_station.fleet import exact_split, route_time_s


def _instance(seed: int, n: int, m: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0.0, 10.0, size=(n + m, 2))
    cost = np.linalg.norm(xy[:, None] - xy[None], axis=2) / 0.5
    cost[:, n:] += 1.0  # a dwell at every target
    cost += rng.uniform(0.0, 0.5, size=cost.shape)  # asymmetric, like turns
    np.fill_diagonal(cost, 0.0)
    return cost


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_that_the_least_makespan_matches_the_exhaustive_split(
        seed: int, benchmark_script: Callable[[str], ModuleType]) -> None:
    opt = benchmark_script("fleet_optimum")
    n, m = 3, 7
    cost = _instance(seed, n, m)
    best = [opt.route_times(cost, n, k) for k in range(n)]
    for k in range(n):  # every subset's route time is the best order's
        for mask in (0b1, 0b1010011, (1 << m) - 1):
            members = [t for t in range(m) if mask >> t & 1]
            brute = min(route_time_s(cost, k, p, n) for p in itertools.permutations(members))
            assert best[k][mask] == pytest.approx(brute, abs=1e-9)
    assert opt.least_makespan(best, m) == pytest.approx(exact_split(cost, n).makespan_s,
                                                        abs=1e-9)


def test_that_a_split_is_feasible_exactly_from_the_least_makespan_on(
        benchmark_script: Callable[[str], ModuleType]) -> None:
    opt = benchmark_script("fleet_optimum")
    n, m = 2, 6
    best = [opt.route_times(_instance(5, n, m), n, k) for k in range(n)]
    t_star = opt.least_makespan(best, m)
    counts = opt.popcounts(m)
    assert opt.partition_feasible(best, t_star, m, counts)
    assert not opt.partition_feasible(best, t_star - 1e-6, m, counts)
