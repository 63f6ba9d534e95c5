"""Collision-free legs among tree trunks: the OMPL planners and their post-processing.

Workspace: the forest's x/y bounds times a flight band ``z_range_m`` (default: the
forest's z bounds shrunk by ``inflation_m`` at the ground and the top), world ENU, m.

Obstacles and collision checks: the exact geometry of :mod:`ground_station.geometry`
(trunks inflated by ``inflation_m``, analytic segment-vs-cylinder tests). OMPL gets it as a
Python ``MotionValidator`` (one call per edge; its ``GridChecker`` picks candidate trunks)
and a point test as the state validity checker.

Pipeline of :func:`plan_path`: direct segment if it is free (see the AORRTC note below)
→ OMPL planner until its best cost stops improving (:class:`CostConvergence`, when
``convergence_checks`` is given) or ``time_budget_s`` is spent
→ ``PathSimplifier.simplifyMax`` → every segment re-verified with the vectorised exact
test and the bounds → each segment split into equal parts shorter than ``max_step_m``
(default :data:`MAX_STEP_M`)
→ yaw along the local path direction, blended into ``goal_yaw_rad`` over the last
``yaw_blend_m`` of path.

Planner choice (``planner=``): ``"aorrtc"`` (default), ``"informed_rrtstar"`` (the
paper's; range 1.5 m by default, must be ≤ 2.5 m), ``"bitstar"``. AORRTC is the default
because planning.md §3.2 (paper forest, corner-to-corner query, exact validator) found its
first solution about as quick as BIT*'s, well ahead of informed RRT*, and its path after
the budget the shortest of the three. This module's own numbers
(``benchmarks/bench_ground_station.py rrt`` and ``rrt-random``) are in the README's
Planning tables.

OMPL 2.0.1 facts honoured here (planning.md §1.4): ``solve`` takes a float or a
termination condition; the first-solution time is found by polling ``bestCost()``
from a Python termination condition (the bindings have no
``CostConvergenceTerminationCondition`` and take no intermediate-solution callback from
Python, so :class:`CostConvergence` polls ``bestCost()`` too); ``RNG.setSeed`` only works
before the first planner of the process (:func:`seed_ompl`); ``solve`` holds the GIL, so a
caller that must stay responsive plans in a worker process. Observed here: **AORRTC never
returns when the straight start-goal segment is free** (its informed set collapses to a
line), so such queries are answered directly without OMPL.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ground_station.geometry import (
    GridChecker,
    InflatedTrunks,
    path_is_free,
    path_yaw,
    point_in_cylinders,
    polyline_length,
    split_segments,
)
from protocol.forest import Forest

logger = logging.getLogger(__name__)

#: Planner names accepted by :func:`plan_path`.
PLANNERS = ("aorrtc", "informed_rrtstar", "bitstar")
DEFAULT_PLANNER = "aorrtc"
#: Largest distance between consecutive returned waypoints (strict), m.
MAX_STEP_M = 2.5
#: Largest OMPL edge length allowed for the RRT* family (the paper's range bound), m.
MAX_RANGE_M = 2.5
DEFAULT_IRRT_RANGE_M = 1.5
#: Why a leg's refinement ended (:attr:`PlannedPath.stop`).
STOP_REASONS = ("direct", "converged", "cost_target", "iterations", "time", "returned")


@dataclass
class _OmplProcessState:
    """What this process did to OMPL's global RNG (it can be seeded only once, first)."""

    seeded: bool = False
    planner_created: bool = False


_OMPL = _OmplProcessState()


class PlanningError(RuntimeError):
    """A leg that cannot be planned (invalid start/goal, no path within the budget, ...).

    Attributes:
        query: The name of the leg (as given to :func:`plan_path`).
    """

    def __init__(self, query: str, reason: str) -> None:
        self.query = query
        super().__init__(f"planning {query!r} failed: {reason}")


@dataclass(frozen=True, slots=True, eq=False)
class PlannedPath:
    """A planned, post-processed leg.

    Attributes:
        waypoints_m: (N, 3) positions, world ENU, m; first = start, last = goal; each
            consecutive pair closer than ``max_step_m``.
        yaw_rad: (N,) heading (ENU yaw, counter-clockwise from +x), unwrapped, rad.
        length_m: Length of the polyline, m.
        planning_s: Wall time of the whole call (planning + post-processing), s.
        first_solution_s: Time from the start of ``solve`` to the first solution, s
            (0 for a direct segment).
        planner: Which planner produced it (``"direct"`` when the segment was free).
        raw_length_m: Length of the planner's path before simplification, m.
        stop: Why the planner stopped refining, one of :data:`STOP_REASONS`:
            ``"converged"`` (no improvement over the convergence window),
            ``"cost_target"`` (``good_enough_ratio`` reached), ``"iterations"``,
            ``"time"`` (the budget), ``"returned"`` (the planner ended by itself),
            ``"direct"`` (no planner ran).
        checks: How many times the planner evaluated its termination condition
            (about once per planner iteration; 0 for a direct segment).
        query: The leg's name.
    """

    waypoints_m: npt.NDArray[np.float64]
    yaw_rad: npt.NDArray[np.float64]
    length_m: float
    planning_s: float
    first_solution_s: float
    planner: str
    raw_length_m: float
    stop: str
    checks: int
    query: str = "leg"


# ---------------------------------------------------------------------------
# OMPL
# ---------------------------------------------------------------------------


def seed_ompl(seed: int) -> bool:
    """Seed OMPL's global RNG; works only before the process's first planner.

    Args:
        seed: The seed, >= 1 (OMPL replaces 0 by 1).

    Returns:
        True if the seed took effect; False (and a warning) if planning already began
        in this process (OMPL would ignore it for determinism).
    """
    if seed < 1:
        raise ValueError(f"OMPL seeds must be >= 1, got {seed}")
    if _OMPL.planner_created or _OMPL.seeded:
        logger.warning("OMPL RNG already started: seed %d not applied (use a fresh process)", seed)
        return False
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)
    ou.RNG.setSeed(int(seed))
    _OMPL.seeded = True
    return True


@dataclass
class CostConvergence:
    """Stop rule for an anytime planner: its best cost has stopped improving.

    Fed the planner's best cost at every check (:meth:`update`), it reports convergence
    once a solution exists and the last ``window_checks`` checks brought no improvement
    larger than ``rel_tol`` of the best cost: a gain of at most that fraction does not
    restart the window. Counting checks instead of seconds makes the stop a function of the
    planner's own progress (a seeded run stops at the same iteration however loaded the
    machine is).

    Attributes:
        window_checks: Length of the window, in checks (calls of the termination
            condition; OMPL's planners evaluate it about once per iteration), >= 1.
        rel_tol: Smallest relative cost decrease that counts as an improvement
            (dimensionless, >= 0; 0: any decrease counts).
        checks: Checks seen so far.
        ref_cost: The cost of the last counted improvement (inf before a solution), in
            the objective's unit (m for path length).
        ref_check: The check at which it came.
    """

    window_checks: int
    rel_tol: float = 0.0
    checks: int = 0
    ref_cost: float = math.inf
    ref_check: int = 0

    def __post_init__(self) -> None:
        if self.window_checks < 1:
            raise ValueError(f"window_checks must be >= 1, got {self.window_checks}")
        if not self.rel_tol >= 0.0:
            raise ValueError(f"rel_tol must be >= 0, got {self.rel_tol}")

    def update(self, cost: float) -> bool:
        """Record one check with best cost ``cost``; True once converged."""
        self.checks += 1
        if cost < self.ref_cost * (1.0 - self.rel_tol):
            self.ref_cost, self.ref_check = cost, self.checks
        return math.isfinite(self.ref_cost) and self.checks - self.ref_check >= self.window_checks


def _no_cost() -> float:
    return math.inf


@dataclass
class _Budget:
    """The termination condition of one ``solve`` (sticky: once true, it stays true)."""

    t0: float
    deadline: float
    first_s: float | None = None
    cost_target: float = -math.inf
    best: Callable[[], float] = field(default=_no_cost)
    max_iterations: int | None = None
    iterations: Callable[[], int] | None = None
    convergence: CostConvergence | None = None
    checks: int = 0
    reason: str | None = None

    def stop(self) -> bool:
        if self.reason is not None:
            return True
        self.checks += 1
        now = time.perf_counter()
        cost = self.best()
        if self.first_s is None and math.isfinite(cost):
            self.first_s = now - self.t0
        converged = self.convergence is not None and self.convergence.update(cost)
        if cost <= self.cost_target:
            self.reason = "cost_target"
        elif converged:
            self.reason = "converged"
        elif self.max_iterations is not None and self.iterations is not None:
            if self.iterations() >= self.max_iterations:
                self.reason = "iterations"
        elif now >= self.deadline:
            self.reason = "time"
        return self.reason is not None

    def detach(self) -> None:
        """Drop the references to the planner (``best``, ``iterations``).

        AORRTC keeps the termination condition, which holds :meth:`stop`, so a budget that
        still reached the planner would close a cycle through C++ that Python's collector
        cannot see: every solve's planner, tree and space information leaked (~0.25 MB a
        forest leg, and nanobind's leak report at exit).
        """
        self.best = _no_cost
        self.iterations = None


def plan_path(
    forest: Forest,
    start_m: npt.ArrayLike,
    goal_m: npt.ArrayLike,
    *,
    inflation_m: float,
    time_budget_s: float,
    planner: str = DEFAULT_PLANNER,
    seed: int | None = None,
    goal_yaw_rad: float | None = None,
    start_yaw_rad: float | None = None,
    range_m: float | None = None,
    z_range_m: tuple[float, float] | None = None,
    max_step_m: float = MAX_STEP_M,
    yaw_blend_m: float = 2.0,
    good_enough_ratio: float | None = None,
    max_iterations: int | None = None,
    convergence_checks: int | None = None,
    convergence_rel_tol: float = 0.0,
    simplify: bool = True,
    allow_direct: bool = True,
    query: str = "leg",
) -> PlannedPath:
    """Plan a collision-free leg from ``start_m`` to ``goal_m`` in the forest.

    Args:
        forest: The forest (world ENU, m).
        start_m: (3,) start position, world ENU, m.
        goal_m: (3,) goal position, world ENU, m.
        inflation_m: Safety margin added to every trunk's radius and height, m.
        time_budget_s: Wall-clock budget of the OMPL ``solve``, s (soft: planners
            overrun it slightly); with ``convergence_checks``, the cap.
        planner: One of :data:`PLANNERS`.
        seed: OMPL RNG seed (>= 1); effective only for the process's first planner
            (:func:`seed_ompl`). Reproducible runs also need a stop that counts
            iterations rather than seconds: ``convergence_checks`` (any planner, when it
            fires before the budget) or ``max_iterations`` (informed_rrtstar, bitstar).
        goal_yaw_rad: Heading wanted at the goal (ENU rad); None: keep the path heading.
        start_yaw_rad: Heading before any horizontal motion (ENU rad).
        range_m: OMPL edge length (RRT* family / AORRTC), m; ≤ 2.5 for
            ``informed_rrtstar`` (default 1.5); AORRTC and BIT* defaults otherwise.
        z_range_m: Flight band (min, max) z, m; default forest z bounds shrunk by
            ``inflation_m`` at both ends.
        max_step_m: Consecutive returned waypoints are closer than this, m.
        yaw_blend_m: Path length over which the heading turns into ``goal_yaw_rad``, m.
        good_enough_ratio: Stop early once the best cost is ≤ ratio × straight line.
        max_iterations: Stop after this many iterations (RRT* family and BIT*; makes
            seeded runs reproducible); ignored by AORRTC.
        convergence_checks: Stop once the best cost has not improved for this many checks
            of the termination condition (about one per iteration; :class:`CostConvergence`);
            None: refine for the whole budget. A seeded run that converges before the
            budget is reproducible whatever the machine's speed (every planner).
        convergence_rel_tol: Relative cost decrease below which a gain does not restart
            the convergence window (dimensionless, >= 0).
        simplify: Run ``PathSimplifier.simplifyMax`` on the solution.
        allow_direct: Return the straight segment without OMPL when it is free
            (always done for AORRTC, which does not return on such a query).
        query: The leg's name, used in errors and logs.

    Returns:
        The post-processed path.

    Raises:
        PlanningError: Bad arguments, start/goal outside the workspace or inside an
            inflated trunk, no exact solution in the budget, or a post-check failure.
    """
    t_call = time.perf_counter()
    start = np.asarray(start_m, dtype=np.float64).reshape(-1)
    goal = np.asarray(goal_m, dtype=np.float64).reshape(-1)
    if start.shape != (3,) or goal.shape != (3,):
        shapes = f"{start.shape}, {goal.shape}"
        raise PlanningError(query, f"start and goal must be 3-vectors, got {shapes}")
    if not (np.isfinite(start).all() and np.isfinite(goal).all()):
        raise PlanningError(query, "start and goal must be finite")
    if planner not in PLANNERS:
        raise PlanningError(query, f"unknown planner {planner!r}; choose one of {PLANNERS}")
    if not time_budget_s > 0:
        raise PlanningError(query, f"time_budget_s must be > 0, got {time_budget_s}")
    if seed is not None and seed < 1:
        raise PlanningError(query, f"seed must be >= 1 (OMPL seeds are positive), got {seed}")
    if range_m is not None and not range_m > 0:
        raise PlanningError(query, f"range_m must be > 0, got {range_m}")
    if convergence_checks is not None and convergence_checks < 1:
        raise PlanningError(query, f"convergence_checks must be >= 1, got {convergence_checks}")
    if not convergence_rel_tol >= 0.0:
        raise PlanningError(query, f"convergence_rel_tol must be >= 0, got {convergence_rel_tol}")
    if planner == "informed_rrtstar":
        range_m = DEFAULT_IRRT_RANGE_M if range_m is None else range_m
        if range_m > MAX_RANGE_M:
            raise PlanningError(query, f"informed_rrtstar range_m must be <= {MAX_RANGE_M} m")
    try:
        trunks = InflatedTrunks.from_forest(forest, inflation_m)
    except ValueError as exc:
        raise PlanningError(query, str(exc)) from None

    b = forest.bounds_m
    z_lo, z_hi = z_range_m if z_range_m is not None else (
        b.z_m[0] + inflation_m, b.z_m[1] - inflation_m
    )
    lows = np.array([b.x_m[0], b.y_m[0], z_lo])
    highs = np.array([b.x_m[1], b.y_m[1], z_hi])
    if not (lows < highs).all():
        raise PlanningError(query, f"empty workspace: low {lows.tolist()}, high {highs.tolist()}")
    for label, p in (("start", start), ("goal", goal)):
        if ((p < lows) | (p > highs)).any():
            raise PlanningError(
                query,
                f"{label} {p.round(3).tolist()} is outside the workspace "
                f"x {b.x_m}, y {b.y_m}, z ({z_lo:.3f}, {z_hi:.3f})",
            )
        inside = point_in_cylinders(p, trunks.centers_xy_m, trunks.radii_m, trunks.tops_m)
        if inside.any():
            k = int(np.flatnonzero(inside)[0])
            raise PlanningError(
                query, f"{label} {p.round(3).tolist()} is inside inflated trunk[{k}]"
            )

    checker = GridChecker(trunks)
    straight = float(np.linalg.norm(goal - start))
    direct_free = checker.segment_free(*start, *goal)
    if direct_free and not allow_direct and planner == "aorrtc":
        logger.warning("%s: AORRTC never returns on a free straight query; answering directly",
                       query)  # fmt: skip
    if direct_free and (allow_direct or planner == "aorrtc"):
        raw = np.vstack([start, goal])
        first_s, used, raw_len = 0.0, "direct", straight
        simplified = raw
        stop, checks = "direct", 0
    else:
        convergence = None if convergence_checks is None else CostConvergence(
            convergence_checks, convergence_rel_tol)
        raw, simplified, budget = _solve_ompl(
            checker, start, goal, lows, highs,
            planner=planner, range_m=range_m, seed=seed, time_budget_s=time_budget_s,
            good_enough_ratio=good_enough_ratio, max_iterations=max_iterations,
            convergence=convergence, simplify=simplify, query=query,
        )  # fmt: skip
        raw_len = polyline_length(raw)
        first_s = budget.first_s if budget.first_s is not None else 0.0
        stop = budget.reason if budget.reason is not None else "returned"
        checks = budget.checks
        used = planner

    # Independent re-verification (vectorised exact test) and bounds.
    if not path_is_free(simplified, trunks):
        raise PlanningError(query, "post-check: a path segment enters an inflated trunk")
    if ((simplified < lows - 1e-9) | (simplified > highs + 1e-9)).any():
        raise PlanningError(query, "post-check: a waypoint is outside the workspace")
    waypoints = split_segments(simplified, max_step_m)
    yaw = path_yaw(waypoints, goal_yaw_rad, blend_m=yaw_blend_m, start_yaw_rad=start_yaw_rad)
    result = PlannedPath(
        waypoints_m=waypoints,
        yaw_rad=yaw,
        length_m=polyline_length(waypoints),
        planning_s=time.perf_counter() - t_call,
        first_solution_s=first_s,
        planner=used,
        raw_length_m=raw_len,
        stop=stop,
        checks=checks,
        query=query,
    )
    logger.info(
        "%s: %s, %.2f m (straight %.2f m, raw %.2f m), first %.3f s, total %.3f s, "
        "stopped: %s after %d checks, %d waypoints",
        query, used, result.length_m, straight, raw_len, first_s, result.planning_s, stop,
        checks, len(waypoints),
    )  # fmt: skip
    return result


def _solve_ompl(
    checker: GridChecker,
    start: npt.NDArray[np.float64],
    goal: npt.NDArray[np.float64],
    lows: npt.NDArray[np.float64],
    highs: npt.NDArray[np.float64],
    *,
    planner: str,
    range_m: float | None,
    seed: int | None,
    time_budget_s: float,
    good_enough_ratio: float | None,
    max_iterations: int | None,
    convergence: CostConvergence | None,
    simplify: bool,
    query: str,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], _Budget]:
    """Run OMPL; returns (raw path, simplified path, the spent termination condition)."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    if seed is not None and not _OMPL.planner_created and not _OMPL.seeded:
        seed_ompl(seed)
    elif seed is not None:
        logger.debug("%s: OMPL RNG already started; seed %d has no effect here", query, seed)
    ou.setLogLevel(ou.LOG_WARN)

    space = ob.RealVectorStateSpace(3)
    bounds = ob.RealVectorBounds(3)
    for i in range(3):
        bounds.setLow(i, float(lows[i]))
        bounds.setHigh(i, float(highs[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)

    point_free = checker.point_free
    segment_free = checker.segment_free

    def is_valid(s: Any) -> bool:
        return point_free(s[0], s[1], s[2])

    class _ExactMotionValidator(ob.MotionValidator):
        def checkMotion(self, s1: Any, s2: Any) -> bool:  # noqa: N802 - OMPL's name
            return segment_free(s1[0], s1[1], s1[2], s2[0], s2[1], s2[2])

    si.setStateValidityChecker(is_valid)
    validator = _ExactMotionValidator(si)
    si.setMotionValidator(validator)
    si.setup()

    s_state = si.allocState()
    g_state = si.allocState()
    for i in range(3):
        s_state[i] = float(start[i])
        g_state[i] = float(goal[i])
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(s_state, g_state)
    objective = ob.PathLengthOptimizationObjective(si)
    pdef.setOptimizationObjective(objective)

    if planner == "aorrtc":
        pl = og.AORRTC(si)
    elif planner == "informed_rrtstar":
        pl = og.InformedRRTstar(si)
    else:
        pl = og.BITstar(si)
    _OMPL.planner_created = True
    if range_m is not None and hasattr(pl, "setRange"):
        pl.setRange(float(range_m))
    pl.setProblemDefinition(pdef)
    pl.setup()

    straight = float(np.linalg.norm(goal - start))
    t0 = time.perf_counter()
    budget = _Budget(
        t0=t0,
        deadline=t0 + time_budget_s,
        best=lambda: pl.bestCost().value(),
        cost_target=-math.inf if good_enough_ratio is None else good_enough_ratio * straight,
        max_iterations=max_iterations,
        iterations=getattr(pl, "numIterations", None),
        convergence=convergence,
    )
    try:
        pl.solve(ob.PlannerTerminationCondition(budget.stop))
    finally:
        budget.detach()
    if not pdef.hasExactSolution():
        raise PlanningError(
            query,
            f"no collision-free path from {start.round(3).tolist()} to {goal.round(3).tolist()} "
            f"within {time_budget_s:.2f} s ({planner}, {checker.edge_checks} edge checks)",
        )
    path = og.PathGeometric(pdef.getSolutionPath())
    raw = _states(path)
    if simplify:
        og.PathSimplifier(si, pdef.getGoal(), objective).simplifyMax(path)
    if budget.first_s is None:  # solved without the condition seeing a finite cost
        budget.first_s = time.perf_counter() - t0
    return raw, _states(path), budget


def _states(path: Any) -> npt.NDArray[np.float64]:
    return np.array([(s[0], s[1], s[2]) for s in path.getStates()], dtype=np.float64)
