"""Time-indexed reference (p*, v*, a*, ψ*, ψ̇*)(t) for the controller, in sim time (pure).

A mission plan becomes a list of :class:`Segment` objects, each a function of its own
local time ``tau`` in ``[0, duration_s]`` that yields a :class:`RefPoint` (position,
velocity, acceleration, yaw, yaw rate; :meth:`Segment.at` keeps the (position, yaw) pair):

* :func:`path_segment` — a planned leg along its polyline, at (at most) the cruise speed,
  its yaw interpolated between waypoint headings;
* :func:`hold_segment` — hold a pose (inspection dwell);
* :func:`turn_segment` — turn in place between two headings;
* :func:`scan_segment` — hold position and rotate 360° × turns (scenario 3);
* :func:`orbit_segment` — circle (scenario 4) or helix (scenario 5) around a trunk axis
  with +x pointing at the axis (ψ = bearing from the axis + π).

Dynamic limits (:class:`Limits`, defaults :data:`DEFAULT_LIMITS`): besides the speed and
yaw-rate limits, every segment keeps |a*| ≤ 0.5 m/s², |da*/dt| ≤ 2 m/s³ (a mission may set
its own: ``accel_limit_m_s2``, ``jerk_limit_m_s3``), |ψ̈*| ≤ 90°/s² and
|d³ψ*/dt³| ≤ 360°/s³, and starts and ends at rest (v* = a* = 0, ψ̇* = 0), so a chain of
segments is continuous in position, velocity and acceleration. Each segment is its
geometry (unchanged: the polyline, the circle or helix, the heading law) flown with a
jerk-limited rest-to-rest time warp (:mod:`protocol.scurve`):

* a path is cut into *runs*, maximal stretches over which the planned rate of change is
  constant (a straight piece of the polyline at one speed and one yaw rate: collinear
  waypoints at the same heading merge); each run is an S-curve from rest to rest over its
  constant-speed timing (``length / speed`` or ``|Δψ| / yaw_rate``, whichever is longer, per
  interval, as before), so the vehicle stops at every corner and wherever the yaw rate
  changes (the heading blend before a view pose), and the reference stays *on* the
  polyline (no corner blending: the planner's clearance holds unchanged; deviation is
  float rounding, < 1e-9 m);
* a turn or scan is an S-curve in yaw at the yaw-rate (scan: its own rate) limit;
* an orbit is an S-curve in the bearing θ: ramp-in, the constant angular rate (speed and
  yaw-rate limited, as before, and kept where the centripetal acceleration r ω² ≤ a/2 and
  r ω³ ≤ j/2), ramp-out; the tangential ramp is bounded so the total acceleration and jerk
  (centripetal included) stay within the limits.

:class:`ReferenceFollower` turns sim time and the vehicle's measured pose into the
setpoint to stream. It advances a reference clock with sim time (never the wall clock),
but never lets the carrot lead the vehicle by more than ``trust_radius_m``: the clock
stalls while the vehicle lags, and the commanded point is clamped onto the sphere of
that radius around the vehicle if the vehicle has drifted off. Inspection holds are
released by one of two rules: ``"hold"`` (default: the view pose held within 0.1 m
and 5° for ``dwell_s`` of accumulated sim time) or ``"paper"`` (the paper's rule: the
next target as soon as the vehicle is within 1 m). The derivatives it returns are those
of the clock it actually ran: see :meth:`ReferenceFollower.update`.

Frames and units: world ENU, m, s, rad (yaw counter-clockwise from +x).
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocol.frames import wrap_angle_rad_scalar
from protocol.scurve import (
    DEFAULT_ACCEL_LIMIT_M_S2,
    DEFAULT_CRUISE_M_S,
    DEFAULT_JERK_LIMIT_M_S3,
    DEFAULT_YAW_ACCEL_LIMIT_RAD_S2,
    DEFAULT_YAW_JERK_LIMIT_RAD_S3,
    DEFAULT_YAW_RATE_RAD_S,
    SCurve,
    scurve,
)
from protocol.setpoints import ground_trust_radius_m

logger = logging.getLogger(__name__)

#: Default carrot lead bound, m: the margin inside the vehicle's default trust radius
#: (``protocol.setpoints``; the executor uses the vehicle's own ``OFB_TRUST_RAD`` when it answers).
DEFAULT_TRUST_RADIUS_M = ground_trust_radius_m()
#: The default "hold" release rule's tolerances.
HOLD_POS_TOL_M = 0.1
HOLD_YAW_TOL_RAD = math.radians(5.0)
#: The paper's release distance, m.
PAPER_RELEASE_M = 1.0
#: Relative tolerance under which two path intervals' rates count as equal (one run).
_SAME_RATE_REL = 1e-9

FloatArray = npt.NDArray[np.float64]
_ZERO3 = np.zeros(3)


@dataclass(frozen=True, slots=True)
class Limits:
    """The reference's dynamic limits beyond speed and yaw rate (all > 0).

    Attributes:
        accel_m_s2: |a*|, m/s².
        jerk_m_s3: |da*/dt|, m/s³.
        yaw_accel_rad_s2: |ψ̈*|, rad/s².
        yaw_jerk_rad_s3: |d³ψ*/dt³|, rad/s³.
    """

    accel_m_s2: float = DEFAULT_ACCEL_LIMIT_M_S2
    jerk_m_s3: float = DEFAULT_JERK_LIMIT_M_S3
    yaw_accel_rad_s2: float = DEFAULT_YAW_ACCEL_LIMIT_RAD_S2
    yaw_jerk_rad_s3: float = DEFAULT_YAW_JERK_LIMIT_RAD_S3

    def __post_init__(self) -> None:
        for name in ("accel_m_s2", "jerk_m_s3", "yaw_accel_rad_s2", "yaw_jerk_rad_s3"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"Limits.{name} must be finite and > 0, got {value}")


DEFAULT_LIMITS = Limits()


@dataclass(frozen=True, slots=True, eq=False)
class RefPoint:
    """The reference at one instant: world ENU, m, m/s, m/s², rad, rad/s.

    Attributes:
        pos: (3,) position p*.
        vel: (3,) velocity v* = dp*/dt.
        acc: (3,) acceleration a* = dv*/dt.
        yaw: Heading ψ* (continuous, not wrapped).
        yaw_rate: ψ̇*.
    """

    pos: FloatArray
    vel: FloatArray
    acc: FloatArray
    yaw: float
    yaw_rate: float


def _still(pos: FloatArray, yaw: float) -> RefPoint:
    return RefPoint(pos.copy(), _ZERO3.copy(), _ZERO3.copy(), float(yaw), 0.0)


Profile = Callable[[float], RefPoint]


@dataclass(frozen=True, slots=True, eq=False)
class Segment:
    """One piece of the reference, parameterised by its local time.

    Attributes:
        kind: ``"path"``, ``"hold"``, ``"turn"``, ``"scan"`` or ``"orbit"``.
        duration_s: Nominal duration, s (for holds with a release rule: the dwell).
        profile: ``tau -> RefPoint`` for tau in ``[0, duration_s]``.
        release: For holds: ``None`` (timed), ``"hold"`` or ``"paper"``.
        label: Free text for progress reports (e.g. ``"inspect target 3"``).
    """

    kind: str
    duration_s: float
    profile: Profile
    release: str | None = None
    label: str = ""

    def sample_full(self, tau_s: float) -> RefPoint:
        """The reference (with its derivatives) at local time ``tau_s``, clamped to the
        segment (at rest outside it: every segment starts and ends at rest)."""
        return self.profile(min(max(tau_s, 0.0), self.duration_s))

    def at(self, tau_s: float) -> tuple[FloatArray, float]:
        """(position, yaw) at local time ``tau_s`` (clamped to the segment)."""
        point = self.sample_full(tau_s)
        return point.pos, point.yaw

    @property
    def start(self) -> tuple[FloatArray, float]:
        """(position, yaw) at the start."""
        return self.at(0.0)

    @property
    def end(self) -> tuple[FloatArray, float]:
        """(position, yaw) at the end."""
        return self.at(self.duration_s)


def _check_limits(speed_m_s: float, yaw_rate_rad_s: float) -> None:
    if not (speed_m_s > 0 and math.isfinite(speed_m_s)):
        raise ValueError(f"speed must be > 0 m/s, got {speed_m_s}")
    if not (yaw_rate_rad_s > 0 and math.isfinite(yaw_rate_rad_s)):
        raise ValueError(f"yaw rate must be > 0 rad/s, got {yaw_rate_rad_s}")


def _ratio(limit: float, rate: float) -> float:
    """``limit / |rate|`` (inf for no rate): a limit on the warp of a piece moving at ``rate``."""
    return limit / abs(rate) if rate != 0.0 else math.inf


@dataclass(frozen=True, slots=True)
class _Run:
    """A stretch of a path at constant planned rate: from (p0, ψ0) to (p1, ψ1)."""

    t0_s: float
    warp: SCurve  # in s of the constant-speed base timing
    p0: FloatArray
    p1: FloatArray
    yaw0: float
    yaw1: float

    def point(self, t_s: float) -> RefPoint:
        s, ds, dds = self.warp.at(t_s - self.t0_s)
        f = s / self.warp.distance  # a run is never empty (its base time is > 0)
        delta = self.p1 - self.p0
        rate, yaw_rate = delta / self.warp.distance, (self.yaw1 - self.yaw0) / self.warp.distance
        return RefPoint(self.p0 + f * delta, rate * ds, rate * dds,
                        self.yaw0 + f * (self.yaw1 - self.yaw0), yaw_rate * ds)


def _runs(w: FloatArray, yaw: FloatArray, seg_dt: FloatArray, limits: Limits) -> list[_Run]:
    """Merge intervals of equal rate into runs and give each its rest-to-rest warp."""
    bounds: list[tuple[int, int]] = []  # (first waypoint, last waypoint) of each run
    rate_of_run: FloatArray | None = None
    for i in np.flatnonzero(seg_dt > 0):
        rate = np.append(w[i + 1] - w[i], yaw[i + 1] - yaw[i]) / seg_dt[i]
        same = rate_of_run is not None and bounds[-1][1] == i and \
            np.linalg.norm(rate - rate_of_run) <= _SAME_RATE_REL * (1 + np.linalg.norm(rate))
        if same:
            bounds[-1] = (bounds[-1][0], int(i) + 1)
        else:
            bounds.append((int(i), int(i) + 1))
            rate_of_run = rate
    runs, t0 = [], 0.0
    for a, b in bounds:
        base_s = float(seg_dt[a:b].sum())
        speed = float(np.linalg.norm(w[b] - w[a])) / base_s
        yaw_rate = float(yaw[b] - yaw[a]) / base_s
        # The warp's time is the base timing's: its rate is at most 1 (the planned speed and
        # yaw rate), its acceleration and jerk scaled by the run's speed and yaw rate.
        accel = min(_ratio(limits.accel_m_s2, speed), _ratio(limits.yaw_accel_rad_s2, yaw_rate))
        jerk = min(_ratio(limits.jerk_m_s3, speed), _ratio(limits.yaw_jerk_rad_s3, yaw_rate))
        warp = scurve(base_s, 1.0, accel, jerk)
        runs.append(_Run(t0, warp, w[a].copy(), w[b].copy(), float(yaw[a]), float(yaw[b])))
        t0 += warp.duration_s
    return runs


def path_segment(
    waypoints_m: npt.ArrayLike,
    yaw_rad: npt.ArrayLike,
    *,
    speed_m_s: float = DEFAULT_CRUISE_M_S,
    yaw_rate_rad_s: float = DEFAULT_YAW_RATE_RAD_S,
    limits: Limits = DEFAULT_LIMITS,
    label: str = "",
) -> Segment:
    """A leg along a polyline: on the polyline, yaw linear in arc length per interval.

    The constant-speed timing of interval i is ``max(length_i / speed, |Δψ_i| / yaw_rate)``;
    runs of intervals with the same rate (see the module doc) are flown with a jerk-limited
    rest-to-rest warp of that timing, so neither the speed, the yaw rate nor ``limits`` is
    exceeded anywhere, and the leg stops at every corner.

    Args:
        waypoints_m: (N, 3) polyline, world ENU, m (e.g. ``PlannedPath.waypoints_m``).
        yaw_rad: (N,) heading per waypoint, ENU rad; unwrapped here.
        speed_m_s: Speed limit, m/s.
        yaw_rate_rad_s: Yaw-rate limit, rad/s.
        limits: Acceleration and jerk limits.
        label: Progress text.

    Returns:
        The segment.
    """
    _check_limits(speed_m_s, yaw_rate_rad_s)
    w = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    yaw = np.unwrap(np.asarray(yaw_rad, dtype=np.float64).reshape(-1))
    if len(w) != len(yaw) or len(w) == 0:
        raise ValueError(f"need N >= 1 waypoints and N yaws, got {len(w)} and {len(yaw)}")
    seg_len = np.linalg.norm(np.diff(w, axis=0), axis=1)
    seg_dt = np.maximum(seg_len / speed_m_s, np.abs(np.diff(yaw)) / yaw_rate_rad_s)
    runs = _runs(w, yaw, seg_dt, limits)
    starts = [run.t0_s for run in runs]
    duration = runs[-1].t0_s + runs[-1].warp.duration_s if runs else 0.0
    end = _still(w[-1], float(yaw[-1]))

    def profile(tau: float) -> RefPoint:
        if not runs or tau >= duration:
            return _still(end.pos, end.yaw)
        return runs[max(0, bisect.bisect_right(starts, tau) - 1)].point(tau)

    return Segment("path", float(duration), profile, label=label)


def hold_segment(
    pos_world_m: npt.ArrayLike,
    yaw_enu_rad: float,
    dwell_s: float,
    *,
    release: str | None = "hold",
    label: str = "",
) -> Segment:
    """Hold a pose for ``dwell_s``; with a release rule the follower gates it.

    Args:
        pos_world_m: (3,) position, world ENU, m.
        yaw_enu_rad: Heading, ENU rad.
        dwell_s: Hold time, s (>= 0).
        release: ``None`` (timed), ``"hold"`` (pose held within tolerance for
            ``dwell_s``) or ``"paper"`` (released as soon as within 1 m).
        label: Progress text.
    """
    if release not in {None, "hold", "paper"}:
        raise ValueError(f"release must be None, 'hold' or 'paper', got {release!r}")
    if not dwell_s >= 0:
        raise ValueError(f"dwell_s must be >= 0, got {dwell_s}")
    p = np.asarray(pos_world_m, dtype=np.float64).reshape(3).copy()
    yaw = float(yaw_enu_rad)
    return Segment("hold", float(dwell_s), lambda _tau: _still(p, yaw), release, label)


def _yaw_sweep(kind: str, pos_world_m: npt.ArrayLike, yaw0: float, delta: float, *,
               rate_rad_s: float, limits: Limits, label: str) -> Segment:
    """Rotate in place by ``delta`` rad, peak rate ``rate_rad_s``, from rest to rest."""
    p = np.asarray(pos_world_m, dtype=np.float64).reshape(3).copy()
    sign = 1.0 if delta >= 0 else -1.0
    warp = scurve(abs(delta), rate_rad_s, limits.yaw_accel_rad_s2, limits.yaw_jerk_rad_s3)

    def profile(tau: float) -> RefPoint:
        s, ds, _ = warp.at(tau)
        yaw = yaw0 + delta if tau >= warp.duration_s else yaw0 + sign * s
        return RefPoint(p.copy(), _ZERO3.copy(), _ZERO3.copy(), float(yaw), sign * ds)

    return Segment(kind, warp.duration_s, profile, label=label)


def turn_segment(
    pos_world_m: npt.ArrayLike,
    yaw_from_rad: float,
    yaw_to_rad: float,
    *,
    yaw_rate_rad_s: float = DEFAULT_YAW_RATE_RAD_S,
    limits: Limits = DEFAULT_LIMITS,
    label: str = "",
) -> Segment:
    """Turn in place the short way from ``yaw_from_rad`` to ``yaw_to_rad`` (S-curve in yaw)."""
    _check_limits(1.0, yaw_rate_rad_s)
    # [−π, π): an exact half-turn goes clockwise (−π), as it always has.
    delta = -wrap_angle_rad_scalar(yaw_from_rad - yaw_to_rad)
    return _yaw_sweep("turn", pos_world_m, float(yaw_from_rad), delta,
                      rate_rad_s=yaw_rate_rad_s, limits=limits, label=label)


def scan_segment(
    pos_world_m: npt.ArrayLike,
    yaw_start_rad: float,
    *,
    yaw_rate_rad_s: float = math.radians(20.0),
    turns: float = 1.0,
    max_yaw_rate_rad_s: float = DEFAULT_YAW_RATE_RAD_S,
    limits: Limits = DEFAULT_LIMITS,
    label: str = "",
) -> Segment:
    """Hold position and rotate 360° × ``turns`` (counter-clockwise for a positive rate).

    Args:
        pos_world_m: (3,) position, world ENU, m.
        yaw_start_rad: Initial heading, ENU rad.
        yaw_rate_rad_s: Signed cruise rotation rate, rad/s; |rate| ≤ ``max_yaw_rate_rad_s``.
        turns: Number of full turns (> 0).
        max_yaw_rate_rad_s: Yaw-rate limit, rad/s.
        limits: Yaw acceleration and jerk limits of the ramp-in and ramp-out.
        label: Progress text.
    """
    if not 0 < abs(yaw_rate_rad_s) <= max_yaw_rate_rad_s:
        raise ValueError(
            f"|yaw_rate_rad_s| must be in (0, {max_yaw_rate_rad_s:.4f}], got {yaw_rate_rad_s}"
        )
    if not turns > 0:
        raise ValueError(f"turns must be > 0, got {turns}")
    delta = math.copysign(2 * math.pi * turns, yaw_rate_rad_s)
    return _yaw_sweep("scan", pos_world_m, float(yaw_start_rad), delta,
                      rate_rad_s=abs(yaw_rate_rad_s), limits=limits, label=label)


def orbit_segment(
    center_xy_m: npt.ArrayLike,
    radius_m: float,
    *,
    z_start_m: float,
    z_end_m: float | None = None,
    turns: float = 1.0,
    speed_m_s: float = DEFAULT_CRUISE_M_S,
    start_bearing_rad: float = 0.0,
    clockwise: bool = False,
    yaw_rate_rad_s: float = DEFAULT_YAW_RATE_RAD_S,
    limits: Limits = DEFAULT_LIMITS,
    label: str = "",
) -> Segment:
    """Circle (``z_end_m`` None or equal) or helix around a vertical axis, +x at the axis.

    Position: ``c + r (cos θ, sin θ)``, z linear in θ; yaw ψ = θ + π (the body +x axis
    points from the vehicle to the axis). θ cruises at the rate
    ``ω = min(speed / sqrt(r² + (dz/dθ)²), yaw_rate, sqrt(a / 2r), cbrt(j / 2r))`` between a
    jerk-limited ramp-in from rest and ramp-out to rest; the ramp's θ̈ and θ⃛ are bounded
    so that |a*| (tangential and centripetal), |da*/dt|, |ψ̈*| and |ψ⃛*| stay within
    ``limits``.

    Args:
        center_xy_m: (2,) axis position (x, y), world ENU, m (e.g. a trunk's centre).
        radius_m: Horizontal distance from the axis, m (> 0).
        z_start_m: Altitude at the start, m.
        z_end_m: Altitude at the end, m (helix); None: constant altitude (circle).
        turns: Laps (circle) or turns (helix: ``|z_end - z_start| / pitch``), > 0.
        speed_m_s: Speed limit along the curve, m/s.
        start_bearing_rad: θ at the start: the bearing of the vehicle from the axis, rad.
        clockwise: Direction seen from above.
        yaw_rate_rad_s: Yaw-rate limit, rad/s.
        limits: Acceleration and jerk limits.
        label: Progress text.
    """
    _check_limits(speed_m_s, yaw_rate_rad_s)
    if not radius_m > 0:
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    if not turns > 0:
        raise ValueError(f"turns must be > 0, got {turns}")
    c = np.asarray(center_xy_m, dtype=np.float64).reshape(2).copy()
    z_end = z_start_m if z_end_m is None else z_end_m
    sweep = 2 * math.pi * turns
    dz_dtheta = (z_end - z_start_m) / sweep
    r, rho = radius_m, math.hypot(radius_m, dz_dtheta)  # |dp/dθ| = rho, |d²p/dθ²| = r
    acc, jerk = limits.accel_m_s2, limits.jerk_m_s3
    omega = min(speed_m_s / rho, yaw_rate_rad_s, math.sqrt(acc / (2 * r)),
                (jerk / (2 * r)) ** (1 / 3))
    # |a|² = (r θ̇²)² + (rho θ̈)²; |j| ≤ r θ̇³ + 3 r θ̇ θ̈ + rho θ⃛ (the three terms of d³p/dt³).
    theta_acc = min(limits.yaw_accel_rad_s2, math.sqrt(acc ** 2 - (r * omega ** 2) ** 2) / rho,
                    (jerk - r * omega ** 3) / (6 * r * omega))
    theta_jerk = min(limits.yaw_jerk_rad_s3,
                     (jerk - r * omega ** 3 - 3 * r * omega * theta_acc) / rho)
    warp = scurve(sweep, omega, theta_acc, theta_jerk)
    sign = -1.0 if clockwise else 1.0

    def profile(tau: float) -> RefPoint:
        theta_rel, w, dw = warp.at(tau)
        if tau >= warp.duration_s:
            theta_rel = sweep
        theta = start_bearing_rad + sign * theta_rel
        cos, sin = math.cos(theta), math.sin(theta)
        pos = np.array([c[0] + r * cos, c[1] + r * sin, z_start_m + dz_dtheta * theta_rel])
        vel = np.array([-r * sin * sign * w, r * cos * sign * w, dz_dtheta * w])
        acc = np.array([-r * cos * w * w - r * sin * sign * dw,
                        -r * sin * w * w + r * cos * sign * dw, dz_dtheta * dw])
        return RefPoint(pos, vel, acc, float(theta + math.pi), sign * w)

    return Segment("orbit", warp.duration_s, profile, label=label)


Vec3 = tuple[float, float, float]


def _vec3(v: npt.ArrayLike) -> Vec3:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True, slots=True)
class ReferenceSample:
    """The setpoint for one control instant.

    Attributes:
        pos_world_m: (x, y, z) commanded position, world ENU, m.
        yaw_enu_rad: Commanded heading, ENU rad (continuous, not wrapped).
        segment_index: Index of the active segment (``len(segments)`` once done).
        label: The active segment's label.
        done: True once every segment is complete (the last pose is then held).
        clamped: True when the carrot was pulled back to the trust radius.
        planned_pos_world_m: The reference as planned at the follower's clock, before the
            trust-radius clamp, world ENU, m (equals ``pos_world_m`` unless ``clamped``).
        vel_world_m_s: Velocity feed-forward v*, world ENU, m/s (of the clock as run: see
            :meth:`ReferenceFollower.update`).
        acc_world_m_s2: Acceleration feed-forward a*, world ENU, m/s².
        yaw_rate_enu_rad_s: Yaw-rate feed-forward ψ̇*, ENU rad/s.
    """

    pos_world_m: Vec3
    yaw_enu_rad: float
    segment_index: int
    label: str
    done: bool
    clamped: bool
    planned_pos_world_m: Vec3 | None = None
    vel_world_m_s: Vec3 = (0.0, 0.0, 0.0)
    acc_world_m_s2: Vec3 = (0.0, 0.0, 0.0)
    yaw_rate_enu_rad_s: float = 0.0

    @property
    def planned(self) -> tuple[float, float, float]:
        """The planned position (before the clamp), world ENU, m."""
        return self.planned_pos_world_m if self.planned_pos_world_m is not None \
            else self.pos_world_m


class ReferenceFollower:
    """Sim-time reference with a bounded carrot and gated inspection holds.

    Call :meth:`update` at every setpoint tick with the sim time read from telemetry
    and the measured pose; it never reads a clock of its own.
    """

    def __init__(
        self,
        segments: list[Segment],
        *,
        trust_radius_m: float = DEFAULT_TRUST_RADIUS_M,
        pos_tol_m: float = HOLD_POS_TOL_M,
        yaw_tol_rad: float = HOLD_YAW_TOL_RAD,
        paper_release_m: float = PAPER_RELEASE_M,
    ) -> None:
        """Build a follower over ``segments`` (flown in order, each end to next start)."""
        if not segments:
            raise ValueError("need at least one segment")
        if not trust_radius_m > 0:
            raise ValueError(f"trust_radius_m must be > 0, got {trust_radius_m}")
        self.segments = list(segments)
        self.trust_radius_m = trust_radius_m
        self.pos_tol_m = pos_tol_m
        self.yaw_tol_rad = yaw_tol_rad
        self.paper_release_m = paper_release_m
        self.index = 0
        self.tau_s = 0.0
        self._dwell_s = 0.0
        self._last_t_s: float | None = None
        #: Reference seconds per sim second of the last tick that advanced (1: on time).
        self.clock_rate = 1.0
        self._unused_s = 0.0
        #: Indices of the segments with a release rule that have been released.
        self.released: list[int] = []

    @property
    def done(self) -> bool:
        """True once every segment is complete."""
        return self.index >= len(self.segments)

    def hold(self, t_sim_s: float) -> None:
        """Let sim time pass up to ``t_sim_s`` without the reference moving (the vehicle is
        not following it): the next :meth:`update` advances only from there, gates included."""
        if self._last_t_s is not None:
            self._last_t_s = max(self._last_t_s, t_sim_s)

    def update(
        self, t_sim_s: float, pos_world_m: npt.ArrayLike, yaw_enu_rad: float
    ) -> ReferenceSample:
        """Advance to sim time ``t_sim_s`` and return the setpoint.

        Args:
            t_sim_s: Sim time from telemetry, s (non-decreasing; a step back is ignored).
            pos_world_m: (3,) measured position, world ENU, m.
            yaw_enu_rad: Measured heading, ENU rad.

        Returns:
            The setpoint; its position is never farther than ``trust_radius_m`` from
            ``pos_world_m``. Its derivatives are those of the clock as it actually ran:
            with ``r`` the reference time advanced per sim second this tick
            (:attr:`clock_rate`: 1 on time, below 1 while the carrot stalls at the trust
            radius, 0 while the clock is held; a tick with no sim time keeps the last),
            v* = r·v(τ), a* = r²·a(τ) (the ṙ term is unknown and left out) and
            ψ̇* = r·ψ̇(τ). A clamped setpoint (the clock held, the point pulled onto the
            sphere) and the done state carry zero derivatives: the reference is still.
        """
        p = np.asarray(pos_world_m, dtype=np.float64).reshape(3)
        dt = 0.0 if self._last_t_s is None else max(0.0, t_sim_s - self._last_t_s)
        self._last_t_s = t_sim_s if self._last_t_s is None else max(self._last_t_s, t_sim_s)
        remaining = dt
        self._unused_s = 0.0
        # Consume the elapsed sim time across as many segments as it covers.
        while not self.done:
            seg = self.segments[self.index]
            if seg.release is not None:  # a gated hold takes the rest of the tick
                if not self._gate(seg, p, yaw_enu_rad, remaining):
                    break
                remaining = 0.0
            else:
                remaining = self._advance(seg, p, remaining)
                if self.tau_s < seg.duration_s:
                    break
            self._next()

        if dt > 0.0:
            self.clock_rate = 1.0 - self._unused_s / dt
        if self.done:
            point = _still(*self.segments[-1].end)
            index, label = len(self.segments), "done"
        else:
            seg = self.segments[self.index]
            point = seg.sample_full(self.tau_s)
            index, label = self.index, seg.label
        target = point.pos
        offset = target - p
        dist = float(np.linalg.norm(offset))
        clamped = dist > self.trust_radius_m
        rate = 0.0 if clamped or self.done else self.clock_rate
        if clamped:
            target = p + offset * (self.trust_radius_m / dist)
        return ReferenceSample(
            pos_world_m=_vec3(target),
            yaw_enu_rad=float(point.yaw),
            segment_index=index,
            label=label,
            done=self.done,
            clamped=clamped,
            planned_pos_world_m=_vec3(point.pos),
            vel_world_m_s=_vec3(rate * point.vel),
            acc_world_m_s2=_vec3(rate * rate * point.acc),
            yaw_rate_enu_rad_s=rate * point.yaw_rate,
        )

    def _next(self) -> None:
        self.index += 1
        self.tau_s = 0.0
        self._dwell_s = 0.0

    def _advance(self, seg: Segment, p: npt.NDArray[np.float64], dt: float) -> float:
        """Move tau forward by up to dt, keeping the carrot within the trust radius.

        Returns the part of dt not used (the segment ended before it).
        """
        goal_tau = min(self.tau_s + dt, seg.duration_s)
        if np.linalg.norm(seg.at(goal_tau)[0] - p) <= self.trust_radius_m:
            used = goal_tau - self.tau_s
            self.tau_s = goal_tau
            return dt - used
        # Largest tau in [tau, goal_tau] whose carrot is still within the radius
        # (bisection; the carrot moves continuously along the segment).
        lo, hi = self.tau_s, goal_tau
        if np.linalg.norm(seg.at(lo)[0] - p) > self.trust_radius_m:
            self._unused_s = dt
            return 0.0  # the vehicle is off: hold the clock (the output is clamped)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if np.linalg.norm(seg.at(mid)[0] - p) <= self.trust_radius_m:
                lo = mid
            else:
                hi = mid
        self._unused_s = dt - (lo - self.tau_s)
        self.tau_s = lo
        return 0.0

    def _gate(self, seg: Segment, p: npt.NDArray[np.float64], yaw: float, dt: float) -> bool:
        """Release rule of a hold; True once released."""
        target, target_yaw = seg.at(0.0)
        dist = float(np.linalg.norm(target - p))
        if seg.release == "paper":
            released = dist <= self.paper_release_m
        else:
            yaw_err = abs(wrap_angle_rad_scalar(yaw - target_yaw))
            if dist <= self.pos_tol_m and yaw_err <= self.yaw_tol_rad:
                self._dwell_s += dt
            else:
                self._dwell_s = 0.0  # the pose must be held continuously
            released = self._dwell_s >= seg.duration_s - 1e-9 and (
                dist <= self.pos_tol_m and yaw_err <= self.yaw_tol_rad
            )
        if released:
            self.released.append(self.index)
            logger.info("released %s (segment %d)", seg.label or seg.kind, self.index)
        return released


def concatenate_check(segments: list[Segment], tol_m: float = 1e-6) -> list[str]:
    """Problems where a segment does not start as the previous one ended.

    Args:
        segments: The plan.
        tol_m: Position tolerance, m (and velocity, m/s, and acceleration, m/s²); headings
            must agree within 1e-6 rad (mod 2π), yaw rates within 1e-6 rad/s.

    Returns:
        One line per gap (empty when the plan is continuous in pose and its derivatives).
    """
    problems = []
    for i in range(1, len(segments)):
        end, start = segments[i - 1].sample_full(segments[i - 1].duration_s), \
            segments[i].sample_full(0.0)
        gaps = {"position": float(np.linalg.norm(end.pos - start.pos)),
                "velocity": float(np.linalg.norm(end.vel - start.vel)),
                "acceleration": float(np.linalg.norm(end.acc - start.acc))}
        dyaw = abs(wrap_angle_rad_scalar(start.yaw - end.yaw))
        dyaw_rate = abs(start.yaw_rate - end.yaw_rate)
        if max(gaps.values()) > tol_m or dyaw > 1e-6 or dyaw_rate > 1e-6:
            problems.append(f"segment {i - 1} -> {i}: position gap {gaps['position']:.3g} m, "
                            f"velocity {gaps['velocity']:.3g} m/s, acceleration "
                            f"{gaps['acceleration']:.3g} m/s², yaw {dyaw:.3g} rad, "
                            f"yaw rate {dyaw_rate:.3g} rad/s")
    return problems
