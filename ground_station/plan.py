"""Mission planning: a validated mission -> TSP order, collision-free legs, reference segments.

:func:`plan_mission` is pure and picklable end to end (it runs in a worker process because
OMPL holds the GIL): it resolves every target against the forest, orders ``inspect``
targets with the TSP solver (:mod:`ground_station.tsp`), plans each leg with OMPL
(:mod:`ground_station.rrt`; a leg refines until its path stops improving, within its
budget) and returns a :class:`MissionPlan` of plain arrays. A leg that
cannot be planned raises :class:`~ground_station.rrt.PlanningError` naming it: nothing is
flown. :func:`build_segments` turns the plan into the time-indexed reference segments of
:mod:`ground_station.reference` (closures, built in the process that flies them), and
:func:`plan_to_json` into ``plan.json``.

The flight: take off at the start to ``takeoff_alt_m`` (the autopilot's take-off), then per
task a leg to its first pose followed by the task's behaviour, and at the end (``land``) a
leg back above the start; the landing itself is the autopilot's.

Frames and units: world ENU, m, s, rad.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from ground_station import reference as ref
from ground_station.mission import (
    CircleTask,
    GotoTask,
    HelixTask,
    InspectTask,
    Mission,
    PoseTarget,
    ScanTask,
    orbit_centre,
    resolve_target,
)
from ground_station.rrt import DEFAULT_PLANNER, PlannedPath, plan_path
from ground_station.tsp import solve
from protocol.frames import wrap_angle_rad_scalar

logger = logging.getLogger(__name__)

DEFAULT_TAKEOFF_ALT_M = 1.0
#: Cap on each leg's planning, s.
DEFAULT_LEG_BUDGET_S = 1.0
#: A leg's refinement ends once its best cost has not improved for this many planner
#: iterations (checks of the termination condition; :class:`ground_station.rrt.CostConvergence`),
#: or at the budget.
DEFAULT_CONVERGENCE_CHECKS = 3000

FloatArray = npt.NDArray[np.float64]


Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class _InPlace:
    """A behaviour at the leg's end pose: position (world ENU, m) and heading (ENU, rad)."""

    pos_world_m: Vec3
    yaw_enu_rad: float


@dataclass(frozen=True, slots=True)
class Hold(_InPlace):
    """Hold the view pose for ``dwell_s`` (an inspection target; released by the hold gate)."""

    dwell_s: float
    kind: ClassVar[str] = "hold"


@dataclass(frozen=True, slots=True)
class Turn(_InPlace):
    """Turn in place to ``yaw_enu_rad`` (a ``goto``'s end)."""

    kind: ClassVar[str] = "turn"


@dataclass(frozen=True, slots=True)
class Scan(_InPlace):
    """Yaw through ``turns`` × 360° at ``yaw_rate_rad_s``, starting from ``yaw_enu_rad``."""

    yaw_rate_rad_s: float
    turns: float
    kind: ClassVar[str] = "scan"


@dataclass(frozen=True, slots=True)
class Orbit:
    """Fly ``turns`` round the axis ``centre_xy_m`` at ``radius_m``, from ``z_start_m`` to
    ``z_end_m`` at ``speed_m_s``, starting on ``start_bearing_rad`` (axis → vehicle)."""

    centre_xy_m: tuple[float, float]
    radius_m: float
    z_start_m: float
    z_end_m: float
    turns: float
    speed_m_s: float
    start_bearing_rad: float
    kind: ClassVar[str] = "orbit"


#: What the vehicle does at the end of a leg.
Behaviour = Hold | Turn | Scan | Orbit


@dataclass(frozen=True, slots=True)
class Leg:
    """A planned navigation leg (world ENU) and what follows it.

    Attributes:
        task: Index of the task the leg belongs to (``-1`` for the return to start).
        label: Progress text (e.g. ``"task 0 inspect: target 2/8"``).
        waypoints_m: (N, 3) polyline, m; consecutive points < 2.5 m apart.
        yaw_rad: (N,) heading along it, rad (unwrapped).
        length_m: Polyline length, m.
        planning_s: Wall time spent planning it, s.
        planner: The planner that produced it (``"direct"`` if the segment was free).
        after: What the vehicle does at the end (:data:`Behaviour`), or ``None``.
        wait_s: A timed hold at the leg's start before it is flown, s (a fleet's
            deconfliction delay, :mod:`ground_station.fleet`; 0: none).
    """

    task: int
    label: str
    waypoints_m: FloatArray
    yaw_rad: FloatArray
    length_m: float
    planning_s: float
    planner: str
    after: Behaviour | None = None
    wait_s: float = 0.0


@dataclass(frozen=True, slots=True)
class MissionPlan:
    """Everything planned before take-off (plain data: picklable, JSON-able)."""

    mission: str
    inflation_m: float
    cruise_speed_m_s: float
    takeoff_alt_m: float
    start_m: tuple[float, float, float]
    start_yaw_rad: float
    tsp: dict[str, Any] | None
    legs: tuple[Leg, ...]
    land: bool
    planning_s: float
    targets_total: int
    target_labels: tuple[str, ...] = field(default=())
    release: str = "hold"
    limits: ref.Limits = ref.DEFAULT_LIMITS
    """The reference's dynamic limits (the mission's, :attr:`Mission.limits`)."""


def _vec3(v: FloatArray) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def _leg(forest_mission: Mission, start: FloatArray, goal: FloatArray, *, label: str,
         task: int, goal_yaw: float, start_yaw: float, budget_s: float, planner: str,
         seed: int, convergence_checks: int | None, after: Behaviour | None) -> Leg:
    path: PlannedPath = plan_path(
        forest_mission.forest, start, goal, inflation_m=forest_mission.inflation_m,
        time_budget_s=budget_s, planner=planner, seed=seed, goal_yaw_rad=goal_yaw,
        start_yaw_rad=start_yaw, convergence_checks=convergence_checks, query=label)
    return Leg(task=task, label=label, waypoints_m=np.asarray(path.waypoints_m, dtype=float),
               yaw_rad=np.asarray(path.yaw_rad, dtype=float), length_m=float(path.length_m),
               planning_s=float(path.planning_s), planner=path.planner, after=after)


def plan_mission(mission: Mission, *, takeoff_alt_m: float = DEFAULT_TAKEOFF_ALT_M,
                 leg_budget_s: float = DEFAULT_LEG_BUDGET_S, planner: str = DEFAULT_PLANNER,
                 seed: int = 1,
                 convergence_checks: int | None = DEFAULT_CONVERGENCE_CHECKS) -> MissionPlan:
    """Plan the whole mission (TSP + every leg) before take-off.

    Args:
        mission: The validated mission.
        takeoff_alt_m: Height of the take-off hover above the start, m.
        leg_budget_s: Cap on each leg's planning, s.
        planner: One of :data:`ground_station.rrt.PLANNERS`.
        seed: OMPL seed (>= 1; effective for the process's first planner only).
        convergence_checks: Each leg stops refining once its best cost has not improved
            for this many planner iterations; None: every leg spends ``leg_budget_s``.

    Raises:
        ground_station.rrt.PlanningError: a leg could not be planned (named in the message).
    """
    started = time.perf_counter()
    start = np.array([mission.start_xy_m[0], mission.start_xy_m[1], takeoff_alt_m])
    pos, yaw = start.copy(), mission.start_yaw_enu_rad
    legs: list[Leg] = []
    tsp_info: dict[str, Any] | None = None
    labels: list[str] = []

    def go(goal: FloatArray, goal_yaw: float, label: str, task: int,
           after: Behaviour | None) -> None:
        nonlocal pos, yaw
        legs.append(_leg(mission, pos, goal, label=label, task=task, goal_yaw=goal_yaw,
                         start_yaw=yaw, after=after, budget_s=leg_budget_s, planner=planner,
                         seed=seed, convergence_checks=convergence_checks))
        pos, yaw = goal.copy(), goal_yaw

    for i, task in enumerate(mission.tasks):
        if isinstance(task, InspectTask):
            poses = [resolve_target(mission.forest, t, (float(pos[0]), float(pos[1])))
                     for t in task.targets]
            order: tuple[int, ...] = tuple(range(len(poses)))
            if task.kind == "inspect" and len(poses) > 1:
                tour = solve(np.array([p.pos_world_m[:2] for p in poses]), pos[:2])
                order = tuple(int(k) for k in tour.order)
                info = {"order": list(order), "length_m": float(tour.length_m),
                        "exact": bool(tour.exact), "method": tour.method}
                tsp_info = info if tsp_info is None else tsp_info
            for n, k in enumerate(order, start=1):
                target: PoseTarget = poses[k]
                goal = np.array(target.pos_world_m)
                label = f"task {i} {task.kind}: target {n}/{len(order)}"
                labels.append(label)
                go(goal, target.yaw_enu_rad, label, i,
                   Hold(_vec3(goal), target.yaw_enu_rad, task.dwell_s))
        elif isinstance(task, ScanTask):
            goal = np.array(task.pos_world_m)
            go(goal, yaw, f"task {i} scan", i,
               Scan(_vec3(goal), yaw, task.yaw_rate_rad_s, task.turns))
        elif isinstance(task, GotoTask):
            goal = np.array(task.pos_world_m)
            go(goal, task.yaw_enu_rad, f"task {i} goto", i,
               Turn(_vec3(goal), task.yaw_enu_rad))
        elif isinstance(task, CircleTask | HelixTask):
            centre = orbit_centre(mission.forest, task)
            bearing = math.atan2(pos[1] - centre[1], pos[0] - centre[0])
            if isinstance(task, CircleTask):
                z0, z1, turns = task.altitude_m, task.altitude_m, task.laps
            else:
                z0, z1, turns = task.z_start_m, task.z_end_m, task.turns
            entry = np.array([centre[0] + task.radius_m * math.cos(bearing),
                              centre[1] + task.radius_m * math.sin(bearing), z0])
            go(entry, bearing + math.pi, f"task {i} {task.kind}", i,
               Orbit(centre, task.radius_m, z0, z1, turns, task.speed_m_s, bearing))
            # After the orbit the vehicle is where the curve ends.
            theta = bearing + 2 * math.pi * turns
            pos = np.array([centre[0] + task.radius_m * math.cos(theta),
                            centre[1] + task.radius_m * math.sin(theta), z1])
            yaw = theta + math.pi
    if mission.land:
        go(start, yaw, "return to start", -1, None)
    return MissionPlan(
        mission=mission.name, inflation_m=mission.inflation_m,
        cruise_speed_m_s=mission.cruise_speed_m_s, takeoff_alt_m=takeoff_alt_m,
        start_m=(float(start[0]), float(start[1]), float(start[2])),
        start_yaw_rad=mission.start_yaw_enu_rad, tsp=tsp_info, legs=tuple(legs),
        land=mission.land, planning_s=time.perf_counter() - started,
        targets_total=len(labels), target_labels=tuple(labels), release=mission.release,
        limits=mission.limits)


ARRIVAL_DWELL_S = 0.3
ARRIVAL_SUFFIX = ": arrival"
#: The label suffix of a leg's timed wait at its start (:attr:`Leg.wait_s`).
WAIT_SUFFIX = ": wait"


def _arrival(pos_world_m: FloatArray, yaw_enu_rad: float, label: str) -> ref.Segment:
    """A gated hold at the start of a behaviour (scan, orbit): it begins once the vehicle is
    there (within the hold tolerances for ``ARRIVAL_DWELL_S``), not while it still trails
    the approach leg. Its label ends with :data:`ARRIVAL_SUFFIX` (not an inspection target)."""
    return ref.hold_segment(np.asarray(pos_world_m, dtype=float), yaw_enu_rad, ARRIVAL_DWELL_S,
                            release="hold", label=label + ARRIVAL_SUFFIX)


def build_segments(plan: MissionPlan,
                   yaw_rate_rad_s: float = ref.DEFAULT_YAW_RATE_RAD_S) -> list[ref.Segment]:
    """The reference segments of a plan, in flight order (each ends where the next starts).

    Wherever a segment would start at another heading than the previous one ended with
    (a leg's heading along its path, a view pose's yaw, an orbit's +x-at-the-axis), a turn in
    place at the yaw-rate limit is inserted, so the reference is continuous in pose.
    """
    segments: list[ref.Segment] = []
    limits = plan.limits

    def append(segment: ref.Segment) -> None:
        if segments:
            end_pos, end_yaw = segments[-1].end
            start_yaw = segment.start[1]
            delta = wrap_angle_rad_scalar(start_yaw - end_yaw)
            if abs(delta) > 1e-9:
                segments.append(ref.turn_segment(end_pos, end_yaw, end_yaw + delta,
                                                 yaw_rate_rad_s=yaw_rate_rad_s,
                                                 limits=limits, label=segment.label))
        segments.append(segment)

    first = np.array(plan.start_m)
    segments.append(ref.hold_segment(first, plan.start_yaw_rad, 0.5, release=None,
                                     label="take-off hover"))
    for leg in plan.legs:
        if leg.wait_s > 0.0:
            end_pos, end_yaw = segments[-1].end
            segments.append(ref.hold_segment(end_pos, end_yaw, leg.wait_s, release=None,
                                             label=leg.label + WAIT_SUFFIX))
        if len(leg.waypoints_m) >= 2 and leg.length_m > 1e-6:
            append(ref.path_segment(leg.waypoints_m, leg.yaw_rad,
                                    speed_m_s=plan.cruise_speed_m_s,
                                    yaw_rate_rad_s=yaw_rate_rad_s, limits=limits,
                                    label=leg.label))
        after = leg.after
        if isinstance(after, Hold):
            append(ref.hold_segment(np.array(after.pos_world_m), after.yaw_enu_rad, after.dwell_s,
                                    release=plan.release, label=leg.label))
        elif isinstance(after, Turn):
            append(ref.hold_segment(np.array(after.pos_world_m), after.yaw_enu_rad, 0.0,
                                    release=None, label=leg.label))
        elif isinstance(after, Scan):
            append(_arrival(np.array(after.pos_world_m), after.yaw_enu_rad, leg.label))
            append(ref.scan_segment(np.array(after.pos_world_m), after.yaw_enu_rad,
                                    yaw_rate_rad_s=after.yaw_rate_rad_s, turns=after.turns,
                                    max_yaw_rate_rad_s=yaw_rate_rad_s, limits=limits,
                                    label=leg.label))
        elif isinstance(after, Orbit):
            append(_arrival(leg.waypoints_m[-1], after.start_bearing_rad + math.pi, leg.label))
            append(ref.orbit_segment(after.centre_xy_m, after.radius_m, z_start_m=after.z_start_m,
                                     z_end_m=after.z_end_m, turns=after.turns,
                                     speed_m_s=after.speed_m_s,
                                     start_bearing_rad=after.start_bearing_rad,
                                     yaw_rate_rad_s=yaw_rate_rad_s, limits=limits,
                                     label=leg.label))
    return segments


def _leg_json(leg: Leg) -> dict[str, Any]:
    out: dict[str, Any] = {
        "task": leg.task, "label": leg.label, "waypoints_m": leg.waypoints_m.round(4).tolist(),
        "yaw_deg": np.degrees(leg.yaw_rad).round(3).tolist(),
        "length_m": round(leg.length_m, 4), "planning_s": round(leg.planning_s, 4),
        "planner": leg.planner, "then": None if leg.after is None else leg.after.kind}
    if leg.wait_s > 0.0:
        out["wait_s"] = round(leg.wait_s, 4)
    if isinstance(leg.after, Hold):
        out["hold_pose_m"] = list(leg.after.pos_world_m)
        out["hold_yaw_deg"] = math.degrees(leg.after.yaw_enu_rad)
        out["dwell_s"] = leg.after.dwell_s
    return out


def plan_to_json(plan: MissionPlan) -> dict[str, Any]:
    """``plan.json`` as the ground-station issue specifies (ENU world metres, degrees)."""
    return {
        "mission": plan.mission,
        "inflation_m": plan.inflation_m,
        "tsp": plan.tsp,
        "legs": [_leg_json(leg) for leg in plan.legs],
        "planning_s": round(plan.planning_s, 4),
    }
