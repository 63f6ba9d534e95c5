"""Telemetry of the onboard endpoint: which streams, how often, and their fields (pure).

Each ``*_fields`` function turns a vehicle state (world ENU, body FLU) into the NED/FRD fields
of one MAVLink message, in the order of pymavlink's ``*_encode`` after ``time_boot_ms``; the
endpoint (:mod:`onboard.mavlink.endpoint`) adds the time and encodes. All frame conversions go
through :mod:`protocol.frames`, latitude/longitude through :mod:`protocol.geodetic`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from pymavlink.dialects.v20 import common as mavlink

from onboard.controllers.base import Reference
from protocol import frames
from protocol.geodetic import GeodeticOrigin, geodetic
from protocol.messages import VehicleState
from protocol.px4 import SetpointFields, type_mask_of

Vec3 = tuple[float, float, float]

MSG_HEARTBEAT: int = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_SYS_STATUS: int = mavlink.MAVLINK_MSG_ID_SYS_STATUS
MSG_GPS_RAW_INT: int = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
MSG_ATTITUDE: int = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_ATTITUDE_QUATERNION: int = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
MSG_LOCAL_POSITION_NED: int = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL_POSITION_INT: int = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_VFR_HUD: int = mavlink.MAVLINK_MSG_ID_VFR_HUD
MSG_POSITION_TARGET_LOCAL_NED: int = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
MSG_AUTOPILOT_VERSION: int = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_HOME_POSITION: int = mavlink.MAVLINK_MSG_ID_HOME_POSITION
MSG_EXTENDED_SYS_STATE: int = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_MISSION_CURRENT: int = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
MSG_GPS_GLOBAL_ORIGIN: int = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN

DEFAULT_STREAM_INTERVALS_S: Mapping[int, float] = {
    MSG_HEARTBEAT: 1.0,
    MSG_SYS_STATUS: 0.2,
    MSG_EXTENDED_SYS_STATE: 0.2,
    MSG_ATTITUDE: 0.05,
    MSG_ATTITUDE_QUATERNION: 0.05,
    MSG_LOCAL_POSITION_NED: 0.05,
    MSG_GLOBAL_POSITION_INT: 0.2,
    MSG_GPS_RAW_INT: 0.5,
    MSG_VFR_HUD: 0.25,
    MSG_POSITION_TARGET_LOCAL_NED: 0.1,
    MSG_HOME_POSITION: 2.0,
    MSG_MISSION_CURRENT: 1.0,
}
"""Default stream intervals, s: of sim time for :data:`SIM_CLOCK_STREAMS`, else wall time."""

SIM_CLOCK_STREAMS: frozenset[int] = frozenset({
    MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED, MSG_POSITION_TARGET_LOCAL_NED,
})
"""Streams paced on *sim* time: the state an offboard client closes its loop on must arrive
at the same rate per simulated second whatever ``--speed`` is (at ``max`` the sim runs ~30×
real time, so a wall-clock 20 Hz would be under 1 Hz of sim time and the client's setpoints
would trip the sim-time offboard-loss failsafe). The others (HEARTBEAT, status, GPS, home)
keep wall-clock rates, as a GCS expects; the UDP gateway rate-limits the GCS link on the
wall clock."""

# MAV_SYS_STATUS_SENSOR bits.
SENSOR_PREARM_CHECK: int = mavlink.MAV_SYS_STATUS_PREARM_CHECK
SENSOR_GEOFENCE: int = mavlink.MAV_SYS_STATUS_GEOFENCE
SENSORS_PRESENT: int = sum(
    getattr(mavlink, f"MAV_SYS_STATUS_{name}")
    for name in (
        "SENSOR_3D_GYRO", "SENSOR_3D_ACCEL", "SENSOR_3D_MAG", "SENSOR_ABSOLUTE_PRESSURE",
        "SENSOR_GPS", "SENSOR_ANGULAR_RATE_CONTROL", "SENSOR_ATTITUDE_STABILIZATION",
        "SENSOR_YAW_POSITION", "SENSOR_Z_ALTITUDE_CONTROL", "SENSOR_XY_POSITION_CONTROL",
        "SENSOR_MOTOR_OUTPUTS", "GEOFENCE", "AHRS", "PREARM_CHECK",
    )
)
"""The sensors and controllers SYS_STATUS reports present and enabled (distinct bits)."""

CAPABILITIES: int = (
    mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
)
"""MAV_PROTOCOL_CAPABILITY bits that are true of this endpoint."""

FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 0  # 0.1.0, "dev" type 0

UINT16_MAX = 0xFFFF


def u16(value: int) -> int:
    """A count clipped to a uint16 field."""
    return min(max(int(value), 0), UINT16_MAX)


def sensor_health(*, prearm_ok: bool, in_geofence: bool) -> int:
    """SYS_STATUS ``onboard_control_sensors_health``."""
    health = SENSORS_PRESENT & ~SENSOR_PREARM_CHECK & ~SENSOR_GEOFENCE
    if prearm_ok:
        health |= SENSOR_PREARM_CHECK
    if in_geofence:
        health |= SENSOR_GEOFENCE
    return health


def drop_rate_comm(dropped: int, received: int) -> int:
    """SYS_STATUS ``drop_rate_comm``, c% (0..10000)."""
    return 0 if received == 0 else min(10000, dropped * 10000 // received)


# The builders of the sim-clock streams run tens of times per wall second at --speed max, on
# the onboard's loop thread: they use the plain-float twins of protocol.frames.


def attitude_fields(s: VehicleState) -> tuple[float, float, float, float, float, float]:
    """ATTITUDE: roll, pitch, yaw (NED/FRD), rad; rollspeed, pitchspeed, yawspeed, rad/s."""
    w, x, y, z = frames.quat_xyzw_enu_flu_to_wxyz_ned_frd_scalar(s.quat_world_xyzw)
    roll, pitch, yaw = frames.euler_rad_from_quat_xyzw_scalar((x, y, z, w))
    return (roll, pitch, yaw, *frames.flu_to_frd_scalar(s.omega_body_rad_s))


def attitude_quaternion_fields(s: VehicleState) -> tuple[float, ...]:
    """ATTITUDE_QUATERNION: q1..q4 (w, x, y, z NED/FRD); body rates FRD, rad/s."""
    return (*frames.quat_xyzw_enu_flu_to_wxyz_ned_frd_scalar(s.quat_world_xyzw),
            *frames.flu_to_frd_scalar(s.omega_body_rad_s))


def ned(vec_world: Vec3) -> Vec3:
    """A world ENU vector in NED, as floats."""
    n, e, d = frames.enu_to_ned_scalar(vec_world)
    return float(n), float(e), float(d)


def position_target_fields(ref: Reference) -> tuple[float, ...]:
    """POSITION_TARGET_LOCAL_NED after the frame: the reference flown, in NED.

    ``type_mask`` marks what the reference has: always position and yaw, velocity,
    acceleration and yaw rate when given (their fields are 0 otherwise).
    """
    mask = type_mask_of(SetpointFields(True, ref.vel_world_m_s is not None,
                                       ref.acc_world_m_s2 is not None, True,
                                       ref.yaw_rate_enu_rad_s is not None))
    zero = (0.0, 0.0, 0.0)
    vel = ned(ref.vel_world_m_s) if ref.vel_world_m_s is not None else zero
    acc = ned(ref.acc_world_m_s2) if ref.acc_world_m_s2 is not None else zero
    yaw = frames.yaw_enu_to_ned_rad_scalar(float(ref.yaw_enu_rad))
    rate = -ref.yaw_rate_enu_rad_s if ref.yaw_rate_enu_rad_s is not None else 0.0
    return (mask, *ned(ref.pos_world_m), *vel, *acc, yaw, rate)


def local_position_ned_fields(s: VehicleState) -> tuple[float, ...]:
    """LOCAL_POSITION_NED: x, y, z, m; vx, vy, vz, m/s."""
    return ned(s.pos_world_m) + ned(s.vel_world_m_s)


def heading_cdeg(s: VehicleState) -> int:
    """Heading (NED yaw), cdeg in [0, 36000)."""
    yaw_enu = frames.yaw_rad_from_quat_xyzw_scalar(s.quat_world_xyzw)
    yaw_ned = frames.yaw_enu_to_ned_rad_scalar(yaw_enu)
    return round(math.degrees(yaw_ned) * 100.0) % 36000


def global_position_int_fields(
    s: VehicleState, home_world_m: Vec3, origin: GeodeticOrigin
) -> tuple[int, ...]:
    """GLOBAL_POSITION_INT: lat, lon, alt (mm AMSL), relative_alt (mm), vx, vy, vz (cm/s), hdg."""
    lat, lon, alt_mm = geodetic(s.pos_world_m, origin)
    rel_mm = round((s.pos_world_m[2] - home_world_m[2]) * 1000.0)
    vn, ve, vd = (round(v * 100.0) for v in ned(s.vel_world_m_s))
    return lat, lon, alt_mm, rel_mm, vn, ve, vd, heading_cdeg(s)


def gps_raw_int_fields(s: VehicleState, origin: GeodeticOrigin) -> tuple[int, ...]:
    """GPS_RAW_INT after ``time_usec`` and ``fix_type``: lat, lon, alt, eph, epv, vel, cog, sats."""
    lat, lon, alt_mm = geodetic(s.pos_world_m, origin)
    vn, ve, _ = ned(s.vel_world_m_s)
    speed_cm_s = round(math.hypot(vn, ve) * 100.0)
    cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000
    return lat, lon, alt_mm, 80, 120, speed_cm_s, cog, 12


def vfr_hud_fields(
    s: VehicleState, motor_rpm: tuple[float, ...] | None, max_rpm: float, origin_alt_m: float
) -> tuple[float, float, int, int, float, float]:
    """VFR_HUD: airspeed, groundspeed (m/s), heading (deg), throttle (%), alt (m AMSL), climb."""
    speed = math.hypot(s.vel_world_m_s[0], s.vel_world_m_s[1])
    throttle = 0
    if motor_rpm is not None and any(motor_rpm):
        mean_rpm = sum(motor_rpm) / 4.0
        throttle = round(min(100.0, 100.0 * mean_rpm / max_rpm))
    return (
        speed, speed, heading_cdeg(s) // 100, throttle,
        origin_alt_m + s.pos_world_m[2], s.vel_world_m_s[2],
    )
