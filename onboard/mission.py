"""The vehicle's own flight of a mission (PX4's AUTO.MISSION), pure: steps, time in; reference out.

A mission is a tuple of :class:`MissionStep` (one per MAVLink mission item, same index,
converted to world ENU at the MAVLink boundary by :func:`onboard.mavlink.mission.step_of`).
:class:`MissionRunner` flies them as PX4 does, generating its own trajectory onboard: each
leg is a straight line from where the previous one ended to the item's position, timed by the
jerk-limited rest-to-rest S-curve of :mod:`protocol.scurve` (the same time law as the ground
station's reference) with the current cruise speed and :class:`MissionLimits`; the yaw turns at
the same time on an S-curve of its own. The reference carries the velocity, acceleration and
yaw-rate feed-forward of that profile.

=================== ===========================================================================
step                flown as
=================== ===========================================================================
TAKEOFF             vertical climb at the climb speed to the item's altitude
WAYPOINT            leg to the position; yaw: the item's, else facing along a leg longer than
                    ``face_leg_min_m`` (PX4 ``MPC_YAW_MODE`` 0), else kept; reached within the
                    acceptance radius once the profile has ended, then held ``hold_s``
LOITER              leg to the position (none: here), held ``hold_s``
DELAY               held where it is for ``hold_s``
LAND                leg to the position at the current altitude, then the autopilot's LAND
RTL                 the autopilot's RTL
SPEED               the cruise speed of the next legs (``DO_CHANGE_SPEED``)
YAW                 a turn in place (``CONDITION_YAW``), absolute or relative
=================== ===========================================================================

The runner does not avoid obstacles, as PX4's mission mode does not: a line through a trunk
is flown into the trunk, and the autopilot's crash detection reports the collision.
Positions are world ENU, m; yaw ENU (counter-clockwise from East), rad; times sim s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from onboard.controllers.base import Reference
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

Vec3 = tuple[float, float, float]


class StepKind(Enum):
    """What a mission step does."""

    TAKEOFF = "takeoff"
    WAYPOINT = "waypoint"
    LOITER = "loiter"
    DELAY = "delay"
    LAND = "land"
    RTL = "rtl"
    SPEED = "speed"
    YAW = "yaw"


@dataclass(frozen=True, slots=True)
class MissionStep:
    """One mission item in world terms.

    Attributes:
        seq: The item's index in the mission.
        kind: What it does.
        xy: Target east/north, world ENU, m (None: where the vehicle is).
        z: Target height, m: above home if ``z_relative``, else world z (None: keep).
        z_relative: ``z`` is relative to home (the position at arming).
        yaw_enu_rad: Yaw to hold at the target, rad (None: the default behaviour); for YAW
            the heading, or the signed turn if ``yaw_relative``.
        yaw_relative: YAW only: ``yaw_enu_rad`` is a turn (ENU sign), not a heading.
        yaw_rate_rad_s: YAW only: turn rate, rad/s (None: the default).
        hold_s: Time held at the target once reached, s.
        acceptance_m: Acceptance radius, m (None: the default).
        speed_m_s: SPEED only: the new cruise speed, m/s (None: back to the default; NaN: no
            change).
    """

    seq: int
    kind: StepKind
    xy: tuple[float, float] | None = None
    z: float | None = None
    z_relative: bool = True
    yaw_enu_rad: float | None = None
    yaw_relative: bool = False
    yaw_rate_rad_s: float | None = None
    hold_s: float = 0.0
    acceptance_m: float | None = None
    speed_m_s: float | None = None


@dataclass(frozen=True, slots=True)
class MissionLimits:
    """How the vehicle flies its missions (PX4's ``MPC_*`` / ``NAV_*`` equivalents).

    Attributes:
        cruise_speed_m_s: Default horizontal speed of a leg, m/s (``MPC_XY_CRUISE``).
        max_speed_m_s: Largest speed ``DO_CHANGE_SPEED`` may set, m/s.
        climb_speed_m_s: Speed of a take-off climb, m/s.
        accel_m_s2: Acceleration limit of a leg, m/s² (the ground station's default).
        jerk_m_s3: Jerk limit of a leg, m/s³ (the ground station's default).
        yaw_rate_rad_s: Default yaw rate of a turn, rad/s.
        yaw_accel_rad_s2: Yaw acceleration limit, rad/s².
        yaw_jerk_rad_s3: Yaw jerk limit, rad/s³.
        acceptance_radius_m: Default acceptance radius, m (``NAV_ACC_RAD``, scaled to a
            Crazyflie).
        face_leg_min_m: A leg without a yaw faces its direction if at least this long
            horizontally, m; a shorter one keeps the yaw.
    """

    cruise_speed_m_s: float = DEFAULT_CRUISE_M_S
    max_speed_m_s: float = 2.0
    climb_speed_m_s: float = 0.5
    accel_m_s2: float = DEFAULT_ACCEL_LIMIT_M_S2
    jerk_m_s3: float = DEFAULT_JERK_LIMIT_M_S3
    yaw_rate_rad_s: float = DEFAULT_YAW_RATE_RAD_S
    yaw_accel_rad_s2: float = DEFAULT_YAW_ACCEL_LIMIT_RAD_S2
    yaw_jerk_rad_s3: float = DEFAULT_YAW_JERK_LIMIT_RAD_S3
    acceptance_radius_m: float = 0.1
    face_leg_min_m: float = 0.5

    def __post_init__(self) -> None:
        """Every limit finite and > 0."""
        for name in self.__slots__:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"MissionLimits.{name} must be finite and > 0, got {value}")


class Action(Enum):
    """What a step asks the autopilot to do beyond the reference."""

    LAND = "land"
    RTL = "rtl"


@dataclass(frozen=True, slots=True)
class RunnerOutput:
    """One tick of the runner.

    Attributes:
        reference: The reference to fly this tick.
        reached: Items reached this tick (seq), oldest first.
        action: LAND / RTL for the autopilot to switch to (None: keep flying the mission).
    """

    reference: Reference
    reached: tuple[int, ...]
    action: Action | None


@dataclass(slots=True)
class _Leg:
    t0_s: float
    start: Vec3
    unit: Vec3
    target: Vec3
    profile: SCurve
    yaw0: float
    yaw_sign: float
    yaw_profile: SCurve
    arrived_s: float | None = None

    def done(self, t: float) -> bool:
        return t - self.t0_s >= max(self.profile.duration_s, self.yaw_profile.duration_s)


_NO_TURN = scurve(0.0, 1.0, 1.0, 1.0)


class MissionRunner:
    """Flies ``steps`` from ``start_index`` on (pure; one :meth:`update` per tick).

    Args:
        steps: The mission.
        start_index: The first step to fly.
        home: Home, world ENU, m (relative altitudes are above its z).
        start_pos: The reference position to start from (the hold position, or the vehicle's
            position on the ground), world ENU, m.
        start_yaw_rad: The yaw reference to start from, rad.
        t_s: Sim time of the start, s.
        limits: How to fly.
        takeoff_z: World z to climb to first, vertically (the vehicle starts on the ground
            and the mission has no take-off of its own), m; None: no climb.
    """

    def __init__(
        self, steps: tuple[MissionStep, ...], start_index: int, *, home: Vec3, start_pos: Vec3,
        start_yaw_rad: float, t_s: float, limits: MissionLimits | None = None,
        takeoff_z: float | None = None,
    ) -> None:
        self.steps = steps
        self.limits = limits if limits is not None else MissionLimits()
        self.index = start_index
        self.home = home
        self._pos: Vec3 = start_pos
        self._yaw = start_yaw_rad
        self._speed = self.limits.cruise_speed_m_s
        self._leg: _Leg | None = None
        self._takeoff_z = takeoff_z
        self._t_s = t_s

    @property
    def finished(self) -> bool:
        """True once every step has been flown."""
        return self.index >= len(self.steps)

    @property
    def current_seq(self) -> int:
        """The item being flown (the count once finished)."""
        return self.steps[self.index].seq if not self.finished else len(self.steps)

    def update(self, here: Vec3, t_s: float) -> RunnerOutput:
        """Advance to sim time ``t_s`` with the vehicle at ``here`` (world ENU, m)."""
        self._t_s = t_s
        reached: list[int] = []
        for _ in range(len(self.steps) + 2):  # zero-time steps (speed) chain within a tick
            if self._leg is None:
                if self._takeoff_z is not None:
                    x, y, _ = self._pos
                    self._leg = self._new_leg((x, y, self._takeoff_z), None, self.limits
                                              .climb_speed_m_s, t_s)
                elif self.finished:
                    return RunnerOutput(self._hold(), tuple(reached), None)
                else:
                    action = self._start_step(self.steps[self.index], t_s)
                    if action is not None or self._leg is None:
                        reached.append(self.steps[self.index].seq)
                        self.index += 1
                        if action is not None:
                            return RunnerOutput(self._hold(), tuple(reached), action)
                        continue
            leg = self._leg
            assert leg is not None
            ref = self._leg_reference(leg, t_s)
            if not self._arrived(leg, here, t_s):
                return RunnerOutput(ref, tuple(reached), None)
            self._pos, self._yaw, self._leg = leg.target, self._leg_yaw_end(leg), None
            if self._takeoff_z is not None:
                self._takeoff_z = None
                continue
            step = self.steps[self.index]
            reached.append(step.seq)
            self.index += 1
            if step.kind == StepKind.LAND:
                return RunnerOutput(self._hold(), tuple(reached), Action.LAND)
        return RunnerOutput(self._hold(), tuple(reached), None)

    # ---------------------------------------------------------------- steps
    def _start_step(self, step: MissionStep, t: float) -> Action | None:
        """Start flying ``step``; an action for the autopilot, or no leg for an instant step."""
        lim = self.limits
        kind = step.kind
        if kind == StepKind.SPEED:
            speed = step.speed_m_s
            if speed is None:
                self._speed = lim.cruise_speed_m_s
            elif math.isfinite(speed):
                self._speed = min(speed, lim.max_speed_m_s)
            return None
        if kind == StepKind.RTL:
            return Action.RTL
        if kind == StepKind.YAW:
            heading = step.yaw_enu_rad if step.yaw_enu_rad is not None else self._yaw
            if step.yaw_relative:
                self._leg = self._new_leg(self._pos, None, self._speed, t, turn=heading,
                                          yaw_rate=step.yaw_rate_rad_s)
            else:
                self._leg = self._new_leg(self._pos, heading, self._speed, t,
                                          yaw_rate=step.yaw_rate_rad_s)
            return None
        target = self._target(step)
        if kind == StepKind.TAKEOFF:
            x, y, _ = self._pos
            self._leg = self._new_leg((x, y, target[2]), step.yaw_enu_rad, lim.climb_speed_m_s, t)
            return None
        if kind == StepKind.LAND:
            x, y, _ = target
            target = (x, y, self._pos[2])
        yaw = step.yaw_enu_rad
        if yaw is None and kind == StepKind.WAYPOINT:
            dx, dy = target[0] - self._pos[0], target[1] - self._pos[1]
            if math.hypot(dx, dy) >= lim.face_leg_min_m:
                yaw = math.atan2(dy, dx)
        self._leg = self._new_leg(target, yaw, self._speed, t)
        return None

    def _target(self, step: MissionStep) -> Vec3:
        x, y = step.xy if step.xy is not None else (self._pos[0], self._pos[1])
        z = self._pos[2]
        if step.z is not None:
            z = self.home[2] + step.z if step.z_relative else step.z
        return (x, y, z)

    def _new_leg(self, target: Vec3, yaw: float | None, speed: float, t: float, *,
                 turn: float | None = None, yaw_rate: float | None = None) -> _Leg:
        lim = self.limits
        d = tuple(b - a for a, b in zip(self._pos, target, strict=True))
        dist = math.sqrt(sum(v * v for v in d))
        unit: Vec3 = (d[0] / dist, d[1] / dist, d[2] / dist) if dist > 1e-9 else (0.0, 0.0, 0.0)
        profile = scurve(dist, speed, lim.accel_m_s2, lim.jerk_m_s3)
        delta = turn if turn is not None else (
            wrap_angle_rad_scalar(yaw - self._yaw) if yaw is not None else 0.0)
        rate = yaw_rate if yaw_rate is not None and yaw_rate > 0.0 else lim.yaw_rate_rad_s
        yaw_profile = scurve(abs(delta), rate, lim.yaw_accel_rad_s2, lim.yaw_jerk_rad_s3) \
            if abs(delta) > 1e-9 else _NO_TURN
        return _Leg(t, self._pos, unit, target, profile, self._yaw,
                    1.0 if delta >= 0.0 else -1.0, yaw_profile)

    def _leg_reference(self, leg: _Leg, t: float) -> Reference:
        s, v, a = leg.profile.at(t - leg.t0_s)
        th, w, _ = leg.yaw_profile.at(t - leg.t0_s)
        ux, uy, uz = leg.unit
        x0, y0, z0 = leg.start
        return Reference(
            (x0 + ux * s, y0 + uy * s, z0 + uz * s),
            wrap_angle_rad_scalar(leg.yaw0 + leg.yaw_sign * th),
            (ux * v, uy * v, uz * v), (ux * a, uy * a, uz * a), leg.yaw_sign * w,
        )

    def _leg_yaw_end(self, leg: _Leg) -> float:
        return wrap_angle_rad_scalar(leg.yaw0 + leg.yaw_sign * leg.yaw_profile.distance)

    def _arrived(self, leg: _Leg, here: Vec3, t: float) -> bool:
        """The leg's profile has ended, the vehicle is within acceptance and has held."""
        if not leg.done(t):
            return False
        step = self.steps[self.index] if self._takeoff_z is None else None
        radius = self.limits.acceptance_radius_m
        hold = 0.0
        if step is not None:
            radius = step.acceptance_m if step.acceptance_m is not None else radius
            hold = step.hold_s
        if leg.arrived_s is None:
            if math.dist(here, leg.target) > radius:
                return False
            leg.arrived_s = t
        return t - leg.arrived_s >= hold

    def _hold(self) -> Reference:
        return Reference(self._pos, self._yaw, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
