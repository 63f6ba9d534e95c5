"""Tests for the leg planner (ground_station.rrt): OMPL planning and its post-checks."""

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
from ground_station.geometry import InflatedTrunks, point_in_cylinders, polyline_length
from ground_station.rrt import PlanningError, plan_path
from protocol.forest import Bounds, Forest, Trunk
from protocol.frames import wrap_angle_rad

#: The oracle of conftest.py (fixture ``segment_clearance``).
Oracle = Callable[..., npt.NDArray[np.float64]]


# ---------------------------------------------------------------------------
# Planning
# ---------------------------------------------------------------------------


def _assert_path_ok(path: rrt.PlannedPath, forest: Forest, start: np.ndarray, goal: np.ndarray,
                    inflation_m: float, *, clearance: Oracle) -> None:  # fmt: skip
    w = path.waypoints_m
    np.testing.assert_allclose(w[0], start)
    np.testing.assert_allclose(w[-1], goal)
    assert np.linalg.norm(np.diff(w, axis=0), axis=1).max() < 2.5
    b = forest.bounds_m
    assert (w[:, 0] >= b.x_m[0]).all() and (w[:, 0] <= b.x_m[1]).all()
    assert (w[:, 1] >= b.y_m[0]).all() and (w[:, 1] <= b.y_m[1]).all()
    assert (w[:, 2] >= b.z_m[0]).all() and (w[:, 2] <= b.z_m[1]).all()
    for p, q in itertools.pairwise(w):
        assert clearance(p, q, forest).min() >= inflation_m - 1e-9
    assert path.yaw_rad.shape == (len(w),)
    assert path.length_m == pytest.approx(polyline_length(w))
    assert path.length_m >= np.linalg.norm(goal - start) - 1e-9


def _free_point(rng: np.random.Generator, trunks: InflatedTrunks, lo: np.ndarray,
                hi: np.ndarray) -> np.ndarray:  # fmt: skip
    while True:
        p = rng.uniform(lo, hi)
        if not point_in_cylinders(p, trunks.centers_xy_m, trunks.radii_m, trunks.tops_m).any():
            return p


@pytest.mark.parametrize("planner", rrt.PLANNERS)
def test_that_planned_paths_keep_exact_clearance_spacing_and_bounds(
        planner: str, segment_clearance: Oracle) -> None:
    rng = np.random.default_rng(rrt.PLANNERS.index(planner))
    for case in range(3):
        forest = generate_forest(case + 10, 60, 10.0, (0.15, 0.25), 0.9, height_m=2.0, z_max_m=2.5)
        inflation = float(rng.uniform(0.1, 0.3))
        trunks = InflatedTrunks.from_forest(forest, inflation)
        lo = np.array([0.0, 0.0, inflation])
        hi = np.array([10.0, 10.0, 2.5 - inflation])
        start, goal = _free_point(rng, trunks, lo, hi), _free_point(rng, trunks, lo, hi)
        goal_yaw = float(rng.uniform(-math.pi, math.pi))

        # A generous cap (a loaded machine) with the convergence stop keeps the test short.
        sut = plan_path(forest, start, goal, inflation_m=inflation, time_budget_s=5.0,
                        planner=planner, goal_yaw_rad=goal_yaw, query=f"case{case}",
                        convergence_checks=500)  # fmt: skip

        _assert_path_ok(sut, forest, start, goal, inflation, clearance=segment_clearance)
        assert wrap_angle_rad(sut.yaw_rad[-1] - goal_yaw) == pytest.approx(0.0, abs=1e-9)
        assert sut.planner in {planner, "direct"}
        assert 0.0 <= sut.first_solution_s <= sut.planning_s


def test_that_the_paper_forest_corner_to_corner_query_is_short_and_safe(
        segment_clearance: Oracle) -> None:
    forest = paper_forest(0, clear_xy_m=[(0.5, 0.5), (19.5, 19.5)])
    start, goal = np.array([0.5, 0.5, 1.0]), np.array([19.5, 19.5, 1.0])

    sut = plan_path(forest, start, goal, inflation_m=0.3, time_budget_s=0.5)

    _assert_path_ok(sut, forest, start, goal, 0.3, clearance=segment_clearance)
    assert sut.planner == "aorrtc"
    assert sut.first_solution_s < 0.5
    assert sut.length_m <= 1.05 * np.linalg.norm(goal - start)  # issue bar 1.03 at 1 s: benchmark


def test_that_cost_convergence_waits_for_a_solution_then_for_a_window_without_gain() -> None:
    sut = rrt.CostConvergence(window_checks=3)

    assert not any(sut.update(math.inf) for _ in range(10))  # no solution yet: never
    assert sut.update(12.0) is False  # the first solution opens the window
    assert [sut.update(12.0) for _ in range(3)] == [False, False, True]
    assert (sut.checks, sut.ref_check, sut.ref_cost) == (14, 11, 12.0)


def test_that_an_improvement_restarts_the_convergence_window() -> None:
    sut = rrt.CostConvergence(window_checks=3)
    sut.update(10.0)
    assert [sut.update(10.0) for _ in range(2)] == [False, False]

    assert sut.update(9.0) is False
    assert [sut.update(9.0) for _ in range(3)] == [False, False, True]


def test_that_gains_within_the_tolerance_do_not_restart_the_window() -> None:
    sut = rrt.CostConvergence(window_checks=3, rel_tol=0.01)
    sut.update(10.0)

    assert [sut.update(c) for c in (9.95, 9.92, 9.91)] == [False, False, True]  # < 1 % of 10
    other = rrt.CostConvergence(window_checks=3, rel_tol=0.01)
    other.update(10.0)
    gains = [other.update(c) for c in (9.95, 9.8, 9.8, 9.8, 9.8)]  # 2 %: restarts at 9.8
    assert gains == [False, False, False, False, True]


@pytest.mark.parametrize("kwargs", [{"window_checks": 0}, {"window_checks": 5, "rel_tol": -0.1},
                                    {"window_checks": 5, "rel_tol": math.nan}])
def test_that_a_bad_convergence_rule_is_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        rrt.CostConvergence(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("planner", rrt.PLANNERS)
def test_that_a_leg_stops_refining_once_it_converges_not_at_its_budget(
        planner: str, segment_clearance: Oracle) -> None:
    forest = generate_forest(11, 60, 10.0, (0.15, 0.25), 0.9, height_m=2.0, z_max_m=2.5,
                             clear_xy_m=[(0.5, 0.5), (9.5, 9.5)])
    start, goal = np.array([0.5, 0.5, 1.0]), np.array([9.5, 9.5, 1.2])

    # A budget far beyond what the window needs: only the convergence rule can end it.
    sut = plan_path(forest, start, goal, inflation_m=0.3, time_budget_s=120.0, planner=planner,
                    convergence_checks=500, convergence_rel_tol=1e-3)  # fmt: skip

    assert sut.stop == "converged"
    assert sut.checks > 500
    _assert_path_ok(sut, forest, start, goal, 0.3, clearance=segment_clearance)


def test_that_without_a_convergence_rule_the_leg_refines_for_its_budget() -> None:
    forest = generate_forest(11, 60, 10.0, (0.15, 0.25), 0.9, height_m=2.0, z_max_m=2.5,
                             clear_xy_m=[(0.5, 0.5), (9.5, 9.5)])

    sut = plan_path(forest, (0.5, 0.5, 1.0), (9.5, 9.5, 1.2), inflation_m=0.3,
                    time_budget_s=0.1)  # fmt: skip

    assert sut.stop == "time"


def test_that_a_free_straight_leg_is_answered_directly() -> None:
    forest = Forest(bounds_m=Bounds((0.0, 10.0), (0.0, 10.0), (0.0, 3.0)),
                    trunks=(Trunk(5.0, 8.0, 0.2, 2.0),))  # fmt: skip

    sut = plan_path(forest, (1, 1, 1), (9, 1, 1.5), inflation_m=0.3, time_budget_s=1.0)

    assert sut.planner == "direct"
    assert (sut.stop, sut.checks) == ("direct", 0)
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


def test_that_a_leg_over_low_trunks_flies_over_them(segment_clearance: Oracle) -> None:
    ring = tuple(Trunk(t.x_m, t.y_m, t.radius_m, 1.0) for t in _walled_forest().trunks)
    low = Forest(bounds_m=Bounds((0.0, 10.0), (0.0, 10.0), (0.0, 3.0)), trunks=ring)
    start, goal = np.array([1.0, 1.0, 1.0]), np.array([5.0, 5.0, 1.0])

    sut = plan_path(low, start, goal, inflation_m=0.2, time_budget_s=0.3)

    _assert_path_ok(sut, low, start, goal, 0.2, clearance=segment_clearance)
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
        ((1, 1, 1), (2, 2, 1), {"convergence_checks": 0}, "convergence_checks must be >= 1"),
        ((1, 1, 1), (2, 2, 1), {"convergence_rel_tol": -1e-3}, "convergence_rel_tol must be"),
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


_LEAK_SCRIPT = """
import gc, sys
from ground_station.forest_gen import paper_forest
from ground_station.rrt import PLANNERS, plan_path
f = paper_forest(0, clear_xy_m=[(0.5, 0.5), (6.0, 6.0)])
for planner in PLANNERS:
    plan_path(f, (0.5, 0.5, 1.0), (6.0, 6.0, 1.0), inflation_m=0.3, time_budget_s=0.5,
              planner=planner, seed=7, max_iterations=300)
gc.collect()
alive = [type(o).__name__ for o in gc.get_objects()
         if type(o).__name__ in ("_ExactMotionValidator", "SpaceInformation", "_Budget")]
sys.stdout.write(repr(alive))
"""


def test_that_planning_leaves_no_ompl_objects_alive() -> None:
    # Each solve's planner keeps its termination condition; a condition that reached the
    # planner back closed a cycle through C++ and leaked the planner, its tree and the space
    # information (nanobind listed them at exit).
    run = subprocess.run([sys.executable, "-c", _LEAK_SCRIPT], capture_output=True, text=True,
                         timeout=120, check=True)

    assert run.stdout == "[]"
    assert "leaked" not in run.stderr
