"""Exact geometry of the forest: trunks as inflated cylinders, segment and point tests, clearance.

Frame and units: world ENU (x east, y north, z up), m, rad.

Obstacles: every trunk (solid cylinder of radius ``r`` from z = 0 to ``h``) becomes the
*inflated* cylinder of radius ``r + inflation_m`` reaching up to ``h + inflation_m``
(unbounded below). A point outside it is at least ``inflation_m`` from the trunk, so
"outside every inflated cylinder" implies "clearance ≥ inflation" (conservative only in
the thin ring around the top rim, where the exact offset surface is rounded).

Collision checks are exact, not sampled: :func:`segment_hits_cylinders` intersects a
straight segment with each inflated cylinder analytically (the interval where the
horizontal distance is below the radius, a quadratic in the segment parameter,
intersected with the interval where the segment is below the top);
:func:`segment_hits_cylinder` is its scalar twin and :class:`GridChecker` the grid of
candidate trunks that the planner's validators (:mod:`ground_station.rrt`) query.

Polylines: :func:`split_segments` (equal parts below a step), :func:`polyline_length`,
:func:`path_yaw` (heading along a path, blended into a goal heading) and
:func:`distance_to_polyline_m`. Clearance: :func:`horizontal_clearance_m` (the flight
metrics' ``min_clearance_m``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocol.forest import Forest
from protocol.frames import wrap_angle_rad

FloatArray = npt.NDArray[np.float64]

#: Within this of a half-turn, :func:`path_yaw` turns clockwise into the goal heading, rad.
HALF_TURN_TOL_RAD = 1e-9

# ---------------------------------------------------------------------------
# Cylinders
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


class GridChecker:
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


_CLEARANCE_BLOCK = 2048
"""Points per block in :func:`horizontal_clearance_m`."""


def horizontal_clearance_m(points_m: npt.ArrayLike, trunks: InflatedTrunks) -> FloatArray:
    """Horizontal distance from each point to the nearest cylinder's side surface, m.

    Only the cylinders whose top is at or above the point count (``z <= top``); a point above
    every one gets ``inf``. Negative inside a cylinder. With ``inflation_m = 0`` this is the
    distance to the nearest trunk surface.

    Args:
        points_m: (N, 3) positions, world ENU, m.
        trunks: The cylinders.

    Returns:
        (N,) distances, m.
    """
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    out = np.full(len(p), np.inf)
    if len(trunks.radii_m) == 0:
        return out
    cx, cy = trunks.centers_xy_m[:, 0], trunks.centers_xy_m[:, 1]
    # In blocks of points, so the (points × trunks) temporaries stay small: a whole flight
    # (20 000 points × the paper forest's 200 trunks) at once took 0.52 s in a fresh process
    # and 0.18 s warm, in blocks 0.10–0.12 s (measured here, 2026-12-25).
    for lo in range(0, len(p), _CLEARANCE_BLOCK):
        b = p[lo:lo + _CLEARANCE_BLOCK]
        d = np.hypot(b[:, 0:1] - cx, b[:, 1:2] - cy) - trunks.radii_m
        d[b[:, 2:3] > trunks.tops_m] = np.inf
        out[lo:lo + len(b)] = d.min(axis=1)
    return out


# ---------------------------------------------------------------------------
# Polylines
# ---------------------------------------------------------------------------


def split_segments(waypoints_m: npt.ArrayLike, max_step_m: float) -> npt.NDArray[np.float64]:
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
    goal takes exactly (the shorter way round; clockwise for a half-turn). The result is
    unwrapped (no 2π jumps between neighbours).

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
        turn = wrap_angle_rad(goal_yaw_rad - heading)
        # A goal opposite the path heading (a half-turn, to HALF_TURN_TOL_RAD) blends clockwise,
        # not whichever way rounding puts it.
        turn = np.where(turn > np.pi - HALF_TURN_TOL_RAD, turn - 2.0 * np.pi, turn)
        heading = heading + weight * turn
    return np.unwrap(heading)


def polyline_length(waypoints_m: npt.ArrayLike) -> float:
    """Length of an (N, 3) polyline, m."""
    w = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum())


def distance_to_polyline_m(points_m: npt.ArrayLike, polyline_m: npt.ArrayLike) -> FloatArray:
    """Distance of each point (N, 3) to a polyline (M, 3) (its nearest segment), m."""
    points = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    polyline = np.asarray(polyline_m, dtype=np.float64).reshape(-1, 3)
    if len(polyline) == 1:
        return np.asarray(np.linalg.norm(points - polyline[0], axis=1), dtype=np.float64)
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    best = np.full(len(points), np.inf)
    for k in range(len(a)):
        t = np.clip(((points - a[k]) @ ab[k]) / denom[k], 0.0, 1.0)
        d = np.linalg.norm(points - (a[k] + t[:, None] * ab[k]), axis=1)
        best = np.minimum(best, d)
    return best
