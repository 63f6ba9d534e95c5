"""Offboard setpoints in world ENU and their evaluation at the autopilot's tick (pure).

An :class:`OffboardSetpoint` is what a SET_POSITION_TARGET_LOCAL_NED asks for, already
converted to world ENU at the MAVLink boundary (:mod:`onboard.mavlink.setpoints`): a
position, a velocity and an acceleration (each optional, in the combinations PX4 accepts,
:data:`protocol.px4.SETPOINT_TYPE_MASKS`), a yaw or a yaw rate, and the sender's time stamp.

The autopilot evaluates the latest setpoint at its own tick, so the reference flown does not
depend on when a frame happened to arrive (:func:`evaluate_at`): with
``Δt = clamp(t − t_sp, 0, MAX_EXTRAPOLATION_S)``,

- ``p = p_sp + v_sp·Δt + ½·a_sp·Δt²`` and ``v = v_sp + a_sp·Δt`` (the acceleration is held),
- ``yaw = yaw_sp + yaw_rate_sp·Δt``.

``t_sp`` is the setpoint's ``time_boot_ms`` when it is a time of this vehicle's sim clock
(within :data:`MAX_EXTRAPOLATION_S` of the arrival, :func:`setpoint_time_s`); a stamp from
another clock (MAVSDK stamps its own monotonic time, which PX4 ignores) counts as the
arrival time.

A setpoint stamped for a later time than its arrival (a *stamped preview*: the ground station
sends the planned reference a little ahead of its time) waits in a :class:`SetpointQueue`
until its time comes, and is flown from then on — never earlier, so it is no lead. With
setpoints that arrive before their time, what is flown at a tick does not depend on how late
each one was. A velocity-only setpoint has no position: the autopilot integrates one
(:func:`integrate`), and a yaw-rate setpoint without a yaw integrates the yaw reference.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from protocol.frames import wrap_angle_rad_scalar

logger = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]

MAX_EXTRAPOLATION_S = 0.5
"""Longest time a setpoint is extrapolated past its stamp, s (and the largest stamp age)."""
MAX_QUEUED = 64
"""Most setpoints that wait for their time in a :class:`SetpointQueue` (flood bound)."""


@dataclass(frozen=True, slots=True)
class OffboardSetpoint:
    """An offboard setpoint in world ENU.

    Attributes:
        pos_world_m: Position, m (None: velocity only, the position is integrated onboard).
        vel_world_m_s: Velocity (feed-forward), m/s, or None.
        acc_world_m_s2: Acceleration (feed-forward), m/s², or None.
        yaw_enu_rad: Yaw, rad (None: integrate the yaw rate, or keep the yaw reference).
        yaw_rate_enu_rad_s: Yaw rate, ENU (counter-clockwise), rad/s, or None.
        stamp_s: The sender's ``time_boot_ms``, s (None: the arrival time).
    """

    pos_world_m: Vec3 | None
    vel_world_m_s: Vec3 | None = None
    acc_world_m_s2: Vec3 | None = None
    yaw_enu_rad: float | None = None
    yaw_rate_enu_rad_s: float | None = None
    stamp_s: float | None = None

    def invalid_reason(self) -> str | None:
        """Why the setpoint cannot be flown (None: it can): non-finite or mis-sized parts."""
        vectors = (self.pos_world_m, self.vel_world_m_s, self.acc_world_m_s2)
        if all(v is None for v in vectors[:2]):
            return "setpoint without position or velocity"
        for v in vectors:
            if v is not None and (len(v) != 3 or not all(math.isfinite(x) for x in v)):
                return "setpoint not finite"
        for a in (self.yaw_enu_rad, self.yaw_rate_enu_rad_s):
            if a is not None and not math.isfinite(a):
                return "setpoint not finite"
        return None


@dataclass(frozen=True, slots=True)
class Evaluated:
    """A setpoint evaluated at a tick (world ENU; None: the part is not given)."""

    pos_world_m: Vec3 | None
    vel_world_m_s: Vec3 | None
    acc_world_m_s2: Vec3 | None
    yaw_enu_rad: float | None
    yaw_rate_enu_rad_s: float | None


def setpoint_time_s(stamp_s: float | None, arrival_s: float) -> float:
    """The sim time a setpoint's values hold at: its stamp if it can be one, else its arrival.

    Args:
        stamp_s: The setpoint's ``time_boot_ms``, s, or None.
        arrival_s: Sim time of arrival, s.
    """
    if stamp_s is None or not math.isfinite(stamp_s):
        return arrival_s
    if abs(arrival_s - stamp_s) > MAX_EXTRAPOLATION_S:
        return arrival_s
    return stamp_s


def _axpy(a: float, x: Vec3, y: Vec3) -> Vec3:
    return (y[0] + a * x[0], y[1] + a * x[1], y[2] + a * x[2])


def evaluate_at(sp: OffboardSetpoint, t_sp_s: float, t_s: float) -> Evaluated:
    """The setpoint's values at sim time ``t_s`` (see the module docstring).

    Args:
        sp: The setpoint.
        t_sp_s: The time its values hold at, s (:func:`setpoint_time_s`).
        t_s: Sim time of the tick, s.
    """
    dt = min(max(t_s - t_sp_s, 0.0), MAX_EXTRAPOLATION_S)
    v, a = sp.vel_world_m_s, sp.acc_world_m_s2
    pos = sp.pos_world_m
    if pos is not None:
        if v is not None:
            pos = _axpy(dt, v, pos)
        if a is not None:
            pos = _axpy(0.5 * dt * dt, a, pos)
    if v is not None and a is not None:
        v = _axpy(dt, a, v)
    yaw = sp.yaw_enu_rad
    rate = sp.yaw_rate_enu_rad_s
    if yaw is not None and rate is not None:
        yaw = wrap_angle_rad_scalar(yaw + rate * dt)
    return Evaluated(pos, v, a, yaw, rate)


def integrate(pos_world_m: Vec3, vel_world_m_s: Vec3, dt_s: float) -> Vec3:
    """One step of a velocity-only setpoint's position reference: ``p + v·dt``."""
    return _axpy(dt_s, vel_world_m_s, pos_world_m)


class SetpointQueue:
    """The setpoint flown now and those stamped for later, each flown from its own time.

    :meth:`push` a setpoint with the time its values hold at (:func:`setpoint_time_s`) and
    its arrival; :meth:`advance` at every tick makes the latest setpoint whose time has come
    the current one. A setpoint drops every queued one stamped at or after its own time (the
    newest word on the reference holds from its time on); one that is current at once (its
    time has come) drops every queued one too (those were sent before it: none is flown after
    it). The first setpoint of a stream is
    current at once even when stamped ahead (there is nothing else to fly; it is held, not
    extrapolated backwards). At most :data:`MAX_QUEUED` wait; beyond, the earliest is dropped
    (counted in :attr:`dropped`, logged).
    """

    def __init__(self) -> None:
        self.current: OffboardSetpoint | None = None
        self.current_t_s = 0.0  # the time the current setpoint's values hold at, s
        self._ahead: list[tuple[float, OffboardSetpoint]] = []  # by time, ascending
        self.dropped = 0  # setpoints dropped unflown because MAX_QUEUED were waiting

    @property
    def queued(self) -> int:
        """Setpoints waiting for their time."""
        return len(self._ahead)

    def clear(self) -> None:
        """Forget every setpoint (a new stream begins)."""
        self.current, self.current_t_s, self._ahead = None, 0.0, []

    def push(self, sp: OffboardSetpoint, t_sp_s: float, arrival_s: float) -> None:
        """A new setpoint whose values hold at ``t_sp_s``, arrived at ``arrival_s`` (s)."""
        while self._ahead and self._ahead[-1][0] >= t_sp_s:
            self._ahead.pop()
        if t_sp_s <= arrival_s or self.current is None:
            self.current, self.current_t_s = sp, t_sp_s
            self._ahead.clear()  # what is left was stamped before it: never flown after it
            return
        self._ahead.append((t_sp_s, sp))
        if len(self._ahead) > MAX_QUEUED:
            del self._ahead[0]
            self.dropped += 1
            if self.dropped == 1 or self.dropped % 1000 == 0:
                logger.warning("setpoint queue full (%d stamped ahead): the earliest dropped "
                               "unflown (%d so far)", MAX_QUEUED, self.dropped)

    def advance(self, t_s: float) -> None:
        """Make the latest setpoint whose time is at or before ``t_s`` the current one."""
        due = 0
        while due < len(self._ahead) and self._ahead[due][0] <= t_s:
            due += 1
        if due:
            self.current_t_s, self.current = self._ahead[due - 1]
            del self._ahead[:due]
