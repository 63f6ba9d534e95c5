"""Fleet missions: split the targets across N vehicles, plan every leg, deconflict (pure).

:func:`plan_fleet` takes a validated fleet mission (:class:`~ground_station.mission.Mission`
with ``vehicles`` = N and one start pose per vehicle) and returns a :class:`FleetPlan`: one
:class:`~ground_station.plan.MissionPlan` per vehicle (the form the single-vehicle executor
flies), the planned ``makespan_s`` and ``min_separation_m``, and the single-vehicle baseline.

1. **Split** (:func:`split_targets`): a min-max vehicle routing problem. Node k < N is
   vehicle k + 1's start, node N + i target i; ``cost[a, b]`` is the time to fly a → b
   (the nominal reference time of the planned leg: the turn onto the path, the jerk-limited
   path at the cruise speed, as :func:`ground_station.plan.build_segments` flies it) plus the
   dwell at b. Every vehicle leaves its start and (``land``) returns to it; the makespan is
   the longest route. Up to :data:`EXACT_MAX_TARGETS` targets it is solved exactly (Held-Karp
   per vehicle and subset, then a DP over the partitions, :func:`exact_split`); beyond, with
   OR-Tools' routing solver (:func:`ortools_split`: a time dimension with a global span
   cost — the classic min-max formulation — guided local search from several first
   solutions; not proven optimal: within 3 % of the optimum on small instances, see
   tests/ground_station/test_fleet.py). A target that names its vehicle is allowed on that
   vehicle only.
2. **Legs** (OMPL, :func:`ground_station.rrt.plan_path`, the single-vehicle planner's
   budgets): planned lazily, one query per pair of nodes (the reverse direction reuses the
   path). An arc not planned yet is costed by the straight segment's reference time (an
   estimate from below: a planned path is no shorter and has corners; for OR-Tools, scaled by
   the median planned / straight ratio so far, which needs fewer rounds); the split is re-solved
   (OR-Tools: from the last split) with the planned costs until every arc it uses is planned,
   so the legs flown are the legs costed, and with the exact solver the split is optimal for
   the planned costs (every unplanned arc's estimate is at most its cost). Every leg keeps
   clear of the other vehicles' start columns (where they take off, wait and land).
3. **Deconfliction**: prioritised planning with time-indexed reservations. The vehicles'
   references (:func:`ground_station.plan.build_segments`, nominal time, sampled every
   ``sample_dt_s``) start together at t = 0 above their starts; after its reference a vehicle
   is a column down to the ground at its start (it lands). The longest route is reserved first;
   each next vehicle is checked against every reservation with the rule of
   :mod:`protocol.separation` (≥ 0.5 m, downwash keep-out), each reserved position standing for
   the window ``t ± time_margin_s`` (slack for the vehicles' timing in flight). At the first
   conflict the vehicle either waits (a timed hold, :attr:`ground_station.plan.Leg.wait_s`,
   before the conflicting leg or an earlier one: the least wait that clears that leg) or, if
   that costs more, re-plans the leg around the other vehicles' positions during its time window
   (as extra obstacles); repeated until its reference is clear, then it is reserved.
4. **Baseline**: one vehicle (vehicle 1's start) flying every target with today's
   single-vehicle planner (:func:`ground_station.plan.plan_mission`: TSP + OMPL), its reference
   time; the acceptance ratio is ``makespan_s / baseline_makespan_s``.

Times are nominal reference times (s), from the start of the offboard reference: take-off and
landing (the autopilot's) are left out, and a gated hold counts its dwell. Frames and units:
world ENU, m, s, rad.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from ground_station import reference as ref
from ground_station.geometry import path_yaw, polyline_length, split_segments
from ground_station.mission import InspectTask, Mission, PoseTarget, StartPose, resolve_target
from ground_station.plan import (
    ARRIVAL_SUFFIX,
    DEFAULT_CONVERGENCE_CHECKS,
    DEFAULT_LEG_BUDGET_S,
    DEFAULT_TAKEOFF_ALT_M,
    WAIT_SUFFIX,
    Hold,
    Leg,
    MissionPlan,
    build_segments,
    plan_mission,
    plan_to_json,
)
from ground_station.rrt import DEFAULT_PLANNER, MAX_STEP_M, PlannedPath, PlanningError, plan_path
from protocol.forest import Forest, Trunk
from protocol.separation import DEFAULT_RULE, SeparationRule, separation_m, violations

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

#: Largest target count split exactly (3^M partitions per vehicle; 2^M M² Held-Karp).
EXACT_MAX_TARGETS = 8
#: OR-Tools' guided local search budget, s.
DEFAULT_ROUTING_TIME_S = 1.0
#: Weight of the longest route against the sum of routes in OR-Tools' objective.
SPAN_COST_COEFFICIENT = 1000
#: OR-Tools first-solution strategies, each followed by its own local search.
FIRST_SOLUTIONS = ("PATH_CHEAPEST_ARC", "LOCAL_CHEAPEST_INSERTION", "GLOBAL_CHEAPEST_ARC",
                   "SAVINGS", "PARALLEL_CHEAPEST_INSERTION")
#: Time step of the deconfliction's samples, s.
DEFAULT_SAMPLE_DT_S = 0.05
#: Each reserved position stands for this window either side of its time, s.
DEFAULT_TIME_MARGIN_S = 1.0
#: Waits are searched in steps of this, s, up to ``max_wait_s``.
WAIT_STEP_S = 0.25
DEFAULT_MAX_WAIT_S = 120.0
#: Extra clearance of the re-planned leg around another vehicle's positions, m.
REPLAN_MARGIN_M = 0.05
#: A conflict whose least wait is longer than this also tries a re-planned leg, s.
REPLAN_AFTER_WAIT_S = 1.0
#: A wait is tried before the conflicting leg, the legs just before it, and the first leg.
WAIT_CANDIDATE_LEGS = 3
_MAX_LAZY_ROUNDS = 12
_MAX_RESOLUTIONS = 60


class FleetPlanningError(RuntimeError):
    """A fleet mission that cannot be planned (a leg, a split or a conflict); says which."""


@dataclass(frozen=True, slots=True)
class FleetOptions:
    """How :func:`plan_fleet` plans (defaults: the single-vehicle planner's budgets)."""

    takeoff_alt_m: float = DEFAULT_TAKEOFF_ALT_M
    leg_budget_s: float = DEFAULT_LEG_BUDGET_S
    convergence_checks: int | None = DEFAULT_CONVERGENCE_CHECKS
    planner: str = DEFAULT_PLANNER
    seed: int = 1
    rule: SeparationRule = DEFAULT_RULE
    time_margin_s: float = DEFAULT_TIME_MARGIN_S
    sample_dt_s: float = DEFAULT_SAMPLE_DT_S
    routing_time_s: float = DEFAULT_ROUTING_TIME_S
    exact_max_targets: int = EXACT_MAX_TARGETS
    max_wait_s: float = DEFAULT_MAX_WAIT_S
    replan: bool = True
    baseline: bool = True


# ----------------------------------------------------------------------------- the split
@dataclass(frozen=True, slots=True)
class Split:
    """Targets per vehicle, in visiting order (0-based target indices).

    Attributes:
        routes: One route per vehicle.
        route_s: Each route's time by the cost matrix, s.
        makespan_s: The longest, s.
        method: ``"exact"`` or ``"ortools"``.
        exact: True when proven optimal for the cost matrix.
    """

    routes: tuple[tuple[int, ...], ...]
    route_s: tuple[float, ...]
    makespan_s: float
    method: str
    exact: bool


def route_time_s(cost: FloatArray, vehicle: int, route: tuple[int, ...], n_vehicles: int,
                 closed: bool = True) -> float:
    """Time of ``route`` (target indices) for ``vehicle`` (0-based) by ``cost``, s."""
    if not route:
        return 0.0
    nodes = [vehicle, *(n_vehicles + t for t in route)] + ([vehicle] if closed else [])
    return float(sum(cost[a, b] for a, b in itertools.pairwise(nodes)))


def _check_cost(cost: npt.ArrayLike, n_vehicles: int,
                allowed: tuple[frozenset[int] | None, ...] | None) -> tuple[FloatArray, int]:
    c = np.asarray(cost, dtype=np.float64)
    if n_vehicles < 1:
        raise ValueError(f"need at least one vehicle, got {n_vehicles}")
    if c.ndim != 2 or c.shape[0] != c.shape[1] or c.shape[0] < n_vehicles:
        raise ValueError(f"cost must be a square (N + M) matrix, got shape {c.shape}")
    if not (np.isfinite(c).all() and (c >= 0).all()):
        raise ValueError("cost must be finite and >= 0")
    m = c.shape[0] - n_vehicles
    if allowed is not None and len(allowed) != m:
        raise ValueError(f"allowed must give one entry per target ({m}), got {len(allowed)}")
    return c, m


def _allowed_for(allowed: tuple[frozenset[int] | None, ...] | None, target: int,
                 vehicle: int) -> bool:
    if allowed is None:
        return True
    vehicles = allowed[target]
    return vehicles is None or vehicle in vehicles


def exact_split(cost: npt.ArrayLike, n_vehicles: int, *,
                allowed: tuple[frozenset[int] | None, ...] | None = None,
                closed: bool = True) -> Split:
    """The optimal split: least makespan, then least total time (exhaustive DP).

    Held-Karp gives each vehicle's best route over every subset of targets; a DP over the
    partitions (``F_k(S) = min over T ⊆ S of max(F_{k-1}(S \\ T), best_k(T))``) the best
    assignment. Exponential: ``3^M`` per vehicle (M ≤ 12 or so).

    Args:
        cost: (N + M, N + M) times, s (see the module doc).
        n_vehicles: N.
        allowed: Per target, the vehicles (0-based) that may take it (None: any).
        closed: Routes return to their start.
    """
    c, m = _check_cost(cost, n_vehicles, allowed)
    if m > 14:
        raise ValueError(f"the exact split is for up to 14 targets, got {m}")
    full = (1 << m) - 1
    inf = math.inf
    best: list[list[float]] = []
    order_of: list[list[tuple[int, ...]]] = []
    for k in range(n_vehicles):
        ok_mask = sum(1 << t for t in range(m) if _allowed_for(allowed, t, k))
        # dp[S][j]: least time from start k through S ending at target j (j in S).
        dp = [[inf] * m for _ in range(full + 1)]
        parent = [[-1] * m for _ in range(full + 1)]
        for j in range(m):
            if ok_mask >> j & 1:
                dp[1 << j][j] = c[k, n_vehicles + j]
        for s in range(1, full + 1):
            if s & ~ok_mask:
                continue
            for j in range(m):
                if not (s >> j & 1) or dp[s][j] == inf:
                    continue
                base = dp[s][j]
                for nxt in range(m):
                    if s >> nxt & 1 or not (ok_mask >> nxt & 1):
                        continue
                    t = s | 1 << nxt
                    v = base + c[n_vehicles + j, n_vehicles + nxt]
                    if v < dp[t][nxt]:
                        dp[t][nxt], parent[t][nxt] = v, j
        sub_best = [inf] * (full + 1)
        sub_order: list[tuple[int, ...]] = [()] * (full + 1)
        sub_best[0] = 0.0
        for s in range(1, full + 1):
            if s & ~ok_mask:
                continue
            ends = [dp[s][j] + (c[n_vehicles + j, k] if closed else 0.0) for j in range(m)]
            j = int(np.argmin(ends))
            if ends[j] == inf:
                continue
            sub_best[s] = ends[j]
            route, mask, cur = [], s, j
            while cur >= 0:
                route.append(cur)
                prev = parent[mask][cur]
                mask ^= 1 << cur
                cur = prev
            sub_order[s] = tuple(reversed(route))
        best.append(sub_best)
        order_of.append(sub_order)
    # Partition DP, lexicographic (makespan, total).
    f: list[tuple[float, float]] = [(b, b) for b in best[0]]
    choice: list[list[int]] = [[s for s in range(full + 1)]]
    for k in range(1, n_vehicles):
        g = [(inf, inf)] * (full + 1)
        pick = [0] * (full + 1)
        for s in range(full + 1):
            sub = s
            while True:  # every subset of s (including 0 and s), for vehicle k
                rest = s ^ sub
                if best[k][sub] < inf and f[rest][0] < inf:
                    cand = (max(f[rest][0], best[k][sub]), f[rest][1] + best[k][sub])
                    if cand < g[s]:
                        g[s], pick[s] = cand, sub
                if sub == 0:
                    break
                sub = (sub - 1) & s
        f = g
        choice.append(pick)
    if f[full][0] == inf:
        raise ValueError("no split: a target is allowed on no vehicle")
    routes: list[tuple[int, ...]] = [()] * n_vehicles
    s = full
    for k in range(n_vehicles - 1, -1, -1):
        sub = choice[k][s] if k > 0 else s
        routes[k] = order_of[k][sub]
        s ^= sub
    route_s = tuple(route_time_s(c, k, routes[k], n_vehicles, closed) for k in range(n_vehicles))
    return Split(tuple(routes), route_s, max(route_s), "exact", True)


def ortools_split(cost: npt.ArrayLike, n_vehicles: int, *,
                  allowed: tuple[frozenset[int] | None, ...] | None = None,
                  closed: bool = True, time_limit_s: float = DEFAULT_ROUTING_TIME_S,
                  metaheuristic: str = "GUIDED_LOCAL_SEARCH",
                  span_coefficient: int = SPAN_COST_COEFFICIENT,
                  first_solutions: tuple[str, ...] = FIRST_SOLUTIONS,
                  initial: Split | None = None) -> Split:
    """A min-makespan split by OR-Tools' routing solver (not proven optimal).

    A time dimension over the arc times (ms), its global span cost
    (:data:`SPAN_COST_COEFFICIENT` × the longest route) plus the sum of the arc times as the
    objective; for each first-solution strategy of ``first_solutions`` a run of
    ``metaheuristic`` (guided local search) for an equal share of ``time_limit_s``, the best
    makespan kept (the min-max landscape is flat: one start often stalls a few per cent above
    the optimum). With ``initial`` (a previous split, e.g. for slightly changed costs), one
    run from it instead, for the whole ``time_limit_s``. ``allowed`` and ``closed``: see
    :func:`exact_split`.
    """
    best: Split | None = None
    if initial is not None:
        best = _ortools_run(cost, n_vehicles, allowed=allowed, closed=closed,
                            time_limit_s=time_limit_s, metaheuristic=metaheuristic,
                            span_coefficient=span_coefficient,
                            first_solution=first_solutions[0], initial=initial.routes)
        if best is not None:
            return best
    for first in first_solutions:
        found = _ortools_run(cost, n_vehicles, allowed=allowed, closed=closed,
                             time_limit_s=time_limit_s / len(first_solutions),
                             metaheuristic=metaheuristic, span_coefficient=span_coefficient,
                             first_solution=first)
        if found is None:
            logger.debug("OR-Tools: no split from %s", first)
            continue
        if best is None or (found.makespan_s, sum(found.route_s)) < (best.makespan_s,
                                                                     sum(best.route_s)):
            best = found
    if best is None:
        raise ValueError("OR-Tools found no split (is a target allowed on no vehicle?)")
    return best


def _ortools_run(cost: npt.ArrayLike, n_vehicles: int, *,
                 allowed: tuple[frozenset[int] | None, ...] | None, closed: bool,
                 time_limit_s: float, metaheuristic: str, span_coefficient: int,
                 first_solution: str,
                 initial: tuple[tuple[int, ...], ...] | None = None) -> Split | None:
    """One OR-Tools routing solve (see :func:`ortools_split`), from ``initial`` routes when
    given; None: no solution."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    c, m = _check_cost(cost, n_vehicles, allowed)
    n_nodes = n_vehicles + m + (0 if closed else n_vehicles)
    ms = np.zeros((n_nodes, n_nodes), dtype=np.int64)
    ms[: n_vehicles + m, : n_vehicles + m] = np.rint(c * 1000.0).astype(np.int64)
    ends = list(range(n_vehicles)) if closed else list(range(n_vehicles + m, n_nodes))
    manager = pywrapcp.RoutingIndexManager(n_nodes, n_vehicles, list(range(n_vehicles)), ends)
    routing = pywrapcp.RoutingModel(manager)
    cb = routing.RegisterTransitMatrix(ms.tolist())  # evaluated in C++, not through Python
    routing.SetArcCostEvaluatorOfAllVehicles(cb)
    horizon = int(ms.sum()) + 1
    routing.AddDimension(cb, 0, horizon, True, "time")
    routing.GetDimensionOrDie("time").SetGlobalSpanCostCoefficient(span_coefficient)
    if allowed is not None:
        for t, vehicles in enumerate(allowed):
            if vehicles is not None:
                # (SetAllowedVehiclesForIndex's binding refuses Python lists in 9.15.)
                routing.VehicleVar(manager.NodeToIndex(n_vehicles + t)).SetValues(
                    sorted(vehicles))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy,
                                             first_solution)
    params.local_search_metaheuristic = getattr(routing_enums_pb2.LocalSearchMetaheuristic,
                                                metaheuristic)
    params.time_limit.FromMilliseconds(max(1, int(time_limit_s * 1000)))
    start = None
    if initial is not None:
        routing.CloseModelWithParameters(params)
        start = routing.ReadAssignmentFromRoutes(
            [[n_vehicles + t for t in r] for r in initial], True)
    solution = routing.SolveFromAssignmentWithParameters(start, params) if start is not None \
        else routing.SolveWithParameters(params)
    if solution is None:
        return None
    routes = []
    for k in range(n_vehicles):
        index, route = routing.Start(k), []
        while not routing.IsEnd(index):
            node = manager.IndexToNode(index)
            if node >= n_vehicles:
                route.append(node - n_vehicles)
            index = solution.Value(routing.NextVar(index))
        routes.append(tuple(route))
    route_s = tuple(route_time_s(c, k, routes[k], n_vehicles, closed) for k in range(n_vehicles))
    return Split(tuple(routes), route_s, max(route_s), "ortools", False)


def split_targets(cost: npt.ArrayLike, n_vehicles: int, *,
                  allowed: tuple[frozenset[int] | None, ...] | None = None,
                  closed: bool = True, exact_max_targets: int = EXACT_MAX_TARGETS,
                  time_limit_s: float = DEFAULT_ROUTING_TIME_S,
                  initial: Split | None = None) -> Split:
    """Exact up to ``exact_max_targets`` targets, OR-Tools beyond (see the module doc;
    ``initial``: see :func:`ortools_split`)."""
    m = np.asarray(cost).shape[0] - n_vehicles
    if m <= exact_max_targets:
        return exact_split(cost, n_vehicles, allowed=allowed, closed=closed)
    return ortools_split(cost, n_vehicles, allowed=allowed, closed=closed,
                         time_limit_s=time_limit_s, initial=initial)


# ----------------------------------------------------------------------------- legs
@dataclass(frozen=True, slots=True)
class _Node:
    """A start or a target: where the vehicle is (m), its heading there (rad), the dwell (s)."""

    pos_m: FloatArray
    yaw_rad: float
    dwell_s: float


def _leg_time_s(waypoints: FloatArray, yaw_from: float, yaw: FloatArray, speed_m_s: float,
                dwell_s: float, *, limits: ref.Limits = ref.DEFAULT_LIMITS) -> float:
    """The nominal reference time of a leg as build_segments flies it (turn, path, dwell)."""
    turn = ref.turn_segment(waypoints[0], yaw_from, float(yaw[0]), limits=limits).duration_s \
        if abs(math.remainder(float(yaw[0]) - yaw_from, math.tau)) > 1e-9 else 0.0
    moves = len(waypoints) >= 2 and polyline_length(waypoints) > 1e-6
    path = ref.path_segment(waypoints, yaw, speed_m_s=speed_m_s,
                            limits=limits).duration_s if moves else 0.0
    return turn + path + dwell_s


class _LegBook:
    """Every leg planned so far (one OMPL query per unordered pair) and the cost matrix."""

    def __init__(self, mission: Mission, nodes: list[_Node], n_vehicles: int,
                 options: FleetOptions) -> None:
        self.mission, self.nodes, self.n, self.options = mission, nodes, n_vehicles, options
        self.paths: dict[tuple[int, int], PlannedPath] = {}
        self._forests: dict[int, Forest] = {}
        size = len(nodes)
        self.cost = np.zeros((size, size))
        self.planned = np.zeros((size, size), dtype=bool)
        for a in range(size):
            for b in range(size):
                if a != b and not (a < n_vehicles and b < n_vehicles):
                    self.cost[a, b] = self._time(a, b, np.vstack([nodes[a].pos_m, nodes[b].pos_m]))
        np.fill_diagonal(self.planned, True)
        self.planned[:n_vehicles, :n_vehicles] = True
        self.straight = self.cost.copy()

    def matrix(self, calibrated: bool) -> FloatArray:
        """The costs: planned arcs' times; the others' straight-segment times, scaled by the
        median planned / straight ratio so far when ``calibrated`` (a closer estimate, fewer
        re-solves) or not (an estimate from below)."""
        if not calibrated:
            return self.cost
        done = self.planned & (self.straight > 0)
        if done.sum() < 5:
            return self.cost
        scale = max(1.0, float(np.median(self.cost[done] / self.straight[done])))
        return np.where(self.planned, self.cost, self.straight * scale)

    def _goal_yaw(self, a: int, b: int) -> float:
        # The return to a start keeps the last target's heading (as plan_mission's does).
        return self.nodes[a].yaw_rad if b < self.n else self.nodes[b].yaw_rad

    def _yaw(self, a: int, b: int, waypoints: FloatArray) -> FloatArray:
        return path_yaw(waypoints, self._goal_yaw(a, b), blend_m=2.0,
                        start_yaw_rad=self.nodes[a].yaw_rad)

    def _time(self, a: int, b: int, waypoints: FloatArray) -> float:
        w = split_segments(waypoints, MAX_STEP_M)
        dwell = self.nodes[b].dwell_s if b >= self.n else 0.0
        return _leg_time_s(w, self.nodes[a].yaw_rad, self._yaw(a, b, w),
                           self.mission.cruise_speed_m_s, dwell, limits=self.mission.limits)

    def forest(self, own_start: int) -> Forest:
        """The forest plus a column at every other vehicle's start (``own_start``: the
        vehicle whose start stays open; -1: none), which the legs keep clear of: the vehicles
        take off, wait and land there."""
        if own_start not in self._forests:
            rule = self.options.rule
            radius = max(rule.min_separation_m, rule.downwash_radius_m) + REPLAN_MARGIN_M \
                - self.mission.inflation_m
            others = np.array([self.nodes[k].pos_m for k in range(self.n) if k != own_start])
            self._forests[own_start] = self.mission.forest if len(others) == 0 else \
                _obstacle_forest(self.mission.forest, others, max(radius, 0.01))
        return self._forests[own_start]

    def plan(self, a: int, b: int) -> None:
        """Plan the pair (a, b) with OMPL; both directions get their planned time."""
        key = (min(a, b), max(a, b))
        if key in self.paths:
            return
        lo, hi = key
        o = self.options
        own = lo if lo < self.n else -1
        path = plan_path(self.forest(own), self.nodes[lo].pos_m, self.nodes[hi].pos_m,
                         inflation_m=self.mission.inflation_m, time_budget_s=o.leg_budget_s,
                         planner=o.planner, seed=o.seed,
                         goal_yaw_rad=self._goal_yaw(lo, hi),
                         start_yaw_rad=self.nodes[lo].yaw_rad,
                         convergence_checks=o.convergence_checks,
                         query=f"fleet leg {self._name(lo)} -> {self._name(hi)}")
        self.paths[key] = path
        w = np.asarray(path.waypoints_m, dtype=float)
        self.cost[lo, hi] = self._time(lo, hi, w)
        self.cost[hi, lo] = self._time(hi, lo, w[::-1].copy())
        self.planned[lo, hi] = self.planned[hi, lo] = True

    def _name(self, a: int) -> str:
        return f"start of cf{a + 1}" if a < self.n else f"target {a - self.n}"

    def leg(self, a: int, b: int, *, label: str, task: int, after: Hold | None) -> Leg:
        """The planned leg a -> b (planned now if it was not)."""
        self.plan(a, b)
        path = self.paths[(min(a, b), max(a, b))]
        w = np.asarray(path.waypoints_m, dtype=float)
        w = w if a < b else w[::-1].copy()
        return Leg(task=task, label=label, waypoints_m=w, yaw_rad=self._yaw(a, b, w),
                   length_m=float(path.length_m), planning_s=float(path.planning_s),
                   planner=path.planner, after=after)


def _arcs(split: Split, n: int, closed: bool) -> list[tuple[int, int]]:
    out = []
    for k, route in enumerate(split.routes):
        if not route:
            continue
        nodes = [k, *(n + t for t in route)] + ([k] if closed else [])
        out += list(itertools.pairwise(nodes))
    return out


# ----------------------------------------------------------------------------- timelines
@dataclass(frozen=True, slots=True)
class Timeline:
    """A vehicle's nominal reference sampled every ``dt_s`` from t = 0 (world ENU, m).

    Attributes:
        pos_m: (T, 3) positions.
        leg: (T,) index of the leg flown (or waited for, or held after) at each sample.
        duration_s: The reference's nominal duration, s.
    """

    pos_m: FloatArray
    leg: npt.NDArray[np.int64]
    duration_s: float
    dt_s: float

    def leg_span(self, leg: int) -> tuple[int, int]:
        """First and last sample of ``leg`` (its wait, path and behaviour)."""
        idx = np.flatnonzero(self.leg == leg)
        if len(idx) == 0:
            k = int(np.searchsorted(self.leg, leg))
            return k, k
        return int(idx[0]), int(idx[-1])


def timeline(plan: MissionPlan, dt_s: float = DEFAULT_SAMPLE_DT_S) -> Timeline:
    """Sample the plan's reference (:func:`~ground_station.plan.build_segments`, nominal time)."""
    segments = build_segments(plan)
    index = {leg.label: i for i, leg in enumerate(plan.legs)}
    starts = np.concatenate([[0.0], np.cumsum([s.duration_s for s in segments])])
    total = float(starts[-1])
    t = np.arange(0.0, total + dt_s, dt_s)
    seg_of = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(segments) - 1)
    pos = np.empty((len(t), 3))
    legs = np.empty(len(t), dtype=np.int64)
    for s, seg in enumerate(segments):
        label = seg.label.removesuffix(WAIT_SUFFIX).removesuffix(ARRIVAL_SUFFIX)
        which = np.flatnonzero(seg_of == s)
        legs[which] = index.get(label, 0)
        for i in which:
            pos[i] = seg.at(float(t[i] - starts[s]))[0]
    return Timeline(pos, legs, total, dt_s)


@dataclass(slots=True)
class _Reserved:
    """Reserved timelines padded to a horizon: positions and column floors per sample."""

    pos: list[FloatArray] = field(default_factory=list)
    floor: list[FloatArray] = field(default_factory=list)


def _padded(tl: Timeline, pad: int, horizon: int) -> tuple[FloatArray, FloatArray]:
    """Positions and floors over ``[-pad, horizon + pad)``: the start column before t = 0,
    the landing column after the end."""
    n = len(tl.pos_m)
    total = horizon + 2 * pad
    pos = np.empty((total, 3))
    floor = np.zeros(total)
    pos[:pad] = tl.pos_m[0]
    pos[pad:pad + n] = tl.pos_m
    pos[pad + n:] = tl.pos_m[-1]
    floor[pad:pad + n] = tl.pos_m[:, 2]
    return pos, floor


def _pad_reserved(reserved: _Reserved, length: int) -> _Reserved:
    """The reservations extended (with their last sample) to ``length`` samples."""
    out = _Reserved()
    for pos, floor in zip(reserved.pos, reserved.floor, strict=True):
        extra = max(0, length - len(pos))
        out.pos.append(np.vstack([pos, np.repeat(pos[-1:], extra, axis=0)]) if extra else pos)
        out.floor.append(np.concatenate([floor, np.repeat(floor[-1:], extra)]) if extra
                         else floor)
    return out


def _with_wait(plan: MissionPlan, leg: int, wait_s: float) -> MissionPlan:
    legs = list(plan.legs)
    legs[leg] = replace(legs[leg], wait_s=legs[leg].wait_s + wait_s)
    return replace(plan, legs=tuple(legs))


def _obstacle_forest(forest: Forest, points: FloatArray, radius_m: float) -> Forest:
    """The forest plus a full-height column of ``radius_m`` at each point (x, y)."""
    top = forest.bounds_m.z_m[1]
    extra = tuple(Trunk(float(p[0]), float(p[1]), radius_m, top) for p in points)
    return Forest(forest.bounds_m, forest.trunks + extra)


def _decimate(points: FloatArray, spacing_m: float) -> FloatArray:
    kept = [points[0]]
    for p in points[1:]:
        if float(np.hypot(*(p[:2] - kept[-1][:2]))) >= spacing_m:
            kept.append(p)
    return np.array(kept)


@dataclass(frozen=True, slots=True)
class Resolution:
    """One deconfliction step: vehicle (1-based) ``vehicle`` at leg ``leg``: ``action``
    (``"wait"`` before leg ``at_leg`` for ``wait_s``, or ``"replan"``), for a conflict at
    ``conflict_t_s`` with ``other`` (1-based)."""

    vehicle: int
    leg: int
    action: str
    at_leg: int
    wait_s: float
    conflict_t_s: float
    other: int


@dataclass(slots=True)
class _Deconfliction:
    """The prioritised planning's state: the reservations so far and how to check them.

    Sample ``i`` of a reservation (and of a padded candidate) is the time ``(i - pad) dt``.
    """

    mission: Mission
    options: FleetOptions
    reserved: _Reserved = field(default_factory=_Reserved)
    owners: list[int] = field(default_factory=list)
    log: list[Resolution] = field(default_factory=list)

    @property
    def pad(self) -> int:
        """The time margin, in samples."""
        return round(self.options.time_margin_s / self.options.sample_dt_s)

    def reserve(self, vehicle: int, plan: MissionPlan) -> None:
        """Reserve ``plan``'s reference for ``vehicle`` (1-based)."""
        tl = timeline(plan, self.options.sample_dt_s)
        pos, floor = _padded(tl, self.pad, len(tl.pos_m))
        self.reserved.pos.append(pos)
        self.reserved.floor.append(floor)
        self.owners.append(vehicle)

    def horizon(self, *timelines: Timeline) -> int:
        """Samples (from t = 0) covering every reservation and ``timelines``."""
        return max([len(p) - 2 * self.pad for p in self.reserved.pos]
                   + [len(t.pos_m) + 1 for t in timelines])

    def conflicts(self, tl: Timeline, lo: int, hi: int, horizon: int,
                  only: int | None = None) -> npt.NDArray[np.bool_]:
        """Samples ``lo..hi`` of ``tl`` in conflict with a reservation (``only``: that one's
        index) anywhere within ± the time margin."""
        pad, rule = self.pad, self.options.rule
        pos, floor = _padded(tl, pad, horizon)
        reserved = _pad_reserved(self.reserved, horizon + 2 * pad)
        hi = min(hi, horizon - 1)
        out = np.zeros(max(0, hi - lo + 1), dtype=bool)
        if hi < lo:
            return out
        mine, mine_floor = pos[pad + lo:pad + hi + 1], floor[pad + lo:pad + hi + 1]
        for j, (other, other_floor) in enumerate(zip(reserved.pos, reserved.floor,
                                                     strict=True)):
            if only is not None and j != only:
                continue
            for s in range(-pad, pad + 1):
                a, b = pad + lo + s, pad + hi + 1 + s
                out |= violations(mine, other[a:b], a_floor_z=mine_floor,
                                  b_floor_z=other_floor[a:b], rule=rule)
        return out

    def first_conflict(self, tl: Timeline, start: int) -> int | None:
        """The first sample from ``start`` on where ``tl`` conflicts (None: clear)."""
        horizon = self.horizon(tl)
        hits = np.flatnonzero(self.conflicts(tl, start, horizon - 1, horizon))
        return None if len(hits) == 0 else start + int(hits[0])

    def culprit(self, tl: Timeline, k: int) -> int:
        """Index (into the reservations) of one that ``tl`` conflicts with at sample ``k``."""
        horizon = self.horizon(tl)
        for j in range(len(self.owners)):
            if self.conflicts(tl, k, k, horizon, only=j).any():
                return j
        return -1

    def deconflict(self, vehicle: int, plan: MissionPlan, base_forest: Forest) -> MissionPlan:
        """Waits and re-planned legs until ``plan`` is clear of every reservation."""
        o = self.options
        dt = o.sample_dt_s
        clear_to = 0
        for _ in range(_MAX_RESOLUTIONS):
            tl = timeline(plan, dt)
            k = self.first_conflict(tl, clear_to)
            if k is None:
                return plan
            leg = int(tl.leg[k])
            j = self.culprit(tl, k)
            other = self.owners[j] if j >= 0 else -1
            # A vehicle that has landed stays: no wait clears its column.
            landed = j >= 0 and k >= len(self.reserved.pos[j]) - 2 * self.pad
            candidates = [] if landed or k == 0 else sorted(
                {*range(leg, max(-1, leg - WAIT_CANDIDATE_LEGS), -1), 0}, reverse=True)
            best: tuple[float, MissionPlan, Resolution] | None = None
            for at in candidates:
                found = self.least_wait(plan, tl, at, leg)
                if found is not None and (best is None or found[0] < best[0] - 1e-9):
                    best = (found[0], found[1],
                            Resolution(vehicle, leg, "wait", at, found[0], k * dt, other))
                if best is not None and best[0] <= WAIT_STEP_S + 1e-9:
                    break
            if o.replan and (best is None or best[0] > REPLAN_AFTER_WAIT_S):
                replanned = self.replan_leg(plan, leg, base_forest, tl)
                if replanned is not None:
                    longer_s = timeline(replanned, dt).duration_s - tl.duration_s
                    if best is None or longer_s < best[0]:
                        best = (longer_s, replanned,
                                Resolution(vehicle, leg, "replan", leg, 0.0, k * dt, other))
            if best is None:
                raise FleetPlanningError(
                    f"cannot deconflict cf{vehicle}: at t = {k * dt:.2f} s "
                    f"({plan.legs[leg].label}) it conflicts with cf{other}, and neither a wait "
                    f"of up to {o.max_wait_s:.0f} s nor a re-planned leg clears it")
            plan = best[1]
            self.log.append(best[2])
            logger.info("cf%d: %s", vehicle, best[2])
            clear_to = max(0, tl.leg_span(best[2].at_leg)[0] - 1)
        raise FleetPlanningError(f"cannot deconflict cf{vehicle}: more than {_MAX_RESOLUTIONS} "
                                 f"conflicts")

    def least_wait(self, plan: MissionPlan, tl: Timeline, at: int, leg: int
                   ) -> tuple[float, MissionPlan] | None:
        """The least wait before leg ``at`` (a multiple of WAIT_STEP_S) that clears ``leg``
        (``tl``: the plan's timeline)."""
        o = self.options
        dt = o.sample_dt_s
        step = max(1, round(WAIT_STEP_S / dt))
        first, _ = tl.leg_span(at)
        _, last = tl.leg_span(leg)
        n_max = int(o.max_wait_s / dt)
        horizon = self.horizon(tl) + n_max
        for n in range(step, n_max + 1, step):
            pos = np.concatenate([tl.pos_m[:first],
                                  np.repeat(tl.pos_m[first:first + 1], n, axis=0),
                                  tl.pos_m[first:]])
            shifted = Timeline(pos, tl.leg, tl.duration_s + n * dt, dt)
            if not self.conflicts(shifted, first, last + n, horizon).any():
                return n * dt, _with_wait(plan, at, n * dt)
        return None

    def replan_leg(self, plan: MissionPlan, leg: int, base_forest: Forest,
                   tl: Timeline) -> MissionPlan | None:
        """``leg`` re-planned around the reserved vehicles' positions during its time window
        (its span, as long again, and the margin either side) as full-height columns."""
        o, pad = self.options, self.pad
        first, last = tl.leg_span(leg)
        hi = last + (last - first) + pad
        reserved = _pad_reserved(self.reserved, hi + 2 * pad + 1)
        points = [p[max(0, first):hi + 2 * pad] for p in reserved.pos]  # t = first - pad ..
        if not points:
            return None
        cloud = _decimate(np.vstack(points), 0.2)
        radius = max(o.rule.min_separation_m, o.rule.downwash_radius_m) + REPLAN_MARGIN_M \
            - self.mission.inflation_m
        forest = _obstacle_forest(base_forest, cloud, max(radius, 0.01))
        old = plan.legs[leg]
        try:
            path = plan_path(forest, old.waypoints_m[0], old.waypoints_m[-1],
                             inflation_m=self.mission.inflation_m, time_budget_s=o.leg_budget_s,
                             planner=o.planner, goal_yaw_rad=float(old.yaw_rad[-1]),
                             start_yaw_rad=float(old.yaw_rad[0]),
                             convergence_checks=o.convergence_checks,
                             query=f"{old.label} (re-planned around the fleet)")
        except PlanningError as exc:
            logger.info("re-planning %s: %s", old.label, exc)
            return None
        legs = list(plan.legs)
        legs[leg] = replace(old, waypoints_m=np.asarray(path.waypoints_m, dtype=float),
                            yaw_rad=np.asarray(path.yaw_rad, dtype=float),
                            length_m=float(path.length_m),
                            planning_s=old.planning_s + float(path.planning_s),
                            planner=path.planner)
        candidate = replace(plan, legs=tuple(legs))
        new_tl = timeline(candidate, o.sample_dt_s)
        _, new_last = new_tl.leg_span(leg)
        if self.conflicts(new_tl, first, new_last, self.horizon(new_tl)).any():
            return None
        return candidate


# ----------------------------------------------------------------------------- the fleet
@dataclass(frozen=True, slots=True)
class VehiclePlan:
    """One vehicle's part: ``vehicle`` (1-based, ``cf<vehicle>``), its plan, the fleet target
    indices it inspects (in order), its reference time and its total wait (s)."""

    vehicle: int
    plan: MissionPlan
    targets: tuple[int, ...]
    duration_s: float
    wait_s: float


@dataclass(frozen=True, slots=True)
class FleetPlan:
    """A planned fleet mission (plain data).

    Attributes:
        mission: The mission's name.
        vehicles: One :class:`VehiclePlan` per vehicle, vehicle 1 first.
        makespan_s: The longest vehicle's reference time (deconflicted), s.
        min_separation_m: Least distance between two vehicles at one instant over the
            planned references (landed vehicles as columns), m.
        split: The split (with the routing's own makespan estimate, s).
        baseline_makespan_s: One vehicle flying every target from vehicle 1's start (the
            single-vehicle planner), s; None when not computed.
        baseline: That plan.
        resolutions: The deconfliction's steps.
        rule: The separation rule.
        time_margin_s: The reservations' time window half-width, s.
        planned_legs: OMPL queries made for the split (pairs).
        planning_s: Wall time of the whole planning, s.
        timings_s: Its parts, s: ``split`` (legs and routing), ``deconflict``, ``baseline``.
    """

    mission: str
    vehicles: tuple[VehiclePlan, ...]
    makespan_s: float
    min_separation_m: float
    split: Split
    baseline_makespan_s: float | None
    baseline: MissionPlan | None
    resolutions: tuple[Resolution, ...]
    rule: SeparationRule
    time_margin_s: float
    planned_legs: int
    planning_s: float
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def makespan_ratio(self) -> float | None:
        """``makespan_s / baseline_makespan_s`` (None without a baseline)."""
        if not self.baseline_makespan_s:
            return None
        return self.makespan_s / self.baseline_makespan_s


def reference_time_s(plan: MissionPlan) -> float:
    """A plan's nominal reference duration, s (sum of its segments' durations)."""
    return float(sum(s.duration_s for s in build_segments(plan)))


def fleet_separation(plans: list[MissionPlan], dt_s: float = DEFAULT_SAMPLE_DT_S,
                     rule: SeparationRule = DEFAULT_RULE) -> tuple[float, int]:
    """(least distance between two vehicles at one instant, m; samples breaking the rule)."""
    tls = [timeline(p, dt_s) for p in plans]
    horizon = max(len(t.pos_m) for t in tls)
    padded = [_padded(t, 0, horizon) for t in tls]
    least, bad = math.inf, 0
    for i in range(len(padded)):
        for j in range(i):
            (a, af), (b, bf) = padded[i], padded[j]
            least = min(least, float(separation_m(a, b, a_floor_z=af, b_floor_z=bf).min()))
            bad += int(violations(a, b, a_floor_z=af, b_floor_z=bf, rule=rule).sum())
    return least, bad


def _targets(mission: Mission) -> tuple[InspectTask, list[PoseTarget]]:
    if len(mission.tasks) != 1 or not isinstance(mission.tasks[0], InspectTask):
        raise FleetPlanningError(f"{mission.name}: a fleet mission flies one inspect task")
    task = mission.tasks[0]
    start = mission.start_poses[0].xy_m
    return task, [resolve_target(mission.forest, t, start) for t in task.targets]


def vehicle_plan(mission: Mission, book_leg: Callable[..., Leg], vehicle: int, *,
                 start: StartPose, route: tuple[int, ...], n: int, options: FleetOptions,
                 method: str, exact: bool) -> MissionPlan:
    """Vehicle ``vehicle`` (0-based)'s MissionPlan along ``route`` (fleet target indices)."""
    task = mission.tasks[0]
    assert isinstance(task, InspectTask)
    legs: list[Leg] = []
    labels: list[str] = []
    prev = vehicle
    for pos, t in enumerate(route, start=1):
        label = f"task 0 inspect: target {pos}/{len(route)} (fleet target {t})"
        labels.append(label)
        node = n + t
        leg = book_leg(prev, node, label=label, task=0, after=None)
        legs.append(replace(leg, after=Hold(tuple(float(v) for v in leg.waypoints_m[-1]),  # type: ignore[arg-type]
                                            float(leg.yaw_rad[-1]), task.dwell_s)))
        prev = node
    if mission.land and route:
        legs.append(book_leg(prev, vehicle, label="return to start", task=-1, after=None))
    start_m = (start.xy_m[0], start.xy_m[1], options.takeoff_alt_m)
    length = float(sum(leg.length_m for leg in legs))
    return MissionPlan(
        mission=mission.name, inflation_m=mission.inflation_m,
        cruise_speed_m_s=mission.cruise_speed_m_s, takeoff_alt_m=options.takeoff_alt_m,
        start_m=start_m, start_yaw_rad=start.yaw_enu_rad,
        tsp={"order": list(route), "length_m": length, "exact": exact,
             "method": f"fleet split ({method})"},
        legs=tuple(legs), land=mission.land, planning_s=float(sum(g.planning_s for g in legs)),
        targets_total=len(route), target_labels=tuple(labels), release=mission.release,
        limits=mission.limits)


def plan_fleet(mission: Mission, options: FleetOptions | None = None) -> FleetPlan:
    """Split, plan and deconflict a fleet mission (see the module doc).

    Raises:
        FleetPlanningError: not a fleet of one inspect task, or a conflict that no wait
            or re-planned leg clears.
        ground_station.rrt.PlanningError: a leg that cannot be planned (named).
    """
    o = options or FleetOptions()
    started = time.perf_counter()
    task, poses = _targets(mission)
    n = mission.vehicles
    starts = mission.start_poses
    if len(starts) != n:
        raise FleetPlanningError(f"{mission.name}: {n} vehicles but {len(starts)} start poses")
    nodes = [_Node(np.array([s.xy_m[0], s.xy_m[1], o.takeoff_alt_m]), s.yaw_enu_rad, 0.0)
             for s in starts]
    nodes += [_Node(np.array(p.pos_world_m, dtype=float), p.yaw_enu_rad, task.dwell_s)
              for p in poses]
    allowed = tuple(None if p.vehicle is None else frozenset({p.vehicle - 1}) for p in poses)
    book = _LegBook(mission, nodes, n, o)
    split: Split | None = None
    exact = len(poses) <= o.exact_max_targets
    for round_ in range(_MAX_LAZY_ROUNDS):
        # The first solve searches from scratch for longer; the next ones go on from the last.
        split = split_targets(book.matrix(calibrated=not exact), n, allowed=allowed,
                              closed=mission.land, exact_max_targets=o.exact_max_targets,
                              time_limit_s=o.routing_time_s * (3 if round_ == 0 else 1),
                              initial=split)
        todo = [(a, b) for a, b in _arcs(split, n, mission.land) if not book.planned[a, b]]
        logger.info("split round %d: makespan %.2f s (%s), %d arcs to plan", round_,
                    split.makespan_s, split.method, len(todo))
        if not todo:
            break
        for a, b in todo:
            book.plan(a, b)
    assert split is not None
    for a, b in _arcs(split, n, mission.land):  # after the last round, if it was cut short
        book.plan(a, b)
    # The split's times by the planned legs (all of its arcs are planned now).
    route_s = tuple(route_time_s(book.cost, k, split.routes[k], n, mission.land)
                    for k in range(n))
    split = replace(split, route_s=route_s, makespan_s=max(route_s))
    plans = [vehicle_plan(mission, book.leg, k, start=starts[k], route=split.routes[k], n=n,
                          options=o, method=split.method, exact=split.exact)
             for k in range(n)]
    t_split = time.perf_counter()
    # Prioritised deconfliction: the longest reference first.
    durations = [reference_time_s(p) for p in plans]
    order = sorted(range(n), key=lambda k: (-durations[k], k))
    deconfliction = _Deconfliction(mission, o)
    for k in order:
        if deconfliction.owners:
            plans[k] = deconfliction.deconflict(k + 1, plans[k], book.forest(k))
        deconfliction.reserve(k + 1, plans[k])
    least, bad = fleet_separation(plans, o.sample_dt_s, o.rule)
    if bad:
        raise FleetPlanningError(f"{mission.name}: the deconflicted plans still break the "
                                 f"separation rule at {bad} samples (least {least:.3f} m)")
    t_deconflict = time.perf_counter()
    vehicles = tuple(VehiclePlan(k + 1, plans[k], split.routes[k], reference_time_s(plans[k]),
                                 float(sum(leg.wait_s for leg in plans[k].legs)))
                     for k in range(n))
    baseline = baseline_s = None
    if o.baseline:
        single = replace(mission, vehicles=1, starts=(), start_xy_m=starts[0].xy_m,
                         start_yaw_enu_rad=starts[0].yaw_enu_rad,
                         tasks=(replace(task, kind="inspect"),))
        baseline = plan_mission(single, takeoff_alt_m=o.takeoff_alt_m,
                                leg_budget_s=o.leg_budget_s, planner=o.planner, seed=o.seed,
                                convergence_checks=o.convergence_checks)
        baseline_s = reference_time_s(baseline)
    return FleetPlan(
        mission=mission.name, vehicles=vehicles,
        makespan_s=max(v.duration_s for v in vehicles), min_separation_m=least, split=split,
        baseline_makespan_s=baseline_s, baseline=baseline, resolutions=tuple(deconfliction.log),
        rule=o.rule, time_margin_s=o.time_margin_s, planned_legs=len(book.paths),
        planning_s=time.perf_counter() - started,
        timings_s={"split": t_split - started, "deconflict": t_deconflict - t_split,
                   "baseline": time.perf_counter() - t_deconflict})


def fleet_to_json(fleet: FleetPlan) -> dict[str, Any]:
    """The fleet's summary and every vehicle's ``plan.json`` (ENU world metres, degrees)."""
    return {
        "mission": fleet.mission,
        "makespan_s": round(fleet.makespan_s, 3),
        "min_separation_m": round(fleet.min_separation_m, 4),
        "baseline_makespan_s": None if fleet.baseline_makespan_s is None
        else round(fleet.baseline_makespan_s, 3),
        "makespan_ratio": None if fleet.makespan_ratio is None
        else round(fleet.makespan_ratio, 4),
        "split": {"method": fleet.split.method, "exact": fleet.split.exact,
                  "routes": [list(r) for r in fleet.split.routes],
                  "route_s": [round(t, 3) for t in fleet.split.route_s]},
        "separation_rule": {"min_separation_m": fleet.rule.min_separation_m,
                            "downwash_radius_m": fleet.rule.downwash_radius_m,
                            "downwash_height_m": fleet.rule.downwash_height_m,
                            "time_margin_s": fleet.time_margin_s},
        "resolutions": [{"vehicle": r.vehicle, "leg": r.leg, "action": r.action,
                         "at_leg": r.at_leg, "wait_s": round(r.wait_s, 3),
                         "conflict_t_s": round(r.conflict_t_s, 3), "other": r.other}
                        for r in fleet.resolutions],
        "planned_legs": fleet.planned_legs,
        "planning_s": round(fleet.planning_s, 3),
        "timings_s": {k: round(v, 3) for k, v in fleet.timings_s.items()},
        "vehicles": [{"vehicle": v.vehicle, "vid": f"cf{v.vehicle}", "targets": list(v.targets),
                      "duration_s": round(v.duration_s, 3), "wait_s": round(v.wait_s, 3),
                      "plan": plan_to_json(v.plan)} for v in fleet.vehicles],
    }
