"""The MAVLink profile canopy speaks: PX4 modes, the ArduCopter table, masks, commands, crash.

One home for every number of the ground↔vehicle link that is not a plain pymavlink field
(``reference/mavlink.md`` §0: HEARTBEAT autopilot 12, PX4 custom modes). The vehicle's
endpoint (:mod:`onboard.mavlink`), the ground station's client and gateway and the flight
recorder import the names from here; none of them writes a mode, mask or command number.

- **Custom mode** (HEARTBEAT, SET_MODE): ``custom_mode = main << 16 | sub << 24``
  (:func:`encode_px4_custom_mode` / :func:`decode_px4_custom_mode`, a :class:`Px4Mode` pair).
- **DO_SET_MODE** (176) params 1–3 in the PX4 or the ArduCopter encoding
  (:func:`decode_do_set_mode`, :data:`ARDUCOPTER_AS_PX4`), normalised to the PX4 modes the
  vehicle offers (:data:`SUPPORTED_PX4_MODES`).
- **Offboard setpoints**: the ``type_mask`` values and frames accepted
  (:data:`SETPOINT_TYPE_MASKS`, :class:`SetpointFields`, :func:`type_mask_of`).
- **Commands**: :class:`MavCmd` (the ``MAV_CMD`` ids the project uses, pymavlink's numbers),
  :class:`MavResult`, :class:`LandedState`, :data:`FORCE_MAGIC`.
- **Missions**: :class:`MissionResult` (MISSION_ACK), :class:`MissionType`,
  :class:`MissionState` (MISSION_CURRENT), the item commands accepted at upload
  (:data:`MISSION_COMMANDS`), the PX4 mode that flies them (:data:`PX4_AUTO_MISSION`).
- **Frames**: :func:`frame_msg_id` reads the message id from a raw frame's header;
  :func:`param_id_str` decodes a PARAM_* ``param_id``.
- **Signing clock**: :func:`signing_timestamp` (units of 10 µs since 2015-01-01, on the
  wall clock, as the vehicle's own and every signer's).
- **Crash signal**: a crash is reported in HEARTBEAT ``system_status`` as
  ``MAV_STATE_EMERGENCY`` (:data:`MAV_STATE_CRASHED`), latched from the collision until the
  next arming (:func:`heartbeat_system_status`); the ground station tests it with
  :func:`is_crash_status`. The STATUSTEXT the vehicle also sends ("crash: ...") is for people:
  no program reads meaning into STATUSTEXT wording. HEARTBEAT is the message every client
  already parses, is sent at once on the disarm the crash causes and then at 1 Hz, so a lost
  frame does not lose the crash.
"""

from __future__ import annotations

import math
import os
from enum import IntEnum
from typing import NamedTuple

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

# ----------------------------------------------------------------------------- signing

SIGNING_EPOCH_UNIX_S = 1420070400.0
"""2015-01-01T00:00:00Z, the zero of the MAVLink 2 signing timestamp, Unix s."""


def signing_timestamp(t_wall_s: float) -> int:
    """The MAVLink 2 signing timestamp at Unix time ``t_wall_s`` (10 µs units since 2015)."""
    return max(0, int((t_wall_s - SIGNING_EPOCH_UNIX_S) * 1e5))


# ----------------------------------------------------------------------------- identities

MAV_TYPE_QUADROTOR: int = mavlink.MAV_TYPE_QUADROTOR
MAV_TYPE_GCS: int = mavlink.MAV_TYPE_GCS
MAV_AUTOPILOT_PX4: int = mavlink.MAV_AUTOPILOT_PX4

MSG_ID_PROTOCOL_VERSION = 300
"""PROTOCOL_VERSION's message id (missing from this pymavlink's common dialect)."""

MAVLINK2_MAGIC: int = mavlink.PROTOCOL_MARKER_V2
MAVLINK1_MAGIC: int = mavlink.PROTOCOL_MARKER_V1


def frame_msg_id(frame: bytes) -> int | None:
    """The message id in a MAVLink 2 (or 1) frame header, None if it is not one (too short)."""
    if len(frame) >= 10 and frame[0] == MAVLINK2_MAGIC:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if len(frame) >= 6 and frame[0] == MAVLINK1_MAGIC:
        return frame[5]
    return None


MAVLINK2_SIGNATURE_LEN = 13
"""Bytes a signed MAVLink 2 frame carries after its checksum."""


def split_frames(datagram: bytes) -> tuple[list[bytes], int]:
    """Split a UDP datagram into whole MAVLink frames.

    Returns:
        The frames, and the number of bytes that were not part of a whole frame (dropped).
    """
    frames: list[bytes] = []
    dropped = 0
    i = 0
    n = len(datagram)
    while i < n:
        magic = datagram[i]
        if magic == MAVLINK2_MAGIC and i + 10 <= n:
            length = 12 + datagram[i + 1]
            if datagram[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED:
                length += MAVLINK2_SIGNATURE_LEN
        elif magic == MAVLINK1_MAGIC and i + 6 <= n:
            length = 8 + datagram[i + 1]
        else:
            # Not at a frame start: skip to the next magic byte.
            j = i + 1
            while j < n and datagram[j] not in (MAVLINK2_MAGIC, MAVLINK1_MAGIC):
                j += 1
            dropped += j - i
            i = j
            continue
        if i + length > n:
            dropped += n - i
            break
        frames.append(datagram[i:i + length])
        i += length
    return frames, dropped


def select_frames(payload: bytes, msg_ids: frozenset[int]) -> bytes | None:
    """The whole frames of ``payload`` whose message id is in ``msg_ids``, joined (``b""``:
    none); None when ``payload`` is not a run of whole frames (the caller then parses it all).

    The header check is much cheaper than pymavlink's parser (README, "Performance"), so a reader
    that wants a few kinds of message out of a busy stream parses only those.
    """
    frames, dropped = split_frames(payload)
    if dropped:
        return None
    return b"".join(f for f in frames if frame_msg_id(f) in msg_ids)


def parse_selected(parser: mavlink.MAVLink, payload: bytes,
                   msg_ids: frozenset[int]) -> list[mavlink.MAVLink_message]:
    """The messages of ``payload`` whose id is in ``msg_ids``, decoded by ``parser`` (its
    stream state kept); only those frames are parsed (:func:`select_frames`), unless the payload
    is not a run of whole frames — then it is parsed as it came, every message returned.
    """
    wanted = select_frames(payload, msg_ids)
    if wanted == b"":
        return []
    return parser.parse_buffer(payload if wanted is None else wanted) or []


def param_id_str(raw: object) -> str:
    """A PARAM_* ``param_id`` (char[16], NUL-padded, bytes or str) as a str."""
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes | bytearray) else str(raw)
    return text.split("\x00", 1)[0]


# ----------------------------------------------------------------------------- commands


class MavCmd(IntEnum):
    """The ``MAV_CMD`` ids canopy sends or answers (values are pymavlink's)."""

    NAV_RETURN_TO_LAUNCH = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
    NAV_LAND = mavlink.MAV_CMD_NAV_LAND
    NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
    DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
    MISSION_START = mavlink.MAV_CMD_MISSION_START
    COMPONENT_ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    GET_HOME_POSITION = mavlink.MAV_CMD_GET_HOME_POSITION
    GET_MESSAGE_INTERVAL = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
    SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE
    REQUEST_AUTOPILOT_CAPABILITIES = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    DO_SET_MISSION_CURRENT = mavlink.MAV_CMD_DO_SET_MISSION_CURRENT
    # mission items (also NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH above)
    NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
    NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME
    NAV_DELAY = mavlink.MAV_CMD_NAV_DELAY
    DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
    CONDITION_YAW = mavlink.MAV_CMD_CONDITION_YAW


class MavResult(IntEnum):
    """MAVLink ``MAV_RESULT`` (the COMMAND_ACK result)."""

    ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mavlink.MAV_RESULT_DENIED
    UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
    FAILED = mavlink.MAV_RESULT_FAILED
    IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
    CANCELLED = 6  # MAV_RESULT_CANCELLED (newer than this pymavlink)


class MissionResult(IntEnum):
    """MAVLink ``MAV_MISSION_RESULT`` (the MISSION_ACK ``type``)."""

    ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
    ERROR = mavlink.MAV_MISSION_ERROR
    UNSUPPORTED_FRAME = mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    UNSUPPORTED = mavlink.MAV_MISSION_UNSUPPORTED
    NO_SPACE = mavlink.MAV_MISSION_NO_SPACE
    INVALID = mavlink.MAV_MISSION_INVALID
    INVALID_PARAM1 = mavlink.MAV_MISSION_INVALID_PARAM1
    INVALID_PARAM2 = mavlink.MAV_MISSION_INVALID_PARAM2
    INVALID_PARAM3 = mavlink.MAV_MISSION_INVALID_PARAM3
    INVALID_PARAM4 = mavlink.MAV_MISSION_INVALID_PARAM4
    INVALID_PARAM5_X = mavlink.MAV_MISSION_INVALID_PARAM5_X
    INVALID_PARAM6_Y = mavlink.MAV_MISSION_INVALID_PARAM6_Y
    INVALID_PARAM7 = mavlink.MAV_MISSION_INVALID_PARAM7
    INVALID_SEQUENCE = mavlink.MAV_MISSION_INVALID_SEQUENCE
    DENIED = mavlink.MAV_MISSION_DENIED
    OPERATION_CANCELLED = mavlink.MAV_MISSION_OPERATION_CANCELLED


class MissionType(IntEnum):
    """MAVLink ``MAV_MISSION_TYPE``; canopy keeps only MISSION (fence and rally: none)."""

    MISSION = mavlink.MAV_MISSION_TYPE_MISSION
    FENCE = mavlink.MAV_MISSION_TYPE_FENCE
    RALLY = mavlink.MAV_MISSION_TYPE_RALLY
    ALL = mavlink.MAV_MISSION_TYPE_ALL


class MissionState(IntEnum):
    """MAVLink ``MISSION_STATE`` (MISSION_CURRENT ``mission_state``)."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


MISSION_NAV_COMMANDS: frozenset[int] = frozenset({
    MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME, MavCmd.NAV_LAND, MavCmd.NAV_TAKEOFF,
    MavCmd.NAV_RETURN_TO_LAUNCH, MavCmd.NAV_DELAY,
})
"""Mission item commands that move (or hold) the vehicle."""
MISSION_DO_COMMANDS: frozenset[int] = frozenset({MavCmd.DO_CHANGE_SPEED, MavCmd.CONDITION_YAW})
"""Mission item commands that change how the next legs are flown."""
MISSION_COMMANDS: frozenset[int] = MISSION_NAV_COMMANDS | MISSION_DO_COMMANDS
"""Every mission item command the vehicle accepts at upload (others: MAV_MISSION_UNSUPPORTED)."""
MAV_FRAME_MISSION: int = mavlink.MAV_FRAME_MISSION


class LandedState(IntEnum):
    """MAVLink ``MAV_LANDED_STATE`` (EXTENDED_SYS_STATE)."""

    UNDEFINED = mavlink.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
    LANDING = mavlink.MAV_LANDED_STATE_LANDING


FORCE_MAGIC = 21196
"""``COMPONENT_ARM_DISARM`` param2 that forces arming past checks / disarming in flight."""

# ----------------------------------------------------------------------------- setpoints

_IGNORE_POS: int = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_IGNORE_VEL: int = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
_IGNORE_ACC: int = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
_IGNORE_YAW: int = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_IGNORE_YAW_RATE: int = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


class SetpointFields(NamedTuple):
    """Which parts of a SET_POSITION_TARGET_LOCAL_NED / POSITION_TARGET_LOCAL_NED are used."""

    position: bool
    velocity: bool
    acceleration: bool
    yaw: bool
    yaw_rate: bool


def type_mask_of(used: SetpointFields) -> int:
    """The ``type_mask`` (every bit an *ignore* bit) of the fields used; never FORCE_SET."""
    return ((0 if used.position else _IGNORE_POS) | (0 if used.velocity else _IGNORE_VEL)
            | (0 if used.acceleration else _IGNORE_ACC) | (0 if used.yaw else _IGNORE_YAW)
            | (0 if used.yaw_rate else _IGNORE_YAW_RATE))


TYPE_MASK_POSITION_YAW = 2552
"""Position + yaw (MAVSDK ``set_position_ned``)."""
TYPE_MASK_POSITION = 3576
"""Position only, the current yaw kept (MAVProxy ``position``)."""
TYPE_MASK_VELOCITY_YAW = 2503
"""Velocity + yaw (MAVSDK ``set_velocity_ned``)."""
TYPE_MASK_POSITION_VELOCITY_YAW = 2496
"""Position + velocity + yaw (MAVSDK ``set_position_velocity_ned``)."""
TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW = 2048
"""Position + velocity + acceleration + yaw (MAVSDK ``set_position_velocity_acceleration_ned``)."""
TYPE_MASK_POSITION_YAW_RATE = 1528
"""Position + yaw rate."""
TYPE_MASK_VELOCITY_YAW_RATE = 1479
"""Velocity + yaw rate (MAVSDK ``set_velocity_body``, sent in BODY_NED)."""
TYPE_MASK_POSITION_VELOCITY_YAW_RATE = 1472
"""Position + velocity + yaw rate."""
TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW_RATE = 1024
"""Position + velocity + acceleration + yaw rate."""
TYPE_MASK_FULL = 0
"""Everything used: position + velocity + acceleration + yaw + yaw rate. PX4 takes both yaw
fields of a multicopter trajectory setpoint (``yaw`` the setpoint, ``yawspeed`` its
feed-forward); canopy's ground station streams its reference this way."""

_F = SetpointFields
SETPOINT_TYPE_MASKS: dict[int, SetpointFields] = {
    TYPE_MASK_POSITION_YAW: _F(True, False, False, True, False),
    TYPE_MASK_POSITION_YAW_RATE: _F(True, False, False, False, True),
    TYPE_MASK_POSITION: _F(True, False, False, False, False),
    TYPE_MASK_VELOCITY_YAW: _F(False, True, False, True, False),
    TYPE_MASK_VELOCITY_YAW_RATE: _F(False, True, False, False, True),
    TYPE_MASK_POSITION_VELOCITY_YAW: _F(True, True, False, True, False),
    TYPE_MASK_POSITION_VELOCITY_YAW_RATE: _F(True, True, False, False, True),
    TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW: _F(True, True, True, True, False),
    TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW_RATE: _F(True, True, True, False, True),
    TYPE_MASK_FULL: _F(True, True, True, True, True),
}
"""The accepted ``type_mask`` values and what each uses: what PX4 multicopter offboard accepts
(position; velocity; position + velocity; position + velocity + acceleration), each with yaw
or with yaw rate, plus position alone (MAVProxy). The yaw variants are exactly the masks
MAVSDK's offboard plugin sends (``src/mavsdk/plugins/offboard/offboard_impl.cpp``:
``send_position_ned`` 2552, ``send_velocity_ned`` 2503, ``send_position_velocity_ned`` 2496,
``send_position_velocity_acceleration_ned`` 2048, all in LOCAL_NED; ``send_velocity_body``
1479 in BODY_NED), and the full setpoint (0: yaw with its rate as feed-forward, what the
ground station streams). Refused: both yaw and yaw rate with less than position + velocity +
acceleration (e.g. 455, 504), neither with a velocity (3527), acceleration alone, FORCE_SET."""

MAV_FRAME_LOCAL_NED: int = mavlink.MAV_FRAME_LOCAL_NED
MAV_FRAME_BODY_NED: int = mavlink.MAV_FRAME_BODY_NED
SETPOINT_FRAMES = (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED)
MAV_FRAME_GLOBAL_INT: int = mavlink.MAV_FRAME_GLOBAL_INT
"""Latitude/longitude degE7, altitude m AMSL: the frame the ground station uploads items in."""
GLOBAL_AMSL_FRAMES: tuple[int, ...] = (mavlink.MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT)
GLOBAL_RELATIVE_FRAMES: tuple[int, ...] = (
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)

# ----------------------------------------------------------------------------- modes


class Px4Main(IntEnum):
    """PX4 custom main modes."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSub(IntEnum):
    """PX4 AUTO sub modes."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class ArduCopterMode(IntEnum):
    """ArduCopter custom mode numbers (the ones canopy maps)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    POSHOLD = 16


class Px4Mode(NamedTuple):
    """A PX4 (main, sub) custom mode."""

    main: int
    sub: int = 0


PX4_AUTO_TAKEOFF = Px4Mode(Px4Main.AUTO, Px4AutoSub.TAKEOFF)
PX4_AUTO_LOITER = Px4Mode(Px4Main.AUTO, Px4AutoSub.LOITER)
PX4_AUTO_RTL = Px4Mode(Px4Main.AUTO, Px4AutoSub.RTL)
PX4_AUTO_LAND = Px4Mode(Px4Main.AUTO, Px4AutoSub.LAND)
PX4_AUTO_MISSION = Px4Mode(Px4Main.AUTO, Px4AutoSub.MISSION)
PX4_OFFBOARD = Px4Mode(Px4Main.OFFBOARD, 0)
SUPPORTED_PX4_MODES = (PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_RTL, PX4_AUTO_LAND,
                       PX4_AUTO_MISSION, PX4_OFFBOARD)
"""The PX4 modes the vehicle offers (HOLD is AUTO.LOITER)."""

ARDUCOPTER_AS_PX4: dict[int, Px4Mode] = {
    ArduCopterMode.ALT_HOLD: PX4_AUTO_LOITER,
    ArduCopterMode.GUIDED: PX4_OFFBOARD,
    ArduCopterMode.LOITER: PX4_AUTO_LOITER,
    ArduCopterMode.AUTO: PX4_AUTO_MISSION,
    ArduCopterMode.RTL: PX4_AUTO_RTL,
    ArduCopterMode.LAND: PX4_AUTO_LAND,
    ArduCopterMode.POSHOLD: PX4_AUTO_LOITER,
}
"""ArduCopter custom modes understood, as the PX4 mode the vehicle flies for each."""


def encode_px4_custom_mode(mode: Px4Mode) -> int:
    """HEARTBEAT / SET_MODE ``custom_mode`` of a PX4 mode: ``main<<16 | sub<<24``."""
    return (int(mode.main) << 16) | (int(mode.sub) << 24)


def decode_px4_custom_mode(custom_mode: int) -> Px4Mode:
    """The PX4 (main, sub) pair of a 32-bit ``custom_mode`` (no check of what it means)."""
    return Px4Mode((int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF)


def supported_px4_mode(mode: Px4Mode) -> Px4Mode | None:
    """The offered mode a requested PX4 mode asks for, None if the vehicle does not offer one.

    OFFBOARD ignores the sub mode; POSCTL and ALTCTL become AUTO.LOITER (the closest the
    vehicle offers: hold position).
    """
    if mode.main == Px4Main.OFFBOARD:
        return PX4_OFFBOARD
    if mode.main in (Px4Main.POSCTL, Px4Main.ALTCTL):
        return PX4_AUTO_LOITER
    normal = Px4Mode(int(mode.main), int(mode.sub))
    return normal if normal in SUPPORTED_PX4_MODES else None


def decode_do_set_mode(
    base_mode: float, custom_main: float, custom_sub: float, *, profile: str = "px4"
) -> Px4Mode | None:
    """Decode ``MAV_CMD_DO_SET_MODE`` params 1–3 in the PX4 or the ArduCopter encoding.

    The two encodings share numbers (4 is PX4 AUTO and ArduCopter GUIDED, 6 is PX4 OFFBOARD
    and ArduCopter RTL), so the claimed ``profile`` decides first: with ``"px4"`` a valid PX4
    (main, sub) pair wins and ArduCopter-only numbers (5 LOITER, 9 LAND, 16 POSHOLD, 2
    ALT_HOLD) are still understood; with ``"ardupilot"`` the ArduCopter table is used.
    MAVSDK sends offboard as (129, 6, 0) and hold as (129, 4, 3) under PX4, GUIDED (1, 4, 0)
    under ArduPilot.

    Args:
        base_mode: param1, ``MAV_MODE_FLAG`` bits; must include CUSTOM_MODE_ENABLED (1).
        custom_main: param2, the custom (main) mode number.
        custom_sub: param3, the PX4 sub mode (ignored by ArduCopter).
        profile: ``"px4"`` or ``"ardupilot"``: which stack the vehicle claims to be.

    Returns:
        The offered PX4 mode requested, or None if the vehicle offers none (or malformed).
    """
    values = (base_mode, custom_main, custom_sub)
    if not all(math.isfinite(v) for v in values):
        return None
    if any(v != int(v) or v < 0 for v in values):
        return None
    base, main, sub = (int(v) for v in values)
    if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    if profile == "ardupilot":
        return ARDUCOPTER_AS_PX4.get(main)
    if profile != "px4":
        raise ValueError(f"profile must be 'px4' or 'ardupilot', got {profile!r}")
    if main in (Px4Main.AUTO, Px4Main.OFFBOARD, Px4Main.POSCTL):
        return supported_px4_mode(Px4Mode(main, sub))
    return ARDUCOPTER_AS_PX4.get(main)


# ----------------------------------------------------------------------------- heartbeat

HEARTBEAT_BASE_MODE: int = (
    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
)
"""HEARTBEAT ``base_mode`` while disarmed: custom-mode, auto, guided, stabilize (29)."""

MAV_STATE_CRASHED: int = mavlink.MAV_STATE_EMERGENCY
"""HEARTBEAT ``system_status`` from a crash until the next arming (the typed crash signal)."""


def heartbeat_base_mode(armed: bool) -> int:
    """HEARTBEAT ``base_mode``: :data:`HEARTBEAT_BASE_MODE`, + SAFETY_ARMED (128) when armed."""
    return HEARTBEAT_BASE_MODE | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)


def heartbeat_system_status(armed: bool, crashed: bool, booting: bool = False) -> int:
    """HEARTBEAT ``system_status``: BOOT until the autopilot has seen its first vehicle state
    (``booting``: what it would say of arming and mode means nothing yet), EMERGENCY after a
    crash, else ACTIVE armed, STANDBY not."""
    if booting:
        return mavlink.MAV_STATE_BOOT
    if crashed:
        return MAV_STATE_CRASHED
    return mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY


def is_booting_status(system_status: int) -> bool:
    """True if a HEARTBEAT ``system_status`` says the autopilot is still booting
    (``MAV_STATE_BOOT`` / ``UNINIT``): its arming and mode fields are not yet meaningful."""
    return int(system_status) in (mavlink.MAV_STATE_BOOT, mavlink.MAV_STATE_UNINIT)


def is_crash_status(system_status: int) -> bool:
    """True if a HEARTBEAT ``system_status`` reports a crash (:data:`MAV_STATE_CRASHED`)."""
    return int(system_status) == MAV_STATE_CRASHED


def is_armed(base_mode: int) -> bool:
    """True if a HEARTBEAT ``base_mode`` has the SAFETY_ARMED flag."""
    return bool(int(base_mode) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
