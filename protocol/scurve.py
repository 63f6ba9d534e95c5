"""Jerk-limited rest-to-rest motion along one coordinate (the S-curve), pure.

:func:`scurve` plans the time-optimal motion over a distance ``D >= 0`` from rest to rest
with ``|v| <= v_max``, ``|a| <= a_max`` and ``|j| <= j_max``: seven phases of constant jerk
(+J, 0, −J, cruise, −J, 0, +J); a short distance lowers the peak velocity (and, shorter
still, the peak acceleration), in closed form. :class:`SCurve` evaluates
``s(t), ṡ(t), s̈(t)``; velocity and acceleration are 0 at both ends, so profiles placed back
to back are continuous up to the acceleration.

The reference generator (:mod:`ground_station.reference`) uses it as a time warp of each
piece of its geometry (a straight run of a polyline, a turn, a scan, an orbit), in whatever
unit that piece is parameterised by; the onboard mission flight (:mod:`onboard.mission`) uses
it as the time law of each leg between two mission items, as PX4 generates its own
trajectory between waypoints. It lives in :mod:`protocol` so both sides share one profile.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

# The planned motion's default limits, shared by the ground station's reference
# (:class:`ground_station.reference.Limits`) and the vehicle's own mission flight
# (:class:`onboard.mission.MissionLimits`); a mission file may set its own acceleration and jerk.

#: Default cruise speed along planned legs, m/s.
DEFAULT_CRUISE_M_S = 0.5
#: Default yaw-rate limit, rad/s (45°/s).
DEFAULT_YAW_RATE_RAD_S = math.radians(45.0)
#: Default acceleration limit, m/s² (|a*|, the vector): about a 3° tilt from hover. It was
#: 1 m/s² until 2026-12-25; 0.5 m/s² with the jerk below keeps the RL policy's arrivals
#: at view poses within 3 cm (README, "The reference and the setpoints it streams").
DEFAULT_ACCEL_LIMIT_M_S2 = 0.5
#: Default jerk limit, m/s³: the full acceleration in 0.25 s (5 m/s³ until 2026-12-25).
DEFAULT_JERK_LIMIT_M_S3 = 2.0
#: Default yaw-acceleration limit, rad/s² (90°/s²: the 45°/s yaw rate in 0.5 s).
DEFAULT_YAW_ACCEL_LIMIT_RAD_S2 = math.radians(90.0)
#: Default yaw-jerk limit, rad/s³ (360°/s³: the yaw acceleration in 0.25 s).
DEFAULT_YAW_JERK_LIMIT_RAD_S3 = math.radians(360.0)


@dataclass(frozen=True, slots=True)
class SCurve:
    """A planned rest-to-rest profile (build it with :func:`scurve`).

    Attributes:
        distance: Total distance D (the profile's own unit).
        duration_s: Total time, s.
        peak_velocity: The cruise (or peak) velocity reached, unit/s.
        t_knots: Start of each constant-jerk phase (and the end), s.
        jerks: Jerk of each phase, unit/s³.
        states: (s, v, a) at the start of each phase.
    """

    distance: float
    duration_s: float
    peak_velocity: float
    t_knots: tuple[float, ...]
    jerks: tuple[float, ...]
    states: tuple[tuple[float, float, float], ...]

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(s, ṡ, s̈) at time ``t_s`` (clamped to ``[0, duration_s]``)."""
        if t_s >= self.duration_s:
            return self.distance, 0.0, 0.0
        if t_s <= 0.0:
            return 0.0, 0.0, 0.0
        k = bisect.bisect_right(self.t_knots, t_s) - 1
        s0, v0, a0 = self.states[k]
        j, dt = self.jerks[k], t_s - self.t_knots[k]
        return (s0 + v0 * dt + a0 * dt * dt / 2 + j * dt ** 3 / 6,
                v0 + a0 * dt + j * dt * dt / 2, a0 + j * dt)


def _accel_times(v: float, a_max: float, j_max: float) -> tuple[float, float]:
    """(jerk time, constant-acceleration time) of the rise from rest to ``v``."""
    if v * j_max >= a_max * a_max:
        return a_max / j_max, v / a_max - a_max / j_max
    return math.sqrt(v / j_max), 0.0


def scurve(distance: float, v_max: float, a_max: float, j_max: float) -> SCurve:
    """The time-optimal jerk-limited rest-to-rest profile over ``distance``.

    Args:
        distance: D >= 0 (any unit: m, rad, s of a base time).
        v_max, a_max, j_max: Limits on |ṡ|, |s̈|, |s⃛| (> 0, may be ``inf`` for none but
            ``v_max``).

    Raises:
        ValueError: a negative or non-finite distance, or a limit that is not > 0.
    """
    if not (distance >= 0 and math.isfinite(distance)):
        raise ValueError(f"distance must be finite and >= 0, got {distance}")
    if not (v_max > 0 and math.isfinite(v_max) and a_max > 0 and j_max > 0):
        raise ValueError(f"limits must be > 0 (v finite), got {v_max}, {a_max}, {j_max}")
    a_max = min(a_max, 1e9)
    j_max = min(j_max, 1e12)
    v = v_max
    tj, ta = _accel_times(v, a_max, j_max)
    if v * (2 * tj + ta) > distance:  # cruise never reached: lower the peak velocity
        v = (distance * math.sqrt(j_max) / 2) ** (2 / 3)  # triangular acceleration
        if v * j_max > a_max * a_max:  # trapezoidal acceleration: v²/A + vA/J = D
            r = a_max / j_max
            v = a_max / 2 * (-r + math.sqrt(r * r + 4 * distance / a_max))
        tj, ta = _accel_times(v, a_max, j_max)
    rise = 2 * tj + ta
    cruise = max(0.0, (distance - v * rise) / v) if v > 0 else 0.0
    durations = (tj, ta, tj, cruise, tj, ta, tj)
    jerks = (j_max, 0.0, -j_max, 0.0, -j_max, 0.0, j_max)
    knots, states = [0.0], [(0.0, 0.0, 0.0)]
    s0, v0, a0 = 0.0, 0.0, 0.0
    for dt, j in zip(durations, jerks, strict=True):
        s0, v0, a0 = (s0 + v0 * dt + a0 * dt * dt / 2 + j * dt ** 3 / 6,
                      v0 + a0 * dt + j * dt * dt / 2, a0 + j * dt)
        knots.append(knots[-1] + dt)
        states.append((s0, v0, a0))
    return SCurve(distance=float(distance), duration_s=knots[-1], peak_velocity=v,
                  t_knots=tuple(knots), jerks=jerks, states=tuple(states[:-1]))
