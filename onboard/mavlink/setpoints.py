"""SET_POSITION_TARGET_LOCAL_NED → a world ENU offboard setpoint for the autopilot (pure).

Accepted (:mod:`protocol.px4`): the ``type_mask`` values of
:data:`~protocol.px4.SETPOINT_TYPE_MASKS` (position; velocity; position + velocity;
position + velocity + acceleration; each with yaw or yaw rate; and position alone), frames
LOCAL_NED and BODY_NED. BODY_NED is the vehicle's heading frame (forward/right/down): the
position is an offset from the current position, velocity and acceleration are rotated by
the current heading, the yaw is relative to the current heading, as PX4 does. A NED yaw rate
(clockwise) is the negative ENU one, in either frame. ``time_boot_ms`` becomes the setpoint's
stamp (:func:`onboard.offboard.setpoint_time_s` decides whether it is one of our clock).
"""

from __future__ import annotations

import math
from typing import Any

from onboard.offboard import OffboardSetpoint
from protocol import frames
from protocol.messages import VehicleState
from protocol.px4 import MAV_FRAME_LOCAL_NED, SETPOINT_FRAMES, SETPOINT_TYPE_MASKS

Vec3 = tuple[float, float, float]


class InvalidFieldError(ValueError):
    """A decoded message carries a value we cannot use (non-finite, out of range)."""


def unsupported_reason(coordinate_frame: int, type_mask: int) -> str | None:
    """Why a setpoint's frame or mask is not accepted (None: accepted)."""
    if coordinate_frame not in SETPOINT_FRAMES:
        return f"setpoint frame {coordinate_frame} unsupported"
    if type_mask & 0xFFFF not in SETPOINT_TYPE_MASKS:
        return f"setpoint type_mask {type_mask & 0xFFFF} unsupported"
    return None


def _finite(values: Vec3) -> Vec3:
    x, y, z = (float(v) for v in values)
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise InvalidFieldError("non-finite setpoint")
    return (x, y, z)


def _angle(value: float) -> float:
    if not math.isfinite(value):
        raise InvalidFieldError("non-finite setpoint")
    return float(value)


def setpoint_to_world(m: Any, state: VehicleState | None) -> OffboardSetpoint | None:
    """Convert an accepted SET_POSITION_TARGET_LOCAL_NED (:func:`unsupported_reason`) to ENU.

    Args:
        m: The decoded pymavlink message.
        state: The latest vehicle state (BODY_NED needs it), or None.

    Returns:
        The setpoint, or None for BODY_NED without a vehicle state.

    Raises:
        InvalidFieldError: A used field is not finite.
    """
    used = SETPOINT_TYPE_MASKS[m.type_mask & 0xFFFF]
    pos = _finite((m.x, m.y, m.z)) if used.position else None
    vel = _finite((m.vx, m.vy, m.vz)) if used.velocity else None
    acc = _finite((m.afx, m.afy, m.afz)) if used.acceleration else None
    yaw = _angle(m.yaw) if used.yaw else None
    rate = -_angle(m.yaw_rate) if used.yaw_rate else None
    stamp_s = m.time_boot_ms / 1000.0
    if m.coordinate_frame == MAV_FRAME_LOCAL_NED:
        return OffboardSetpoint(
            _ned_to_enu(pos), _ned_to_enu(vel), _ned_to_enu(acc),
            None if yaw is None else float(frames.yaw_ned_to_enu_rad(yaw)), rate, stamp_s)
    if state is None:
        return None
    heading_enu = frames.yaw_rad_from_quat_xyzw_scalar(state.quat_world_xyzw)
    turn = frames.quat_xyzw_from_yaw_rad(heading_enu)

    def body(v: Vec3 | None) -> Vec3 | None:
        if v is None:
            return None
        w = frames.rotate_vector_xyzw(turn, frames.frd_to_flu(v))
        return (float(w[0]), float(w[1]), float(w[2]))

    offset = body(pos)
    if offset is not None:
        p = state.pos_world_m
        offset = (p[0] + offset[0], p[1] + offset[1], p[2] + offset[2])
    # Body yaw is clockwise (FRD): a positive yaw turns right, i.e. ENU yaw decreases.
    yaw_enu = None if yaw is None else frames.wrap_angle_rad_scalar(heading_enu - yaw)
    return OffboardSetpoint(offset, body(vel), body(acc), yaw_enu, rate, stamp_s)


def _ned_to_enu(v: Vec3 | None) -> Vec3 | None:
    if v is None:
        return None
    e, n, u = frames.ned_to_enu(v)
    return (float(e), float(n), float(u))
