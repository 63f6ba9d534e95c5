"""Tests for the leg planner and its exact geometry (ground_station.rrt)."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pytest

from ground_station import rrt
from ground_station.forest_gen import generate_forest, paper_forest
from ground_station.rrt import (
    InflatedTrunks,
    PlanningError,
    path_yaw,
    plan_path,
    point_in_cylinders,
    segment_hits_cylinder,
    segment_hits_cylinders,
    split_segments,
)
from protocol.forest import Bounds, Forest, Trunk

# ---------------------------------------------------------------------------
# Independent oracles: both functions below are convex in the segment parameter t
# (distance to a convex set, and a max of convex functions), so a golden-section
# search finds their minimum over [0, 1] to machine precision.
# ---------------------------------------------------------------------------

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def _golden_min(
    f: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]], n: int
) -> npt.NDArray[np.float64]:
    lo, hi = np.zeros(n), np.ones(n)
    for _ in range(120):
        m1 = hi - _GOLDEN * (hi - lo)
        m2 = lo + _GOLDEN * (hi - lo)
        left = f(m1) < f(m2)
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
    t = (lo + hi) / 2
    return np.minimum(np.minimum(f(t), f(np.zeros(n))), f(np.ones(n)))


def _clearance_to_trunks(a: np.ndarray, b: np.ndarray, forest: Forest) -> npt.NDArray[np.float64]:
    """Exact minimum distance from segment a-b to each solid (uninflated) trunk, m."""
    c = np.array([(t.x_m, t.y_m) for t in forest.trunks])
    r = np.array([t.radius_m for t in forest.trunks])
    h = np.array([t.height_m for t in forest.trunks])

    def dist(t: np.ndarray) -> np.ndarray:
        p = a[None, :] + t[:, None] * (b - a)[None, :]
        rho = np.linalg.norm(p[:, :2] - c, axis=1)
        dr = np.maximum(rho - r, 0.0)
        dz = np.maximum(np.maximum(p[:, 2] - h, -p[:, 2]), 0.0)
        return np.hypot(dr, dz)

    return _golden_min(dist, len(c))


def _penetration(a: np.ndarray, b: np.ndarray, c: np.ndarray, big_r: np.ndarray,
                 top: np.ndarray) -> npt.NDArray[np.float64]:  # fmt: skip
    """min over t of max(rho - R, z - top): < 0 iff the segment enters the open cylinder."""

    def f(t: np.ndarray) -> np.ndarray:
        p = a[None, :] + t[:, None] * (b - a)[None, :]
        rho = np.linalg.norm(p[:, :2] - c, axis=1)
        return np.maximum(rho - big_r, p[:, 2] - top)

    return _golden_min(f, len(c))


# ---------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------


def test_that_segment_test_matches_the_convex_oracle_on_random_cases() -> None:
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(300):
        k = 20
        c = rng.uniform(-3, 3, (k, 2))
        big_r = rng.uniform(0.1, 1.5, k)
        top = rng.uniform(0.0, 3.0, k)
        a = rng.uniform([-4, -4, 0], [4, 4, 4])
        b = a + rng.normal(0, 2, 3) * rng.choice([0.0, 1.0, 1.0, 1.0])  # some zero-length
        if rng.random() < 0.2:
            b[:2] = a[:2]  # vertical segment
        if rng.random() < 0.2:
            b[2] = a[2]  # level segment
        pen = _penetration(a, b, c, big_r, top)
        sut = segment_hits_cylinders(a, b, c, big_r, top)
        clear = np.abs(pen) > 1e-7
        np.testing.assert_array_equal(sut[clear], pen[clear] < 0)
        scalar = [segment_hits_cylinder(*a, *b, *c[i], big_r[i], top[i]) for i in range(k)]
        np.testing.assert_array_equal(np.array(scalar)[clear], sut[clear])
        checked += int(clear.sum())
    assert checked > 5000


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        ((-2, 0, 1), (2, 0, 1), True),  # straight through the axis
        ((-2, 1, 1), (2, 1, 1), False),  # tangent to the radius-1 cylinder
        ((-2, 0.999, 1), (2, 0.999, 1), True),  # just inside
        ((-2, 0, 2.5), (2, 0, 2.5), False),  # above the top (2)
        ((-2, 0, 2.5), (2, 0, 1.5), True),  # descends into the top
        ((-2, 0, 2.5), (2, 0, 1.9), False),  # descends, but past the cylinder
        ((0, 0, 3), (0, 0, 1), True),  # vertical, down the axis
        ((0.5, 0, 3), (0.5, 0, 2.0), False),  # vertical, stops at the top face
        ((0.5, 0, 1), (0.5, 0, 1), True),  # a point inside
        ((3, 3, 1), (1.5, 1.5, 1), False),  # points towards it but stops short
        ((-5, -5, 0), (5, 5, 0), True),
    ],
)
def test_that_segment_edge_cases_are_exact(
    a: tuple[float, ...], b: tuple[float, ...], expected: bool
) -> None:
    c, r, top = np.zeros((1, 2)), np.array([1.0]), np.array([2.0])

    assert bool(segment_hits_cylinders(a, b, c, r, top)[0]) is expected
    assert segment_hits_cylinder(*a, *b, 0.0, 0.0, 1.0, 2.0) is expected


def test_that_missing_the_inflated_cylinder_means_clearance_at_least_the_inflation() -> None:
    rng = np.random.default_rng(1)
    forest = generate_forest(1, 30, 10.0, (0.1, 0.3), 0.8, height_m=2.0)
    inflated = InflatedTrunks.from_forest(forest, 0.3)
    misses = 0
    for _ in range(400):
        a = rng.uniform([0, 0, 0.2], [10, 10, 3.0])
        b = a + rng.normal(0, 1.5, 3)
        hits = segment_hits_cylinders(
            a, b, inflated.centers_xy_m, inflated.radii_m, inflated.tops_m
        )
        clearance = _clearance_to_trunks(a, b, forest)
        assert (clearance[~hits] >= 0.3 - 1e-9).all()
        assert (clearance[clearance < 0.3 - 1e-9] >= 0).all()
        assert hits[clearance < 0.3 - 1e-6].all()  # every real violation is caught
        misses += int((~hits).sum())
    assert misses > 0


def test_that_point_test_uses_open_sets() -> None:
    c, r, top = np.array([[0.0, 0.0], [5.0, 5.0]]), np.array([1.0, 1.0]), np.array([2.0, 2.0])
    assert point_in_cylinders((0.5, 0, 1), c, r, top).tolist() == [True, False]
    assert point_in_cylinders((1.0, 0, 1), c, r, top).tolist() == [False, False]
    assert point_in_cylinders((0, 0, 2.0), c, r, top).tolist() == [False, False]


# ---------------------------------------------------------------------------
# Post-processing
# ---------------------------------------------------------------------------


def test_that_split_segments_keeps_points_on_the_polyline_and_spacing_below_the_step() -> None:
    w = np.array([[0, 0, 1], [9.7, 0, 1], [9.7, 2.5, 1], [9.7, 2.5, 1], [9.7, 5.0, 2.0]])

    sut = split_segments(w, 2.5)

    steps = np.linalg.norm(np.diff(sut, axis=0), axis=1)
    assert steps.max() < 2.5
    assert steps.min() > 0
    np.testing.assert_array_equal(sut[0], w[0])
    np.testing.assert_array_equal(sut[-1], w[-1])
    assert rrt.polyline_length(sut) == pytest.approx(rrt.polyline_length(w))
    for p in w:  # every original vertex survives (except the duplicate)
        assert np.min(np.linalg.norm(sut - p, axis=1)) < 1e-12
    assert len(sut) == 1 + 4 + 2 + 2  # 9.7 m -> 4 parts, 2.5 m -> 2 parts, 2.69 m -> 2 parts


def test_that_yaw_follows_the_path_and_blends_into_the_goal_yaw() -> None:
    w = np.array([[0, 0, 1], [2, 0, 1], [4, 0, 1], [4, 2, 1], [4, 4, 1], [4, 5, 1]], float)

    no_goal = path_yaw(w)
    sut = path_yaw(w, goal_yaw_rad=math.pi, blend_m=1.5)

    np.testing.assert_allclose(no_goal, [0, 0, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2])
    np.testing.assert_allclose(sut[:3], [0, 0, math.pi / 2])  # far from the goal: path heading
    assert rrt.wrap_angle(sut[-1] - math.pi) == pytest.approx(0.0, abs=1e-12)
    assert math.pi / 2 < sut[-2] < math.pi  # within 1.5 m of the goal: partly turned
    assert np.abs(np.diff(sut)).max() <= math.pi


def test_that_yaw_is_unwrapped_across_the_pi_boundary() -> None:
    w = np.array([[0, 0, 1], [-2, 0.1, 1], [-4, 0, 1], [-6, -0.1, 1]], float)

    sut = path_yaw(w)

    assert np.abs(np.diff(sut)).max() < 0.2


def test_that_a_vertical_leg_keeps_the_start_or_goal_yaw() -> None:
    w = np.array([[1, 1, 0.5], [1, 1, 1.5]])

    assert path_yaw(w, goal_yaw_rad=0.7).tolist() == pytest.approx([0.7, 0.7])
    assert path_yaw(w, start_yaw_rad=-1.0).tolist() == pytest.approx([-1.0, -1.0])


# ---------------------------------------------------------------------------
# Planning
# ---------------------------------------------------------------------------


def _assert_path_ok(path: rrt.PlannedPath, forest: Forest, start: np.ndarray, goal: np.ndarray,
                    inflation_m: float) -> None:  # fmt: skip
    w = path.waypoints_m
    np.testing.assert_allclose(w[0], start)
    np.testing.assert_allclose(w[-1], goal)
    assert np.linalg.norm(np.diff(w, axis=0), axis=1).max() < 2.5
    b = forest.bounds_m
    assert (w[:, 0] >= b.x_m[0]).all() and (w[:, 0] <= b.x_m[1]).all()
    assert (w[:, 1] >= b.y_m[0]).all() and (w[:, 1] <= b.y_m[1]).all()
    assert (w[:, 2] >= b.z_m[0]).all() and (w[:, 2] <= b.z_m[1]).all()
    for p, q in itertools.pairwise(w):
        assert _clearance_to_trunks(p, q, forest).min() >= inflation_m - 1e-9
    assert path.yaw_rad.shape == (len(w),)
    assert path.length_m == pytest.approx(rrt.polyline_length(w))
    assert path.length_m >= np.linalg.norm(goal - start) - 1e-9


def _free_point(rng: np.random.Generator, trunks: InflatedTrunks, lo: np.ndarray,
                hi: np.ndarray) -> np.ndarray:  # fmt: skip
    while True:
        p = rng.uniform(lo, hi)
        if not point_in_cylinders(p, trunks.centers_xy_m, trunks.radii_m, trunks.tops_m).any():
            return p


@pytest.mark.parametrize("planner", rrt.PLANNERS)
def test_that_planned_paths_keep_exact_clearance_spacing_and_bounds(planner: str) -> None:
    rng = np.random.default_rng(rrt.PLANNERS.index(planner))
    for case in range(3):
        forest = generate_forest(case + 10, 60, 10.0, (0.15, 0.25), 0.9, height_m=2.0, z_max_m=2.5)
        inflation = float(rng.uniform(0.1, 0.3))
        trunks = InflatedTrunks.from_forest(forest, inflation)
        lo = np.array([0.0, 0.0, inflation])
        hi = np.array([10.0, 10.0, 2.5 - inflation])
        start, goal = _free_point(rng, trunks, lo, hi), _free_point(rng, trunks, lo, hi)
        goal_yaw = float(rng.uniform(-math.pi, math.pi))

        sut = plan_path(forest, start, goal, inflation_m=inflation, time_budget_s=0.25,
                        planner=planner, goal_yaw_rad=goal_yaw, query=f"case{case}")  # fmt: skip

        _assert_path_ok(sut, forest, start, goal, inflation)
        assert rrt.wrap_angle(sut.yaw_rad[-1] - goal_yaw) == pytest.approx(0.0, abs=1e-9)
        assert sut.planner in {planner, "direct"}
        assert 0.0 <= sut.first_solution_s <= sut.planning_s


def test_that_the_paper_forest_corner_to_corner_query_is_short_and_safe() -> None:
    forest = paper_forest(0, clear_xy_m=[(0.5, 0.5), (19.5, 19.5)])
    start, goal = np.array([0.5, 0.5, 1.0]), np.array([19.5, 19.5, 1.0])

    sut = plan_path(forest, start, goal, inflation_m=0.3, time_budget_s=0.5)

    _assert_path_ok(sut, forest, start, goal, 0.3)
    assert sut.planner == "aorrtc"
    assert sut.first_solution_s < 0.5
    assert sut.length_m <= 1.05 * np.linalg.norm(goal - start)  # issue bar 1.03 at 1 s: benchmark


def test_that_a_free_straight_leg_is_answered_directly() -> None:
    forest = Forest(bounds_m=Bounds((0.0, 10.0), (0.0, 10.0), (0.0, 3.0)),
                    trunks=(Trunk(5.0, 8.0, 0.2, 2.0),))  # fmt: skip

    sut = plan_path(forest, (1, 1, 1), (9, 1, 1.5), inflation_m=0.3, time_budget_s=1.0)

    assert sut.planner == "direct"
    assert sut.planning_s < 0.5
    assert sut.length_m == pytest.approx(math.hypot(8, 0.5))
    assert len(sut.waypoints_m) == 5  # 8.02 m -> 4 parts < 2.5 m


def test_that_aorrtc_answers_a_free_query_directly_even_when_direct_is_disallowed() -> None:
    forest = Forest(bounds_m=Bounds((0.0, 10.0), (0.0, 10.0), (0.0, 3.0)), trunks=())

    sut = plan_path(forest, (1, 1, 1), (9, 9, 1), inflation_m=0.3, time_budget_s=0.2,
                    allow_direct=False)  # fmt: skip
    other = plan_path(forest, (1, 1, 1), (9, 9, 1), inflation_m=0.3, time_budget_s=0.2,
                      planner="bitstar", allow_direct=False)  # fmt: skip

    assert sut.planner == "direct"
    assert other.planner == "bitstar"
    assert other.length_m == pytest.approx(math.hypot(8, 8), rel=0.01)


def _walled_forest() -> Forest:
    # A ring of touching trunks around (5, 5), taller than the world box: the centre is
    # unreachable (with 2 m trunks the planner flies over them, as it should).
    ring = tuple(
        Trunk(5 + 1.5 * math.cos(a), 5 + 1.5 * math.sin(a), 0.3, 3.0)
        for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)
    )
    return Forest(bounds_m=Bounds((0.0, 10.0), (0.0, 10.0), (0.0, 2.5)), trunks=ring)


def test_that_a_leg_over_low_trunks_flies_over_them() -> None:
    ring = tuple(Trunk(t.x_m, t.y_m, t.radius_m, 1.0) for t in _walled_forest().trunks)
    low = Forest(bounds_m=Bounds((0.0, 10.0), (0.0, 10.0), (0.0, 3.0)), trunks=ring)
    start, goal = np.array([1.0, 1.0, 1.0]), np.array([5.0, 5.0, 1.0])

    sut = plan_path(low, start, goal, inflation_m=0.2, time_budget_s=0.3)

    _assert_path_ok(sut, low, start, goal, 0.2)
    assert sut.waypoints_m[:, 2].max() >= 1.2  # had to climb over the ring's tops


def test_that_an_impossible_leg_raises_planning_error_naming_the_query() -> None:
    with pytest.raises(PlanningError, match="'leg 3'") as info:
        plan_path(_walled_forest(), (1, 1, 1), (5, 5, 1), inflation_m=0.2, time_budget_s=0.2,
                  planner="informed_rrtstar", query="leg 3")  # fmt: skip
    assert info.value.query == "leg 3"
    assert "no collision-free path" in str(info.value)


@pytest.mark.parametrize(
    ("start", "goal", "kwargs", "fragment"),
    [
        ((6.5, 5, 1), (1, 1, 1), {}, "start [6.5, 5.0, 1.0] is inside inflated trunk[0]"),
        ((1, 1, 1), (11, 1, 1), {}, "goal [11.0, 1.0, 1.0] is outside the workspace"),
        ((1, 1, 0.1), (2, 2, 1), {}, "start [1.0, 1.0, 0.1] is outside the workspace"),
        ((1, 1, 1), (2, 2, 1), {"planner": "rrt"}, "unknown planner"),
        ((1, 1, 1), (2, 2, 1), {"planner": "informed_rrtstar", "range_m": 3.0}, "<= 2.5"),
        ((1, 1, 1), (2, 2, 1), {"time_budget_s": 0.0}, "time_budget_s"),
        ((1, 1, np.nan), (2, 2, 1), {}, "finite"),
        ((1, 1, 1), (2, 2, 1), {"seed": 0}, "seed must be >= 1"),
    ],
)
def test_that_bad_queries_raise_planning_error(
    start: tuple[float, ...], goal: tuple[float, ...], kwargs: dict[str, object], fragment: str
) -> None:
    args: dict[str, object] = {"inflation_m": 0.2, "time_budget_s": 0.1, "query": "q"}
    args.update(kwargs)
    with pytest.raises(PlanningError) as info:
        plan_path(_walled_forest(), start, goal, **args)  # type: ignore[arg-type]
    assert fragment in str(info.value)
    assert "'q'" in str(info.value)


_DETERMINISM_SCRIPT = """
import os, sys
from ground_station.forest_gen import paper_forest
from ground_station.rrt import plan_path
f = paper_forest(0, clear_xy_m=[(0.5, 0.5), (19.5, 19.5)])
p = plan_path(f, (0.5, 0.5, 1.0), (19.5, 19.5, 1.0), inflation_m=0.3, time_budget_s=30.0,
              planner="informed_rrtstar", seed=7, max_iterations=4000)
sys.stdout.write(repr(p.waypoints_m.round(12).tolist()))
sys.stdout.flush()
os._exit(0)
"""


def test_that_a_seeded_iteration_bounded_run_is_reproducible_across_processes() -> None:
    command = [sys.executable, "-c", _DETERMINISM_SCRIPT]
    runs = [
        subprocess.run(command, capture_output=True, text=True, timeout=120, check=True).stdout
        for _ in range(2)
    ]
    assert runs[0] == runs[1]
    assert len(runs[0]) > 20
