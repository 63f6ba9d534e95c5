"""Time-indexed reference (p*(t), ψ*(t)) for the controller, in sim time (pure).

A mission plan becomes a list of :class:`Segment` objects, each a function of its own
local time ``tau`` in ``[0, duration_s]``:

* :func:`path_segment` — a planned leg flown at (at most) the cruise speed, its yaw
  interpolated between waypoint headings, each waypoint interval stretched so that
  the yaw rate stays within the limit;
* :func:`hold_segment` — hold a pose (inspection dwell);
* :func:`turn_segment` — turn in place between two headings at the yaw-rate limit;
* :func:`scan_segment` — hold position and rotate 360° × turns (scenario 3);
* :func:`orbit_segment` — circle (scenario 4) or helix (scenario 5) around a trunk axis
  with +x pointing at the axis (ψ = bearing from the axis + π), angular rate limited
  by both the speed and the yaw-rate limit.

:class:`ReferenceFollower` turns sim time and the vehicle's measured pose into the
setpoint to stream. It advances a reference clock with sim time (never the wall clock),
but never lets the carrot lead the vehicle by more than ``trust_radius_m``: the clock
stalls while the vehicle lags, and the commanded point is clamped onto the sphere of
that radius around the vehicle if the vehicle has drifted off. Inspection holds are
released by one of two rules: ``"hold"`` (default: the view pose held within 0.1 m
and 5° for ``dwell_s`` of accumulated sim time) or ``"paper"`` (the paper's rule: the
next target as soon as the vehicle is within 1 m).

Frames and units: world ENU, m, s, rad (yaw counter-clockwise from +x).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocol.frames import wrap_angle_rad_scalar
from protocol.setpoints import ground_trust_radius_m

logger = logging.getLogger(__name__)

#: Default cruise speed along planned legs, m/s (issue 5).
DEFAULT_CRUISE_M_S = 0.5
#: Default yaw-rate limit, rad/s (45°/s, issue 5).
DEFAULT_YAW_RATE_RAD_S = math.radians(45.0)
#: Default carrot lead bound, m: the margin inside the vehicle's default trust radius
#: (``protocol.setpoints``; the executor uses the vehicle's own ``OFB_TRUST_RAD`` when it answers).
DEFAULT_TRUST_RADIUS_M = ground_trust_radius_m()
#: The default "hold" release rule's tolerances.
HOLD_POS_TOL_M = 0.1
HOLD_YAW_TOL_RAD = math.radians(5.0)
#: The paper's release distance, m.
PAPER_RELEASE_M = 1.0

Sampler = Callable[[float], tuple[npt.NDArray[np.float64], float]]


@dataclass(frozen=True, slots=True, eq=False)
class Segment:
    """One piece of the reference, parameterised by its local time.

    Attributes:
        kind: ``"path"``, ``"hold"``, ``"turn"``, ``"scan"`` or ``"orbit"``.
        duration_s: Nominal duration, s (for holds with a release rule: the dwell).
        sample: ``tau -> (position (3,) world ENU m, yaw ENU rad)``, tau clamped to
            ``[0, duration_s]``.
        release: For holds: ``None`` (timed), ``"hold"`` or ``"paper"``.
        label: Free text for progress reports (e.g. ``"inspect target 3"``).
    """

    kind: str
    duration_s: float
    sample: Sampler
    release: str | None = None
    label: str = ""

    def at(self, tau_s: float) -> tuple[npt.NDArray[np.float64], float]:
        """Sample at local time ``tau_s`` (clamped to the segment)."""
        return self.sample(min(max(tau_s, 0.0), self.duration_s))

    @property
    def start(self) -> tuple[npt.NDArray[np.float64], float]:
        """(position, yaw) at the start."""
        return self.at(0.0)

    @property
    def end(self) -> tuple[npt.NDArray[np.float64], float]:
        """(position, yaw) at the end."""
        return self.at(self.duration_s)


def _check_limits(speed_m_s: float, yaw_rate_rad_s: float) -> None:
    if not (speed_m_s > 0 and math.isfinite(speed_m_s)):
        raise ValueError(f"speed must be > 0 m/s, got {speed_m_s}")
    if not (yaw_rate_rad_s > 0 and math.isfinite(yaw_rate_rad_s)):
        raise ValueError(f"yaw rate must be > 0 rad/s, got {yaw_rate_rad_s}")


def path_segment(
    waypoints_m: npt.ArrayLike,
    yaw_rad: npt.ArrayLike,
    *,
    speed_m_s: float = DEFAULT_CRUISE_M_S,
    yaw_rate_rad_s: float = DEFAULT_YAW_RATE_RAD_S,
    label: str = "",
) -> Segment:
    """A leg along a polyline: linear in position and in (unwrapped) yaw per interval.

    Interval i lasts ``max(length_i / speed, |Δψ_i| / yaw_rate)``, so neither limit is
    exceeded anywhere.

    Args:
        waypoints_m: (N, 3) polyline, world ENU, m (e.g. ``PlannedPath.waypoints_m``).
        yaw_rad: (N,) heading per waypoint, ENU rad; unwrapped here.
        speed_m_s: Speed limit, m/s.
        yaw_rate_rad_s: Yaw-rate limit, rad/s.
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
    t_knots = np.concatenate([[0.0], np.cumsum(seg_dt)])

    def sample(tau: float) -> tuple[npt.NDArray[np.float64], float]:
        if len(w) == 1 or tau >= t_knots[-1]:
            return w[-1].copy(), float(yaw[-1])
        i = int(np.searchsorted(t_knots, tau, side="right") - 1)
        i = min(max(i, 0), len(seg_dt) - 1)
        f = 0.0 if seg_dt[i] == 0 else (tau - t_knots[i]) / seg_dt[i]
        return w[i] + f * (w[i + 1] - w[i]), float(yaw[i] + f * (yaw[i + 1] - yaw[i]))

    return Segment("path", float(t_knots[-1]), sample, label=label)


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
    return Segment("hold", float(dwell_s), lambda _tau: (p.copy(), yaw), release, label)


def turn_segment(
    pos_world_m: npt.ArrayLike,
    yaw_from_rad: float,
    yaw_to_rad: float,
    *,
    yaw_rate_rad_s: float = DEFAULT_YAW_RATE_RAD_S,
    label: str = "",
) -> Segment:
    """Turn in place the short way from ``yaw_from_rad`` to ``yaw_to_rad`` at the limit."""
    _check_limits(1.0, yaw_rate_rad_s)
    p = np.asarray(pos_world_m, dtype=np.float64).reshape(3).copy()
    # [−π, π): an exact half-turn goes clockwise (−π), as it always has.
    delta = -wrap_angle_rad_scalar(yaw_from_rad - yaw_to_rad)
    duration = abs(delta) / yaw_rate_rad_s

    def sample(tau: float) -> tuple[npt.NDArray[np.float64], float]:
        f = 1.0 if duration == 0 else tau / duration
        return p.copy(), float(yaw_from_rad + f * delta)

    return Segment("turn", duration, sample, label=label)


def scan_segment(
    pos_world_m: npt.ArrayLike,
    yaw_start_rad: float,
    *,
    yaw_rate_rad_s: float = math.radians(20.0),
    turns: float = 1.0,
    max_yaw_rate_rad_s: float = DEFAULT_YAW_RATE_RAD_S,
    label: str = "",
) -> Segment:
    """Hold position and rotate 360° × ``turns`` (counter-clockwise for a positive rate).

    Args:
        pos_world_m: (3,) position, world ENU, m.
        yaw_start_rad: Initial heading, ENU rad.
        yaw_rate_rad_s: Signed rotation rate, rad/s; |rate| ≤ ``max_yaw_rate_rad_s``.
        turns: Number of full turns (> 0).
        max_yaw_rate_rad_s: Yaw-rate limit, rad/s.
        label: Progress text.
    """
    if not 0 < abs(yaw_rate_rad_s) <= max_yaw_rate_rad_s:
        raise ValueError(
            f"|yaw_rate_rad_s| must be in (0, {max_yaw_rate_rad_s:.4f}], got {yaw_rate_rad_s}"
        )
    if not turns > 0:
        raise ValueError(f"turns must be > 0, got {turns}")
    p = np.asarray(pos_world_m, dtype=np.float64).reshape(3).copy()
    duration = 2 * math.pi * turns / abs(yaw_rate_rad_s)
    return Segment(
        "scan", duration, lambda tau: (p.copy(), float(yaw_start_rad + yaw_rate_rad_s * tau)),
        label=label,
    )  # fmt: skip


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
    label: str = "",
) -> Segment:
    """Circle (``z_end_m`` None or equal) or helix around a vertical axis, +x at the axis.

    Position: ``c + r (cos θ, sin θ)``, z linear in θ; yaw ψ = θ + π (the body +x axis
    points from the vehicle to the axis). θ advances at the constant rate
    ``min(speed / sqrt(r² + (dz/dθ)²), yaw_rate)``, so neither limit is exceeded.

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
    omega = min(speed_m_s / math.hypot(radius_m, dz_dtheta), yaw_rate_rad_s)
    duration = sweep / omega
    sign = -1.0 if clockwise else 1.0

    def sample(tau: float) -> tuple[npt.NDArray[np.float64], float]:
        theta_rel = omega * tau
        theta = start_bearing_rad + sign * theta_rel
        pos = np.array(
            [c[0] + radius_m * math.cos(theta), c[1] + radius_m * math.sin(theta),
             z_start_m + dz_dtheta * theta_rel]
        )  # fmt: skip
        return pos, float(theta + math.pi)

    return Segment("orbit", duration, sample, label=label)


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
    """

    pos_world_m: tuple[float, float, float]
    yaw_enu_rad: float
    segment_index: int
    label: str
    done: bool
    clamped: bool
    planned_pos_world_m: tuple[float, float, float] | None = None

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
        #: Indices of the segments with a release rule that have been released.
        self.released: list[int] = []

    @property
    def done(self) -> bool:
        """True once every segment is complete."""
        return self.index >= len(self.segments)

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
            ``pos_world_m``.
        """
        p = np.asarray(pos_world_m, dtype=np.float64).reshape(3)
        dt = 0.0 if self._last_t_s is None else max(0.0, t_sim_s - self._last_t_s)
        self._last_t_s = t_sim_s if self._last_t_s is None else max(self._last_t_s, t_sim_s)
        remaining = dt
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

        if self.done:
            target, yaw = self.segments[-1].end
            index, label = len(self.segments), "done"
        else:
            seg = self.segments[self.index]
            target, yaw = seg.at(self.tau_s)
            index, label = self.index, seg.label
        planned = (float(target[0]), float(target[1]), float(target[2]))
        offset = target - p
        dist = float(np.linalg.norm(offset))
        clamped = dist > self.trust_radius_m
        if clamped:
            target = p + offset * (self.trust_radius_m / dist)
        return ReferenceSample(
            pos_world_m=(float(target[0]), float(target[1]), float(target[2])),
            yaw_enu_rad=float(yaw),
            segment_index=index,
            label=label,
            done=self.done,
            clamped=clamped,
            planned_pos_world_m=planned,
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
            return 0.0  # the vehicle is off: hold the clock (the output is clamped)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if np.linalg.norm(seg.at(mid)[0] - p) <= self.trust_radius_m:
                lo = mid
            else:
                hi = mid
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
    """Problems where a segment does not start where the previous one ended.

    Args:
        segments: The plan.
        tol_m: Position tolerance, m; headings must agree within 1e-6 rad (mod 2π).

    Returns:
        One line per gap (empty when the plan is continuous).
    """
    problems = []
    for i in range(1, len(segments)):
        (p_end, y_end), (p_start, y_start) = segments[i - 1].end, segments[i].start
        gap = float(np.linalg.norm(p_end - p_start))
        dyaw = abs(wrap_angle_rad_scalar(y_start - y_end))
        if gap > tol_m or dyaw > 1e-6:
            problems.append(f"segment {i - 1} -> {i}: position gap {gap:.3g} m, yaw {dyaw:.3g} rad")
    return problems
