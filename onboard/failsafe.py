"""Pure failsafe pieces of the autopilot: events, setpoint checks, the runtime-assurance monitor.

Everything here takes plain values and sim time; nothing reads a clock. The autopilot state
machine (:mod:`onboard.autopilot`) composes them. Events are typed objects; the onboard node
turns each into a MAVLink ``STATUSTEXT`` (``severity`` is a ``MAV_SEVERITY`` value and
``text`` fits the 50-character field).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from protocol.messages import VehicleState
from protocol.setpoints import ASSURANCE_MAX_POS_ERR_M

Vec3 = tuple[float, float, float]


class Severity(IntEnum):
    """MAVLink ``MAV_SEVERITY``."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True, slots=True)
class Event:
    """Something the operator should hear about (a STATUSTEXT), at sim time ``t_sim_s``.

    Attributes:
        t_sim_s: Sim time of the event, s.
        text: Human-readable text, at most 50 characters (the STATUSTEXT field).
        severity: ``MAV_SEVERITY`` of the message.
    """

    t_sim_s: float
    text: str
    severity: Severity = Severity.INFO

    def __post_init__(self) -> None:
        """Keep the text within STATUSTEXT's 50 characters."""
        if len(self.text) > 50:
            object.__setattr__(self, "text", self.text[:50])


@dataclass(frozen=True, slots=True)
class ModeChanged(Event):
    """The flight mode changed (``text`` names old → new and why)."""


@dataclass(frozen=True, slots=True)
class ArmingChanged(Event):
    """Armed or disarmed."""


@dataclass(frozen=True, slots=True)
class FailsafeTriggered(Event):
    """A failsafe fired (offboard loss, GCS link loss, ...)."""


@dataclass(frozen=True, slots=True)
class SetpointRejected(Event):
    """An offboard setpoint was refused (outside the geofence, not finite)."""


@dataclass(frozen=True, slots=True)
class SetpointClamped(Event):
    """The offboard setpoint lies beyond the trust radius and is being clamped to it."""


@dataclass(frozen=True, slots=True)
class ControllerTakeover(Event):
    """Runtime assurance switched to the classical controller."""


@dataclass(frozen=True, slots=True)
class CrashDetected(Event):
    """The sim reported a collision: disarmed, motors stopped."""


@dataclass(frozen=True, slots=True)
class RestartDetected(Event):
    """A process of the vehicle restarted: this autopilot in the air (it holds), or the
    simulator (its step counter went back; the vehicle is on the ground at its spawn point)."""


@dataclass(frozen=True, slots=True)
class CommandDenied(Event):
    """A command was refused (pre-arm failure, wrong state)."""


@dataclass(frozen=True, slots=True)
class Geofence:
    """An axis-aligned box in the world ENU frame.

    Attributes:
        min_world_m: Lower corner (x, y, z), m.
        max_world_m: Upper corner (x, y, z), m.
    """

    min_world_m: Vec3 = (-15.0, -15.0, 0.0)
    max_world_m: Vec3 = (15.0, 15.0, 5.0)

    def __post_init__(self) -> None:
        """Reject an empty or non-finite box."""
        for lo, hi in zip(self.min_world_m, self.max_world_m, strict=True):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"Geofence must satisfy min < max per axis, got {self}")

    def contains(self, pos_world_m: Vec3) -> bool:
        """True if the point lies inside the box (boundary included)."""
        return all(
            lo <= v <= hi
            for v, lo, hi in zip(pos_world_m, self.min_world_m, self.max_world_m, strict=True)
        )


def clamp_to_trust_radius(
    setpoint_world_m: Vec3, pos_world_m: Vec3, trust_radius_m: float
) -> tuple[Vec3, bool]:
    """Pull a setpoint to within ``trust_radius_m`` of the vehicle, along the line to it.

    Args:
        setpoint_world_m: Requested position, world ENU, m.
        pos_world_m: Vehicle position, world ENU, m.
        trust_radius_m: Largest allowed distance, m.

    Returns:
        (reference, clamped): the setpoint itself when near enough, else the point at
        ``trust_radius_m`` from the vehicle towards it; and whether clamping happened.
    """
    d = (
        setpoint_world_m[0] - pos_world_m[0],
        setpoint_world_m[1] - pos_world_m[1],
        setpoint_world_m[2] - pos_world_m[2],
    )
    dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if dist <= trust_radius_m:
        return setpoint_world_m, False
    k = trust_radius_m / dist
    return (pos_world_m[0] + k * d[0], pos_world_m[1] + k * d[1], pos_world_m[2] + k * d[2]), True


@dataclass(frozen=True, slots=True)
class AssuranceLimits:
    """Limits beyond which the primary controller is deemed faulty (runtime assurance).

    Attributes:
        max_tilt_rad: Largest tilt of body z from world z, rad.
        max_rate_rad_s: Largest body-rate norm, rad/s.
        max_pos_err_m: Largest distance to the (trust-radius-clamped) reference, m
            (:data:`protocol.setpoints.ASSURANCE_MAX_POS_ERR_M`, the training termination
            radius).
    """

    max_tilt_rad: float = math.radians(60.0)
    max_rate_rad_s: float = 15.0
    max_pos_err_m: float = ASSURANCE_MAX_POS_ERR_M


def controller_fault(
    motor_rpm: tuple[float, ...],
    state: VehicleState,
    reference_pos_world_m: Vec3,
    limits: AssuranceLimits,
) -> str | None:
    """Check a controller's output and the flight state against the assurance limits.

    Args:
        motor_rpm: The controller's command, rpm.
        state: The state it answered.
        reference_pos_world_m: The reference it was given, world ENU, m.
        limits: The limits.

    Returns:
        None when healthy, else a short reason (≤ 30 characters).
    """
    if len(motor_rpm) != 4 or not all(math.isfinite(v) for v in motor_rpm):
        return "non-finite output"
    qx, qy, _, _ = state.quat_world_xyzw
    cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)
    if cos_tilt < math.cos(limits.max_tilt_rad):
        return f"tilt {math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt)))):.0f} deg"
    rate = math.sqrt(sum(w * w for w in state.omega_body_rad_s))
    if rate > limits.max_rate_rad_s:
        return f"rate {rate:.1f} rad/s"
    err = math.dist(state.pos_world_m, reference_pos_world_m)
    if err > limits.max_pos_err_m:
        return f"pos error {err:.2f} m"
    return None
