"""SET_POSITION_TARGET_LOCAL_NED → a world ENU setpoint for the autopilot (pure).

Accepted (:mod:`protocol.px4`): ``type_mask`` :data:`~protocol.px4.TYPE_MASK_POSITION_YAW`
(position + yaw) or :data:`~protocol.px4.TYPE_MASK_POSITION` (position), frames LOCAL_NED and
BODY_NED (an offset in the vehicle's heading frame, forward/right/down, from the current
position; yaw relative to the current heading, as PX4 does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol import frames
from protocol.messages import VehicleState
from protocol.px4 import (
    MAV_FRAME_LOCAL_NED,
    SETPOINT_FRAMES,
    SETPOINT_TYPE_MASKS,
    TYPE_MASK_POSITION_YAW,
)

Vec3 = tuple[float, float, float]


class InvalidFieldError(ValueError):
    """A decoded message carries a value we cannot use (non-finite, out of range)."""


@dataclass(frozen=True, slots=True)
class WorldSetpoint:
    """A setpoint in world ENU: position, m, and yaw, rad (None: keep the current yaw)."""

    pos_world_m: Vec3
    yaw_enu_rad: float | None


def unsupported_reason(coordinate_frame: int, type_mask: int) -> str | None:
    """Why a setpoint's frame or mask is not accepted (None: accepted)."""
    if coordinate_frame not in SETPOINT_FRAMES:
        return f"setpoint frame {coordinate_frame} unsupported"
    if type_mask & 0xFFFF not in SETPOINT_TYPE_MASKS:
        return f"setpoint type_mask {type_mask & 0xFFFF} unsupported"
    return None


def setpoint_to_world(
    coordinate_frame: int,
    type_mask: int,
    xyz: Vec3,
    yaw_ned_rad: float,
    state: VehicleState | None,
) -> WorldSetpoint | None:
    """Convert an accepted setpoint (see :func:`unsupported_reason`) to world ENU.

    Returns:
        The setpoint, or None for BODY_NED without a vehicle state.

    Raises:
        InvalidFieldError: A non-finite position (or yaw, when used).
    """
    x, y, z = (float(v) for v in xyz)
    use_yaw = type_mask & 0xFFFF == TYPE_MASK_POSITION_YAW
    if not all(math.isfinite(v) for v in (x, y, z)) or (use_yaw and not math.isfinite(yaw_ned_rad)):
        raise InvalidFieldError("non-finite setpoint")
    if coordinate_frame == MAV_FRAME_LOCAL_NED:
        east, north, up = frames.ned_to_enu((x, y, z))
        yaw_enu = float(frames.yaw_ned_to_enu_rad(yaw_ned_rad)) if use_yaw else None
        return WorldSetpoint((float(east), float(north), float(up)), yaw_enu)
    if state is None:
        return None
    heading_enu = frames.yaw_rad_from_quat_xyzw_scalar(state.quat_world_xyzw)
    offset_flu = frames.frd_to_flu((x, y, z))
    offset_world = frames.rotate_vector_xyzw(frames.quat_xyzw_from_yaw_rad(heading_enu), offset_flu)
    p = state.pos_world_m
    pos = (p[0] + float(offset_world[0]), p[1] + float(offset_world[1]),
           p[2] + float(offset_world[2]))
    # Body yaw is clockwise (FRD): a positive yaw turns right, i.e. ENU yaw decreases.
    yaw = frames.wrap_angle_rad_scalar(heading_enu - yaw_ned_rad) if use_yaw else None
    return WorldSetpoint(pos, yaw)
