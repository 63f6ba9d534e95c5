"""Collision-free legs among tree trunks: OMPL sampling-based planning plus post-processing.

Workspace: the forest's x/y bounds times a flight band ``z_range_m`` (default: the
forest's z bounds shrunk by ``inflation_m`` at the ground and the top), world ENU, m.

Obstacles: every trunk (solid cylinder of radius ``r`` from z = 0 to ``h``) becomes the
*inflated* cylinder of radius ``r + inflation_m`` reaching up to ``h + inflation_m``
(unbounded below). A point outside it is at least ``inflation_m`` from the trunk, so
"outside every inflated cylinder" implies "clearance ≥ inflation" (conservative only in
the thin ring around the top rim, where the exact offset surface is rounded).

Collision checks are exact, not sampled: :func:`segment_hits_cylinders` intersects a
straight segment with each inflated cylinder analytically (the interval where the
horizontal distance is below the radius, a quadratic in the segment parameter,
intersected with the interval where the segment is below the top). OMPL gets it as a
Python ``MotionValidator`` (one call per edge, with a grid to pick candidate trunks)
and a point test as the state validity checker.

Pipeline of :func:`plan_path`: direct segment if it is free (see the AORRTC note below)
→ OMPL planner for ``time_budget_s`` → ``PathSimplifier.simplifyMax`` → every segment
re-verified with the vectorised exact test and the bounds → each segment split into
equal parts shorter than ``max_step_m`` (2.5 m: the controller's trust region is 3 m)
→ yaw along the local path direction, blended into ``goal_yaw_rad`` over the last
``yaw_blend_m`` of path.

Planner choice (``planner=``): ``"aorrtc"`` (default), ``"informed_rrtstar"`` (the
paper's; range 1.5 m by default, must be ≤ 2.5 m), ``"bitstar"``. planning.md §3.2,
paper forest (seed 0, 200 trunks, 20 × 20 m, inflation 0.3 m), corner-to-corner query,
20 runs, exact validator: AORRTC first solution median 0.085 s (p90 0.17 s), 27.51 m at
1 s, 27.32 m simplified; InformedRRTstar(1.5 m) median 0.23 s (p90 0.47 s), 28.59 m at
1 s, 27.31 m simplified; BIT* median 0.073 s but 28.49 m at 1 s. AORRTC is therefore
the default. Re-measured with this module (2 shared cores, one process; this
repo's paper forest differs from planning.md's: same rule, 1 m clear discs at the
corners), ``benchmarks/bench_ground_station.py rrt --runs 5 --budget 1.0``:

=================  ======================  =====================================
planner            first solution median   length after 1 s + simplifyMax
=================  ======================  =====================================
aorrtc             0.003 s (p90 0.003 s)   27.38 m = 1.019 × straight (max 1.024)
informed_rrtstar   0.014 s (p90 0.018 s)   27.45 m = 1.022 × straight (max 1.026)
bitstar            0.011 s (p90 0.017 s)   27.58 m = 1.027 × straight (max 1.031)
=================  ======================  =====================================

and ``rrt-random --queries 20 --budget 0.5`` (aorrtc, random free queries in the
seed-0 paper forest): 0 failures, first solution median 0.003 s (max 0.010 s),
length / straight median 1.028 (max 1.051). AORRTC stays the default.

OMPL 2.0.1 facts honoured here (planning.md §1.4): ``solve`` takes a float or a
termination condition; the first-solution time is found by polling ``bestCost()``
from a Python termination condition; ``RNG.setSeed`` only works before the first
planner of the process (:func:`seed_ompl`); ``solve`` holds the GIL, so a caller that
must stay responsive plans in a worker process. Observed here: **AORRTC never returns
when the straight start-goal segment is free** (its informed set collapses to a line),
so such queries are answered directly without OMPL.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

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
        query: The leg's name.
    """

    waypoints_m: npt.NDArray[np.float64]
    yaw_rad: npt.NDArray[np.float64]
    length_m: float
    planning_s: float
    first_solution_s: float
    planner: str
    raw_length_m: float
    query: str = "leg"


# ---------------------------------------------------------------------------
# Exact geometry (pure)
# ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class InflatedTrunks:
    """The forest's trunks as inflated cylinders (arrays, world ENU, m).

    Attributes:
        centers_xy_m: (K, 2) axis positions.
        radii_m: (K,) trunk radius + inflation.
        tops_m: (K,) trunk height + inflation.
        inflation_m: The inflation used.
    """

    centers_xy_m: npt.NDArray[np.float64]
    radii_m: npt.NDArray[np.float64]
    tops_m: npt.NDArray[np.float64]
    inflation_m: float

    @classmethod
    def from_forest(cls, forest: Forest, inflation_m: float) -> InflatedTrunks:
        """Inflate every trunk of ``forest`` by ``inflation_m`` (radius and height)."""
        if not (math.isfinite(inflation_m) and inflation_m >= 0):
            raise ValueError(f"inflation_m must be finite and >= 0, got {inflation_m}")
        t = forest.trunks
        return cls(
            centers_xy_m=np.array([(k.x_m, k.y_m) for k in t], dtype=np.float64).reshape(-1, 2),
            radii_m=np.array([k.radius_m + inflation_m for k in t], dtype=np.float64),
            tops_m=np.array([k.height_m + inflation_m for k in t], dtype=np.float64),
            inflation_m=float(inflation_m),
        )


def segment_hits_cylinders(
    a_m: npt.ArrayLike,
    b_m: npt.ArrayLike,
    centers_xy_m: npt.ArrayLike,
    radii_m: npt.ArrayLike,
    tops_m: npt.ArrayLike,
) -> npt.NDArray[np.bool_]:
    """Exact test of the segment a→b against vertical cylinders (open sets).

    Each cylinder is ``{(x, y, z): |(x, y) - c| < R, z < top}`` (unbounded below). A
    segment that only touches a cylinder's surface does not hit it.

    Args:
        a_m: (3,) segment start, world ENU, m.
        b_m: (3,) segment end, world ENU, m.
        centers_xy_m: (K, 2) cylinder axes (x, y), m.
        radii_m: (K,) radii, m.
        tops_m: (K,) top heights, m.

    Returns:
        (K,) bool: True where the segment enters the cylinder's interior.
    """
    a = np.asarray(a_m, dtype=np.float64)
    b = np.asarray(b_m, dtype=np.float64)
    c = np.asarray(centers_xy_m, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radii_m, dtype=np.float64)
    top = np.asarray(tops_m, dtype=np.float64)
    u = b[:2] - a[:2]
    w = a[:2] - c  # (K, 2)
    uu = float(u @ u)
    ww_minus = (w * w).sum(axis=1) - r * r  # |w|² - R²: < 0 when a is inside the disc
    lo = np.zeros(len(c))
    hi = np.ones(len(c))
    if uu <= 1e-300:
        inside = ww_minus < 0
        hi = np.where(inside, hi, -1.0)
    else:
        wu = w @ u
        disc = wu * wu - uu * ww_minus
        ok = disc > 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t1 = (-wu - sq) / uu
        t2 = (-wu + sq) / uu
        lo = np.where(ok, np.maximum(lo, t1), 1.0)
        hi = np.where(ok, np.minimum(hi, t2), 0.0)
    dz = float(b[2] - a[2])
    if dz == 0.0:
        hi = np.where(a[2] < top, hi, -1.0)
    else:
        tz = (top - a[2]) / dz
        if dz > 0:
            hi = np.minimum(hi, tz)
        else:
            lo = np.maximum(lo, tz)
    return lo < hi


def segment_hits_cylinder(  # noqa: PLR0917 - scalar hot path, no tuple packing
    ax: float, ay: float, az: float, bx: float, by: float, bz: float,
    cx: float, cy: float, radius: float, top: float,
) -> bool:  # fmt: skip
    """Scalar twin of :func:`segment_hits_cylinders` for one cylinder (same maths).

    Used inside OMPL's motion validator, where numpy's per-call overhead dominates.
    """
    ux, uy = bx - ax, by - ay
    wx, wy = ax - cx, ay - cy
    uu = ux * ux + uy * uy
    ww_minus = wx * wx + wy * wy - radius * radius
    lo, hi = 0.0, 1.0
    if uu <= 1e-300:
        if ww_minus >= 0:
            return False
    else:
        wu = wx * ux + wy * uy
        disc = wu * wu - uu * ww_minus
        if disc <= 0:
            return False
        sq = math.sqrt(disc)
        lo = max(lo, (-wu - sq) / uu)
        hi = min(hi, (-wu + sq) / uu)
    dz = bz - az
    if dz == 0.0:
        if az >= top:
            return False
    elif dz > 0:
        hi = min(hi, (top - az) / dz)
    else:
        lo = max(lo, (top - az) / dz)
    return lo < hi


def point_in_cylinders(
    p_m: npt.ArrayLike, centers_xy_m: npt.ArrayLike, radii_m: npt.ArrayLike, tops_m: npt.ArrayLike
) -> npt.NDArray[np.bool_]:
    """(K,) bool: True where the point ``p_m`` (3,) is inside a cylinder (open sets)."""
    p = np.asarray(p_m, dtype=np.float64)
    c = np.asarray(centers_xy_m, dtype=np.float64).reshape(-1, 2)
    d2 = ((c - p[:2]) ** 2).sum(axis=1)
    return (d2 < np.asarray(radii_m) ** 2) & (p[2] < np.asarray(tops_m))


def path_is_free(waypoints_m: npt.ArrayLike, trunks: InflatedTrunks) -> bool:
    """True when no segment of the polyline (N, 3) enters an inflated trunk."""
    w = np.asarray(waypoints_m, dtype=np.float64)
    if len(trunks.radii_m) == 0:
        return True
    return not any(
        segment_hits_cylinders(w[i], w[i + 1], trunks.centers_xy_m, trunks.radii_m, trunks.tops_m)
        .any()
        for i in range(len(w) - 1)
    )


class _GridChecker:
    """Fast pure-Python exact checks: a uniform grid maps cells to candidate trunks."""

    def __init__(self, trunks: InflatedTrunks, cell_m: float = 1.0) -> None:
        self.trunks = trunks
        self.cell = cell_m
        self.items = [
            (float(c[0]), float(c[1]), float(r), float(t))
            for c, r, t in zip(trunks.centers_xy_m, trunks.radii_m, trunks.tops_m, strict=True)
        ]
        self.grid: dict[tuple[int, int], list[int]] = {}
        for k, (cx, cy, r, _) in enumerate(self.items):
            for ix in range(math.floor((cx - r) / cell_m), math.floor((cx + r) / cell_m) + 1):
                for iy in range(math.floor((cy - r) / cell_m), math.floor((cy + r) / cell_m) + 1):
                    self.grid.setdefault((ix, iy), []).append(k)
        self.edge_checks = 0
        self.state_checks = 0

    def point_free(self, x: float, y: float, z: float) -> bool:
        self.state_checks += 1
        for k in self.grid.get((math.floor(x / self.cell), math.floor(y / self.cell)), ()):
            cx, cy, r, top = self.items[k]
            if (x - cx) ** 2 + (y - cy) ** 2 < r * r and z < top:
                return False
        return True

    def segment_free(  # noqa: PLR0917 - called per OMPL edge with six scalars
        self, ax: float, ay: float, az: float, bx: float, by: float, bz: float
    ) -> bool:
        self.edge_checks += 1
        c = self.cell
        ix0, ix1 = sorted((math.floor(ax / c), math.floor(bx / c)))
        iy0, iy1 = sorted((math.floor(ay / c), math.floor(by / c)))
        if (ix1 - ix0 + 1) * (iy1 - iy0 + 1) > 64:  # long edge: vectorised test over all
            t = self.trunks
            hits = segment_hits_cylinders(
                (ax, ay, az), (bx, by, bz), t.centers_xy_m, t.radii_m, t.tops_m
            )
            return not bool(hits.any())
        seen: set[int] = set()
        for ix in range(ix0, ix1 + 1):
            for iy in range(iy0, iy1 + 1):
                for k in self.grid.get((ix, iy), ()):
                    if k in seen:
                        continue
                    seen.add(k)
                    cx, cy, r, top = self.items[k]
                    if segment_hits_cylinder(ax, ay, az, bx, by, bz, cx, cy, r, top):
                        return False
        return True


# ---------------------------------------------------------------------------
# Post-processing (pure)
# ---------------------------------------------------------------------------


def split_segments(
    waypoints_m: npt.ArrayLike, max_step_m: float = MAX_STEP_M
) -> npt.NDArray[np.float64]:
    """Split every segment into equal parts strictly shorter than ``max_step_m``.

    The new points lie on the original segments, so a collision-free polyline stays
    collision-free. Zero-length segments are dropped.

    Args:
        waypoints_m: (N, 3) polyline, m.
        max_step_m: Exclusive bound on the distance between consecutive points, m.

    Returns:
        (M, 3) polyline with the same end points.
    """
    w = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    if max_step_m <= 0:
        raise ValueError(f"max_step_m must be > 0, got {max_step_m}")
    out = [w[0]]
    for p, q in itertools.pairwise(w):
        length = float(np.linalg.norm(q - p))
        if length == 0.0:
            continue
        parts = math.floor(length / max_step_m) + 1
        for k in range(1, parts + 1):
            out.append(p + (q - p) * (k / parts))
    out[-1] = w[-1].copy()
    return np.array(out)


def wrap_angle(angle_rad: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Wrap angles to [-π, π), rad."""
    a = np.asarray(angle_rad, dtype=np.float64)
    return (a + np.pi) % (2 * np.pi) - np.pi


def path_yaw(
    waypoints_m: npt.ArrayLike,
    goal_yaw_rad: float | None = None,
    *,
    blend_m: float = 2.0,
    start_yaw_rad: float | None = None,
) -> npt.NDArray[np.float64]:
    """Heading per waypoint: along the path, blended into ``goal_yaw_rad`` near the end.

    The heading of waypoint i is the ENU yaw of the outgoing horizontal direction
    (the last one keeps the incoming direction; vertical segments keep the previous
    heading). Within ``blend_m`` of path length before the goal the heading turns
    smoothly (smoothstep of the remaining distance) into ``goal_yaw_rad``, which the
    goal takes exactly. The result is unwrapped (no 2π jumps between neighbours).

    Args:
        waypoints_m: (N, 3) polyline, world ENU, m.
        goal_yaw_rad: Heading wanted at the goal, ENU rad; ``None``: path heading.
        blend_m: Path length over which to blend into the goal heading, m.
        start_yaw_rad: Heading used while no horizontal motion has happened yet
            (e.g. a leg that starts with a climb), ENU rad.

    Returns:
        (N,) unwrapped ENU yaw, rad.
    """
    w = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    n = len(w)
    d = np.diff(w[:, :2], axis=0)
    seg_xy = np.linalg.norm(d, axis=1)
    heading = np.empty(n)
    fallback = start_yaw_rad if start_yaw_rad is not None else goal_yaw_rad
    known = np.flatnonzero(seg_xy > 1e-6)
    if len(known) == 0:
        heading[:] = 0.0 if fallback is None else fallback
    else:
        seg_yaw = np.arctan2(d[:, 1], d[:, 0])
        first = float(seg_yaw[known[0]]) if start_yaw_rad is None else start_yaw_rad
        current = first
        for i in range(n - 1):
            if seg_xy[i] > 1e-6:
                current = float(seg_yaw[i])
            heading[i] = current
        heading[n - 1] = current
    if goal_yaw_rad is not None:
        seg_len = np.linalg.norm(np.diff(w, axis=0), axis=1)
        remaining = np.concatenate([np.cumsum(seg_len[::-1])[::-1], [0.0]])
        if blend_m > 0:
            x = np.clip(1.0 - remaining / blend_m, 0.0, 1.0)
        else:
            x = np.where(remaining == 0.0, 1.0, 0.0)
        weight = x * x * (3.0 - 2.0 * x)  # smoothstep: 0 far from the goal, 1 at it
        heading = heading + weight * wrap_angle(goal_yaw_rad - heading)
    return np.unwrap(heading)


def polyline_length(waypoints_m: npt.ArrayLike) -> float:
    """Length of an (N, 3) polyline, m."""
    w = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum())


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
class _Budget:
    t0: float
    deadline: float
    first_s: float | None = None
    cost_target: float = -math.inf
    best: Callable[[], float] = field(default=lambda: math.inf)
    max_iterations: int | None = None
    iterations: Callable[[], int] | None = None

    def stop(self) -> bool:
        now = time.perf_counter()
        cost = self.best()
        if self.first_s is None and math.isfinite(cost):
            self.first_s = now - self.t0
        if cost <= self.cost_target:
            return True
        if self.max_iterations is not None and self.iterations is not None:
            return self.iterations() >= self.max_iterations
        return now >= self.deadline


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
            overrun it slightly).
        planner: One of :data:`PLANNERS`.
        seed: OMPL RNG seed (>= 1); effective only for the process's first planner
            (:func:`seed_ompl`). Reproducible runs also need ``max_iterations`` (and a
            planner that counts iterations: informed_rrtstar or bitstar).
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

    checker = _GridChecker(trunks)
    straight = float(np.linalg.norm(goal - start))
    direct_free = checker.segment_free(*start, *goal)
    if direct_free and not allow_direct and planner == "aorrtc":
        logger.warning("%s: AORRTC never returns on a free straight query; answering directly",
                       query)  # fmt: skip
    if direct_free and (allow_direct or planner == "aorrtc"):
        raw = np.vstack([start, goal])
        first_s, used, raw_len = 0.0, "direct", straight
        simplified = raw
    else:
        raw, first_s, raw_len, simplified = _solve_ompl(
            checker, start, goal, lows, highs,
            planner=planner, range_m=range_m, seed=seed, time_budget_s=time_budget_s,
            good_enough_ratio=good_enough_ratio, max_iterations=max_iterations,
            simplify=simplify, query=query,
        )  # fmt: skip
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
        query=query,
    )
    logger.info(
        "%s: %s, %.2f m (straight %.2f m, raw %.2f m), first %.3f s, total %.3f s, %d waypoints",
        query, used, result.length_m, straight, raw_len, first_s, result.planning_s, len(waypoints),
    )
    return result


def _solve_ompl(
    checker: _GridChecker,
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
    simplify: bool,
    query: str,
) -> tuple[npt.NDArray[np.float64], float, float, npt.NDArray[np.float64]]:
    """Run OMPL; returns (raw path, first-solution s, raw length, simplified path)."""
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
    )
    pl.solve(ob.PlannerTerminationCondition(budget.stop))
    if not pdef.hasExactSolution():
        raise PlanningError(
            query,
            f"no collision-free path from {start.round(3).tolist()} to {goal.round(3).tolist()} "
            f"within {time_budget_s:.2f} s ({planner}, {checker.edge_checks} edge checks)",
        )
    path = og.PathGeometric(pdef.getSolutionPath())
    raw = _states(path)
    raw_len = polyline_length(raw)
    if simplify:
        og.PathSimplifier(si, pdef.getGoal(), objective).simplifyMax(path)
    first_s = budget.first_s if budget.first_s is not None else time.perf_counter() - t0
    return raw, first_s, raw_len, _states(path)


def _states(path: Any) -> npt.NDArray[np.float64]:
    return np.array([(s[0], s[1], s[2]) for s in path.getStates()], dtype=np.float64)
