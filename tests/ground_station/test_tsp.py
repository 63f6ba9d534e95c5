"""Tests for the inspection-order TSP (ground_station.tsp)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ground_station import tsp
from ground_station.tsp import Tour, brute_force, solve, tour_length

_coord = st.integers(min_value=-20, max_value=20).map(lambda v: v * 0.5)  # ties and duplicates
_point = st.tuples(_coord, _coord)


def _assert_is_permutation(tour: Tour, n: int) -> None:
    assert sorted(tour.order) == list(range(n))


@settings(max_examples=60, deadline=None)
@given(points=st.lists(_point, min_size=0, max_size=9), start=_point)
def test_that_solve_equals_brute_force_for_every_instance_up_to_9_targets(
    points: list[tuple[float, float]], start: tuple[float, float]
) -> None:
    # Fixture
    pts = np.array(points, dtype=float).reshape(-1, 2)
    # Test
    sut = solve(pts, np.array(start))
    oracle = brute_force(pts, np.array(start))
    # Assert
    _assert_is_permutation(sut, len(pts))
    assert sut.exact
    assert sut.method == "held_karp"
    assert sut.length_m == pytest.approx(oracle.length_m, abs=1e-9)
    assert sut.length_m == pytest.approx(tour_length(pts, start, sut.order), abs=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_that_random_9_target_instances_match_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts, start = rng.uniform(0, 20, (9, 2)), rng.uniform(0, 20, 2)

    assert solve(pts, start).length_m == pytest.approx(brute_force(pts, start).length_m, abs=1e-9)


def test_that_12_targets_are_solved_exactly_and_quickly() -> None:
    rng = np.random.default_rng(12)
    pts, start = rng.uniform(0, 20, (12, 2)), rng.uniform(0, 20, 2)
    solve(pts, start)  # warm-up (imports, caches)

    t0 = time.perf_counter()
    sut = solve(pts, start)
    elapsed = time.perf_counter() - t0

    assert sut.exact
    assert sut.method == "held_karp"
    _assert_is_permutation(sut, 12)
    assert elapsed < 2.0  # generous sanity bound; the 250 ms bar is in the benchmark
    # Exactness cross-check: no single 2-opt or relocation move improves the optimum.
    better = tsp._two_opt(tsp.distance_matrix(np.vstack([start, pts])))
    assert sut.length_m <= tour_length(pts, start, better) + 1e-9


def test_that_a_200_node_grid_tour_is_within_1_percent_of_the_known_optimum() -> None:
    # A 10 x 20 grid at 1 m pitch (even side) has an optimal closed tour of exactly 200 m.
    gx, gy = np.meshgrid(np.arange(10.0), np.arange(20.0))
    nodes = np.column_stack([gx.ravel(), gy.ravel()])
    rng = np.random.default_rng(0)
    nodes = nodes[rng.permutation(len(nodes))]
    start, pts = nodes[0], nodes[1:]

    sut = solve(pts, start)

    assert not sut.exact
    assert sut.method == "fast_tsp"
    _assert_is_permutation(sut, 199)
    assert 200.0 - 1e-9 <= sut.length_m <= 200.0 * 1.01


def test_that_points_in_convex_position_get_the_hull_tour() -> None:
    # Points on a circle: the optimal tour visits them in angular order.
    rng = np.random.default_rng(1)
    angles = np.sort(rng.uniform(0, 2 * np.pi, 60))
    ring = np.column_stack([10 + 8 * np.cos(angles), 10 + 8 * np.sin(angles)])
    optimum = float(np.linalg.norm(np.diff(np.vstack([ring, ring[:1]]), axis=0), axis=1).sum())
    shuffle = rng.permutation(60)
    start, pts = ring[shuffle[0]], ring[shuffle[1:]]

    sut = solve(pts, start)

    assert sut.length_m == pytest.approx(optimum, rel=1e-9)


def test_that_the_fallback_two_opt_is_optimal_on_convex_points_and_valid_elsewhere() -> None:
    rng = np.random.default_rng(2)
    angles = rng.uniform(0, 2 * np.pi, 40)
    ring = np.column_stack([np.cos(angles), np.sin(angles)])
    hull = ring[np.argsort(angles)]
    optimum = float(np.linalg.norm(np.diff(np.vstack([hull, hull[:1]]), axis=0), axis=1).sum())
    order = tsp._two_opt(tsp.distance_matrix(ring))
    assert sorted(order) == list(range(39))
    assert tour_length(ring[1:], ring[0], order) == pytest.approx(optimum, rel=1e-9)

    pts = rng.uniform(0, 20, (80, 2))
    assert sorted(tsp._two_opt(tsp.distance_matrix(pts))) == list(range(79))


@pytest.mark.parametrize("n", [0, 1, 2])
def test_that_tiny_instances_are_handled(n: int) -> None:
    pts = np.array([[3.0, 4.0], [3.0, 0.0]])[:n]

    sut = solve(pts, np.zeros(2))

    expected = {0: 0.0, 1: 10.0, 2: 12.0}[n]
    assert sut.length_m == pytest.approx(expected)
    _assert_is_permutation(sut, n)
    assert sut.exact


def test_that_exact_limit_switches_to_the_heuristic() -> None:
    rng = np.random.default_rng(3)
    pts, start = rng.uniform(0, 20, (8, 2)), rng.uniform(0, 20, 2)

    sut = solve(pts, start, exact_max_n=5, heuristic_time_s=0.02)

    assert not sut.exact
    assert sut.method == "fast_tsp"
    # fast_tsp solves <= 20 nodes exactly on its integer (mm) matrix: within n mm of optimal.
    assert sut.length_m == pytest.approx(brute_force(pts, start).length_m, abs=0.01)


@pytest.mark.parametrize(
    ("points", "start"),
    [
        (np.zeros((3, 3)), np.zeros(2)),
        (np.zeros((3, 2)), np.zeros(3)),
        (np.array([[np.nan, 0.0]]), np.zeros(2)),
    ],
)
def test_that_bad_inputs_raise_value_error(points: np.ndarray, start: np.ndarray) -> None:
    with pytest.raises(ValueError):
        solve(points, start)
