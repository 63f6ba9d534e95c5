"""The onboard MAVLink 2 endpoint (system 1, component 1), pure: frames and times in, frames out.

The onboard node feeds it

- every raw frame from ``mavlink/up`` (:meth:`MavlinkEndpoint.on_frame`),
- every autopilot tick (:meth:`MavlinkEndpoint.on_tick`, after the motor command is out),
- a periodic :meth:`MavlinkEndpoint.poll` while no vehicle state arrives,

and publishes the frames each call returns on ``mavlink/down``, one frame per sample. Nothing
here reads a clock or touches Zenoh: ``t_wall_s`` (Unix time, s) paces the telemetry streams and
the signing timestamp; the sim time of the last vehicle state stamps every ``time_boot_ms`` /
``time_usec`` and is the time the autopilot sees commands and setpoints at.

What it implements (``reference/mavlink.md`` §0, PX4 profile, HEARTBEAT autopilot 12):

- **Telemetry**, paced on the wall clock (GCS/SDK timeouts are wall-clock; ``mavlink.md`` §4.5),
  at PX4's "onboard" (API) profile rates by default; the ground-station gateway thins them for
  the GCS link. HEARTBEAT 1 Hz (also while the sim is stalled), SYS_STATUS and
  EXTENDED_SYS_STATE 5 Hz, ATTITUDE and ATTITUDE_QUATERNION 50 Hz, LOCAL_POSITION_NED 30 Hz,
  GLOBAL_POSITION_INT 50 Hz (flat-earth from a fixed, configurable geodetic origin), GPS_RAW_INT
  5 Hz, VFR_HUD 4 Hz, POSITION_TARGET_LOCAL_NED 10 Hz, HOME_POSITION 0.5 Hz. Rates change with
  ``SET_MESSAGE_INTERVAL`` (511); any stream is sent once on ``REQUEST_MESSAGE`` (512).
- **Commands** (COMMAND_LONG and COMMAND_INT) each answered by COMMAND_ACK: 400 arm/disarm,
  22 take-off, 21 land, 20 RTL, 176 DO_SET_MODE (PX4 and ArduCopter encodings), 511, 510, 512,
  520, 410; MISSION_START (300) DENIED (no mission support); anything else UNSUPPORTED. The
  legacy SET_MODE message is answered with a COMMAND_ACK for 176.
- **Offboard**: SET_POSITION_TARGET_LOCAL_NED with ``type_mask`` 2552 (position + yaw) or 3576
  (position), frames LOCAL_NED (1) and BODY_NED (8: an offset in the vehicle's heading frame,
  forward/right/down, from the current position; yaw relative to the current heading, as PX4
  does). Other masks and frames are rejected with a STATUSTEXT (rate-limited) and counted.
- **Parameters** (PARAM_REQUEST_LIST / _READ / _SET → PARAM_VALUE, all REAL32): the classical
  controller's gains ``CP_*``, ``MIS_TAKEOFF_ALT``, ``COM_OF_LOSS_T``, ``COM_DL_LOSS_T`` (GCS
  heartbeat loss, 0 = off), ``COM_FAIL_ACT_T`` (hold before the GCS-loss landing),
  ``OFB_TRUST_RAD`` and the geofence box in local NED ``GF_{NORTH,EAST,DOWN}_{MIN,MAX}``.
  A refused value is answered with the unchanged PARAM_VALUE and a STATUSTEXT.
- TIMESYNC (answers requests, ``tc1`` = sim time in ns), AUTOPILOT_VERSION (capabilities: MAVLINK2,
  PARAM_FLOAT, COMMAND_INT, SET_POSITION_TARGET_LOCAL_NED — exactly what is implemented), a NAK
  to every MAVLink-FTP request, MISSION_COUNT 0 to a mission download and MISSION_ACK
  UNSUPPORTED to an upload (no mission protocol yet).
- **STATUSTEXT** for every autopilot event.
- **Signing** (optional): with a key, outgoing frames are signed and incoming frames that are
  unsigned or wrongly signed are dropped and counted (except message ids on an explicit
  allow-list), so no command passes without the key while telemetry still flows.
- **Bad input**: an undecodable frame, a bad CRC, an unknown message id, a bad signature or a
  non-finite value where a number is required is counted (SYS_STATUS ``errors_comm``,
  ``drop_rate_comm`` and ``errors_count1..4``, see :class:`EndpointStats`), logged (rate-limited)
  and dropped; nothing raises.

All NED/FRD ↔ ENU/FLU conversions go through :mod:`protocol.frames`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from onboard.autopilot import (
    Ack,
    Arm,
    Autopilot,
    Command,
    Disarm,
    Land,
    MavResult,
    ReturnToLaunch,
    SetMode,
    Takeoff,
    Tick,
    decode_do_set_mode,
    decode_px4_custom_mode,
)
from onboard.failsafe import Geofence, Severity
from protocol import frames
from protocol.messages import VehicleState

logger = logging.getLogger(__name__)

Frames = list[bytes]

# ----------------------------------------------------------------------------- constants

MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_PX4 = 12
FORCE_MAGIC = 21196

TYPE_MASK_POSITION_YAW = 2552
"""Ignore velocity, acceleration and yaw rate: position + yaw (MAVSDK ``set_position_ned``)."""
TYPE_MASK_POSITION = 3576
"""Ignore velocity, acceleration, yaw and yaw rate: position only (MAVProxy ``position``)."""
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
_GLOBAL_AMSL_FRAMES = (0, 5)  # MAV_FRAME_GLOBAL, GLOBAL_INT
_GLOBAL_RELATIVE_FRAMES = (3, 6)  # MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT)

# MAV_SYS_STATUS_SENSOR bits.
_SENSOR_GYRO = 1 << 0
_SENSOR_ACCEL = 1 << 1
_SENSOR_MAG = 1 << 2
_SENSOR_BARO = 1 << 3
_SENSOR_GPS = 1 << 5
_SENSOR_RATE_CONTROL = 1 << 10
_SENSOR_ATTITUDE = 1 << 11
_SENSOR_YAW_POSITION = 1 << 12
_SENSOR_Z_CONTROL = 1 << 13
_SENSOR_XY_CONTROL = 1 << 14
_SENSOR_MOTORS = 1 << 15
_SENSOR_GEOFENCE = 1 << 20
_SENSOR_AHRS = 1 << 21
_SENSOR_PREARM_CHECK = 1 << 28
_SENSORS_PRESENT = (
    _SENSOR_GYRO | _SENSOR_ACCEL | _SENSOR_MAG | _SENSOR_BARO | _SENSOR_GPS
    | _SENSOR_RATE_CONTROL | _SENSOR_ATTITUDE | _SENSOR_YAW_POSITION | _SENSOR_Z_CONTROL
    | _SENSOR_XY_CONTROL | _SENSOR_MOTORS | _SENSOR_GEOFENCE | _SENSOR_AHRS
    | _SENSOR_PREARM_CHECK
)

# MAV_PROTOCOL_CAPABILITY bits that are true of this endpoint.
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 0  # 0.1.0, "dev" type 0

# FTP
_FTP_NAK = 129
_FTP_ERR_UNKNOWN_COMMAND = 7
_FTP_ERR_FILE_NOT_FOUND = 10
_FTP_OPEN_LIKE = (3, 4, 5, 6, 10, 11, 12, 13, 14, 15)  # list, open, read, create, ...

_MISSION_ACCEPTED = 0
_MISSION_UNSUPPORTED = 3

_SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01T00:00:00Z
_EARTH_RADIUS_M = 6378137.0
_UINT16_MAX = 0xFFFF

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_VFR_HUD = 74
MSG_POSITION_TARGET_LOCAL_NED = 85
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245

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


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True, slots=True)
class EndpointConfig:
    """Settings of the MAVLink endpoint.

    Attributes:
        system_id: Our MAVLink system id.
        component_id: Our component id (1: the autopilot, the only one GCSs accept).
        origin_lat_deg: Geodetic latitude of the world origin, deg.
        origin_lon_deg: Geodetic longitude of the world origin, deg.
        origin_alt_m: Altitude AMSL of the world origin (ENU z = 0, the ground), m.
        signing_key: 32-byte MAVLink 2 signing key (None: no signing).
        unsigned_allowed_ids: Message ids accepted unsigned while signing is on.
        stream_intervals_s: Default wall-clock interval per streamed message id, s.
        statustext_min_interval_s: Least wall time between two of the endpoint's own
            rejection STATUSTEXTs (autopilot events are never dropped), s.
    """

    system_id: int = 1
    component_id: int = 1
    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    origin_alt_m: float = 488.0
    signing_key: bytes | None = None
    unsigned_allowed_ids: frozenset[int] = frozenset()
    stream_intervals_s: Mapping[int, float] = field(
        default_factory=lambda: dict(DEFAULT_STREAM_INTERVALS_S)
    )
    statustext_min_interval_s: float = 1.0

    def __post_init__(self) -> None:
        """Validate ids, origin and key."""
        if not (1 <= self.system_id <= 255 and 1 <= self.component_id <= 255):
            raise ValueError("EndpointConfig: system_id and component_id must be in 1..255")
        if not (-90.0 <= self.origin_lat_deg <= 90.0 and -180.0 <= self.origin_lon_deg <= 180.0):
            raise ValueError("EndpointConfig: origin latitude/longitude out of range")
        if not math.isfinite(self.origin_alt_m):
            raise ValueError("EndpointConfig.origin_alt_m must be finite")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("EndpointConfig.signing_key must be 32 bytes")
        unknown = set(self.stream_intervals_s) - set(DEFAULT_STREAM_INTERVALS_S)
        if unknown:
            raise ValueError(f"EndpointConfig.stream_intervals_s: not streamable: {unknown}")


@dataclass(slots=True)
class EndpointStats:
    """Counters of the endpoint (the SYS_STATUS drop counters come from these).

    Attributes:
        received: Frames fed to :meth:`MavlinkEndpoint.on_frame`.
        handled: Frames decoded and acted on (or deliberately ignored).
        undecodable: Not a frame, wrong length, bad CRC (SYS_STATUS ``errors_count1``).
        unknown: Valid frame of a message id outside the dialect (``errors_count2``).
        bad_signature: Unsigned or wrongly signed while signing is required (``errors_count3``).
        invalid: Decoded but a required number is non-finite or out of range
            (``errors_count4``).
        not_for_us: Addressed to another system/component (not a drop).
        rejected_setpoints: Setpoints with an unsupported mask/frame or refused by the autopilot.
        sent: Frames returned for sending.
    """

    received: int = 0
    handled: int = 0
    undecodable: int = 0
    unknown: int = 0
    bad_signature: int = 0
    invalid: int = 0
    not_for_us: int = 0
    rejected_setpoints: int = 0
    sent: int = 0

    @property
    def dropped(self) -> int:
        """Frames dropped as bad input (undecodable + unknown + bad signature + invalid)."""
        return self.undecodable + self.unknown + self.bad_signature + self.invalid


class _InvalidFieldError(ValueError):
    """A decoded message carries a value we cannot use (non-finite, out of range)."""


def _u16(value: int) -> int:
    return min(max(int(value), 0), _UINT16_MAX)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


# ----------------------------------------------------------------------------- endpoint


class MavlinkEndpoint:
    """MAVLink 2 endpoint of the autopilot (pure: no clock, no I/O).

    Args:
        autopilot: The autopilot state machine this endpoint drives.
        config: Endpoint settings.
        pid_controllers: Controllers whose ``gains`` (a ``PidGains``) are the ``CP_*``
            parameters; a PARAM_SET applies to all of them (the primary and/or fallback).
        t_wall_s: Wall time at construction, Unix s (starts the signing timestamp).
    """

    def __init__(
        self,
        autopilot: Autopilot,
        config: EndpointConfig | None = None,
        *,
        pid_controllers: Iterable[object] = (),
        t_wall_s: float = 0.0,
    ) -> None:
        self.autopilot = autopilot
        self.config = config if config is not None else EndpointConfig()
        c = self.config
        self._mav = mavlink.MAVLink(None, srcSystem=c.system_id, srcComponent=c.component_id)
        self._mav.robust_parsing = True
        if c.signing_key is not None:
            self._mav.signing.secret_key = c.signing_key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = 0
            allowed = c.unsigned_allowed_ids
            self._mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
            self._bump_signing_timestamp(t_wall_s)
        self._pids = [p for p in pid_controllers if hasattr(p, "gains")]
        self.stats = EndpointStats()
        self._state: VehicleState | None = None
        self._tick: Tick | None = None
        self._t_sim_s = 0.0
        self._first_pos_world_m: tuple[float, float, float] | None = None
        self._intervals_s: dict[int, float | None] = dict(c.stream_intervals_s)
        self._next_due_s: dict[int, float] = {msg_id: 0.0 for msg_id in self._intervals_s}
        self._next_any_due_s = 0.0
        self._next_any_due_sim_s = 0.0
        self._last_mode_armed: tuple[object, bool] | None = None
        self._last_own_text_s = -math.inf
        self._last_drop_log_s = -math.inf
        self._param_names = self._build_param_names()
        self._builders: dict[int, Callable[[], object | None]] = {
            MSG_HEARTBEAT: self._heartbeat,
            MSG_SYS_STATUS: self._sys_status,
            MSG_EXTENDED_SYS_STATE: self._extended_sys_state,
            MSG_ATTITUDE: self._attitude,
            MSG_ATTITUDE_QUATERNION: self._attitude_quaternion,
            MSG_LOCAL_POSITION_NED: self._local_position_ned,
            MSG_GLOBAL_POSITION_INT: self._global_position_int,
            MSG_GPS_RAW_INT: self._gps_raw_int,
            MSG_VFR_HUD: self._vfr_hud,
            MSG_POSITION_TARGET_LOCAL_NED: self._position_target,
            MSG_HOME_POSITION: self._home_position,
            MSG_AUTOPILOT_VERSION: self._autopilot_version,
        }
        self._handlers: dict[int, Callable[[object, float, Frames], None]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._on_setpoint,
            mavlink.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            mavlink.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: self._on_ftp,
            mavlink.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
            mavlink.MAVLINK_MSG_ID_MISSION_COUNT: self._on_mission_count,
            mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
        }

    # ------------------------------------------------------------------ read-outs
    @property
    def t_sim_s(self) -> float:
        """Sim time of the last vehicle state seen, s (0 before the first)."""
        return self._t_sim_s

    def param_values(self) -> dict[str, float]:
        """Every parameter the endpoint exposes, id → current value (in PARAM_VALUE order)."""
        return self._param_values()

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter as a PARAM_SET would (start-up configuration, tests).

        Args:
            name: Parameter id, e.g. ``COM_OF_LOSS_T``.
            value: New value.

        Raises:
            KeyError: Unknown parameter.
            ValueError: Value refused (non-finite, out of range).
        """
        if name not in self._param_names:
            raise KeyError(f"unknown parameter {name!r}")
        if not math.isfinite(value):
            raise ValueError(f"{name}: value must be finite, got {value}")
        self._apply_param(name, float(value))

    def stream_interval_s(self, msg_id: int) -> float | None:
        """The current wall-clock interval of a stream, s (None: disabled or not streamable)."""
        return self._intervals_s.get(msg_id)

    # ------------------------------------------------------------------ inputs
    def on_tick(self, state: VehicleState, tick: Tick, t_wall_s: float) -> Frames:
        """Take note of one autopilot tick; STATUSTEXT its events and send due telemetry.

        Cheap when nothing is due (the lockstep hot path): a few attribute stores and one
        comparison.

        Args:
            state: The vehicle state the tick answered.
            tick: The autopilot's tick.
            t_wall_s: Wall time now, Unix s.

        Returns:
            Frames to send (often none).
        """
        self._state = state
        self._tick = tick
        self._t_sim_s = state.t_sim_s
        if self._first_pos_world_m is None:
            self._first_pos_world_m = state.pos_world_m
        if not tick.events and t_wall_s < self._next_any_due_s \
                and state.t_sim_s < self._next_any_due_sim_s \
                and (tick.mode, tick.armed) == self._last_mode_armed:
            return []
        out: Frames = []
        for event in tick.events:
            self._emit(self._statustext(int(event.severity), event.text), out)
        if self._last_mode_armed is None:
            self._last_mode_armed = (tick.mode, tick.armed)
        elif (tick.mode, tick.armed) != self._last_mode_armed:
            # A mode or arming change is announced at once with an extra HEARTBEAT (the 1 Hz
            # wall-clock one would report it up to ~30 s of sim time late at --speed max).
            self._last_mode_armed = (tick.mode, tick.armed)
            self._emit(self._heartbeat(), out)
        if t_wall_s >= self._next_any_due_s or state.t_sim_s >= self._next_any_due_sim_s:
            self._stream(t_wall_s, out)
        return out

    def poll(self, t_wall_s: float) -> Frames:
        """Send due telemetry when no vehicle state is arriving (HEARTBEAT keeps flowing).

        Args:
            t_wall_s: Wall time now, Unix s.

        Returns:
            Frames to send.
        """
        out: Frames = []
        if t_wall_s >= self._next_any_due_s:
            self._stream(t_wall_s, out)
        return out

    def on_frame(self, frame: bytes, t_wall_s: float) -> Frames:
        """Handle one raw MAVLink frame from ``mavlink/up`` (never raises on bad input).

        Args:
            frame: The frame's bytes, verbatim.
            t_wall_s: Wall time now, Unix s.

        Returns:
            Frames to send in answer (ACKs, PARAM_VALUEs, ...).
        """
        self.stats.received += 1
        out: Frames = []
        msg = self._decode(frame, t_wall_s)
        if msg is None:
            return out
        handler = self._handlers.get(msg.get_msgId())
        try:
            if handler is not None:
                handler(msg, t_wall_s, out)
            self.stats.handled += 1
        except _InvalidFieldError as exc:
            self._drop("invalid", f"{msg.get_type()}: {exc}", t_wall_s)
        except Exception:  # a bug must not take the vehicle down: log it, drop the frame
            logger.exception("error handling %s; frame dropped", msg.get_type())
            self._drop("invalid", f"{msg.get_type()}: handler error", t_wall_s)
        return out

    # ------------------------------------------------------------------ decoding
    def _decode(self, frame: bytes, t_wall_s: float) -> object | None:
        if len(frame) < 8 or frame[0] not in (
            mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1
        ):
            self._drop("undecodable", "not a MAVLink frame", t_wall_s)
            return None
        if frame[0] == mavlink.PROTOCOL_MARKER_V2 and frame[2] & ~mavlink.MAVLINK_IFLAG_SIGNED:
            self._drop("undecodable", f"incompat flags 0x{frame[2]:02x}", t_wall_s)
            return None
        key = self.config.signing_key
        if key is not None:
            self._bump_signing_timestamp(t_wall_s)
            # Check the signature before pymavlink does: it records a stream's timestamp
            # even for a wrong signature, which would let a wrong-key sender lock a stream out.
            signed = frame[0] == mavlink.PROTOCOL_MARKER_V2 and frame[2] & 0x01
            if signed and (
                len(frame) < 25 or hashlib.sha256(key + frame[:-6]).digest()[:6] != frame[-6:]
            ) and frame_msg_id(frame) not in self.config.unsigned_allowed_ids:
                self._drop("bad_signature", "wrong signature", t_wall_s)
                return None
        try:
            msg = self._mav.decode(bytearray(frame))
        except mavlink.MAVError as exc:
            text = str(exc.message if hasattr(exc, "message") else exc)
            kind = "bad_signature" if "signature" in text else "undecodable"
            self._drop(kind, text, t_wall_s)
            return None
        except Exception as exc:  # struct errors, bad strings, ...
            self._drop("undecodable", f"{type(exc).__name__}: {exc}", t_wall_s)
            return None
        if isinstance(msg, mavlink.MAVLink_unknown):
            self._drop("unknown", f"unknown message id {msg.get_msgId()}", t_wall_s)
            return None
        if isinstance(msg, mavlink.MAVLink_bad_data):  # pragma: no cover - decode raises instead
            self._drop("undecodable", str(msg.reason), t_wall_s)
            return None
        return msg

    def _drop(self, kind: str, reason: str, t_wall_s: float) -> None:
        setattr(self.stats, kind, getattr(self.stats, kind) + 1)
        if t_wall_s - self._last_drop_log_s >= 5.0:
            self._last_drop_log_s = t_wall_s
            logger.warning(
                "dropped MAVLink frame (%s: %s); %d dropped of %d received",
                kind, reason, self.stats.dropped, self.stats.received,
            )

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        c = self.config
        ok = target_system in (0, c.system_id) and (
            target_component is None or target_component in (0, c.component_id)
        )
        if not ok:
            self.stats.not_for_us += 1
        return ok

    # ------------------------------------------------------------------ output helpers
    def _emit(self, msg: object | None, out: Frames) -> None:
        if msg is None:
            return
        buf = msg.pack(self._mav)  # type: ignore[attr-defined]
        self._mav.seq = (self._mav.seq + 1) % 256
        out.append(buf)
        self.stats.sent += 1

    def _bump_signing_timestamp(self, t_wall_s: float) -> None:
        ts = int((t_wall_s - _SIGNING_EPOCH_UNIX_S) * 1e5)
        self._mav.signing.timestamp = max(self._mav.signing.timestamp, ts)

    def _own_text(self, severity: Severity, text: str, t_wall_s: float, out: Frames) -> None:
        """A STATUSTEXT of the endpoint's own (rejections), rate-limited."""
        if t_wall_s - self._last_own_text_s < self.config.statustext_min_interval_s:
            return
        self._last_own_text_s = t_wall_s
        self._emit(self._statustext(int(severity), text), out)

    def _statustext(self, severity: int, text: str) -> object:
        return self._mav.statustext_encode(severity, text[:50].encode("ascii", "replace"))

    def _ack(self, command: int, result: int, msg: object, out: Frames) -> None:
        self._emit(
            self._mav.command_ack_encode(
                command, int(result), 0, 0,
                msg.get_srcSystem(), msg.get_srcComponent(),  # type: ignore[attr-defined]
            ),
            out,
        )

    @property
    def _time_boot_ms(self) -> int:
        return int(self._t_sim_s * 1000.0) & 0xFFFFFFFF

    # ------------------------------------------------------------------ streams
    def _stream(self, t_wall_s: float, out: Frames) -> None:
        if self.config.signing_key is not None:
            self._bump_signing_timestamp(t_wall_s)
        next_wall = next_sim = math.inf
        have_state = self._state is not None
        for msg_id, interval in self._intervals_s.items():
            if interval is None:
                continue
            on_sim = msg_id in SIM_CLOCK_STREAMS
            if on_sim and not have_state:
                continue
            now = self._t_sim_s if on_sim else t_wall_s
            due = self._next_due_s[msg_id]
            if now >= due:
                self._emit(self._builders[msg_id](), out)
                # Keep the cadence but never burst to catch up after a pause.
                due = due + interval if now - due < interval else now + interval
                self._next_due_s[msg_id] = due
            if on_sim:
                next_sim = min(next_sim, due)
            else:
                next_wall = min(next_wall, due)
        self._next_any_due_s = next_wall
        self._next_any_due_sim_s = next_sim

    def _set_interval(self, msg_id: int, interval_us: float) -> bool:
        if msg_id not in self._intervals_s:
            return False
        if interval_us == -1:
            self._intervals_s[msg_id] = None
        elif interval_us == 0:
            self._intervals_s[msg_id] = self.config.stream_intervals_s.get(
                msg_id, DEFAULT_STREAM_INTERVALS_S[msg_id]
            )
        elif interval_us > 0:
            self._intervals_s[msg_id] = max(interval_us * 1e-6, 1e-3)
        else:
            return False
        self._next_due_s[msg_id] = 0.0
        self._next_any_due_s = 0.0
        self._next_any_due_sim_s = 0.0
        return True

    # ------------------------------------------------------------------ message builders
    def _heartbeat(self) -> object:
        base_mode, custom_mode, status = self.autopilot.heartbeat()
        return self._mav.heartbeat_encode(
            MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base_mode, custom_mode, status
        )

    def _sys_status(self) -> object:
        ap = self.autopilot
        health = _SENSORS_PRESENT & ~_SENSOR_PREARM_CHECK & ~_SENSOR_GEOFENCE
        if ap.armed or ap.prearm_failure(self._t_sim_s) is None:
            health |= _SENSOR_PREARM_CHECK
        s = self._state
        if s is None or ap.config.geofence.contains(s.pos_world_m):
            health |= _SENSOR_GEOFENCE
        st = self.stats
        drop_rate = 0 if st.received == 0 else min(10000, st.dropped * 10000 // st.received)
        return self._mav.sys_status_encode(
            _SENSORS_PRESENT, _SENSORS_PRESENT, health, 0,
            _UINT16_MAX, -1, -1,
            drop_rate, _u16(st.dropped),
            _u16(st.undecodable), _u16(st.unknown), _u16(st.bad_signature), _u16(st.invalid),
        )

    def _extended_sys_state(self) -> object:
        return self._mav.extended_sys_state_encode(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(self.autopilot.landed_state)
        )

    def _attitude(self) -> object | None:
        s = self._state
        if s is None:
            return None
        q_wxyz = frames.quat_xyzw_enu_flu_to_wxyz_ned_frd(s.quat_world_xyzw)
        roll, pitch, yaw = frames.euler_rad_from_quat_xyzw(frames.quat_wxyz_to_xyzw(q_wxyz))
        p, q, r = frames.flu_to_frd(s.omega_body_rad_s)
        return self._mav.attitude_encode(
            self._time_boot_ms, float(roll), float(pitch), float(yaw), float(p), float(q), float(r)
        )

    def _attitude_quaternion(self) -> object | None:
        s = self._state
        if s is None:
            return None
        w, x, y, z = frames.quat_xyzw_enu_flu_to_wxyz_ned_frd(s.quat_world_xyzw)
        p, q, r = frames.flu_to_frd(s.omega_body_rad_s)
        return self._mav.attitude_quaternion_encode(
            self._time_boot_ms, float(w), float(x), float(y), float(z), float(p), float(q), float(r)
        )

    def _local_position_ned(self) -> object | None:
        s = self._state
        if s is None:
            return None
        n, e, d = frames.enu_to_ned(s.pos_world_m)
        vn, ve, vd = frames.enu_to_ned(s.vel_world_m_s)
        return self._mav.local_position_ned_encode(
            self._time_boot_ms, float(n), float(e), float(d), float(vn), float(ve), float(vd)
        )

    def _geodetic(self, pos_world_m: tuple[float, float, float]) -> tuple[int, int, int]:
        """(lat degE7, lon degE7, alt AMSL mm) of a world ENU position (flat earth)."""
        c = self.config
        n, e, _ = frames.enu_to_ned(pos_world_m)
        lat = c.origin_lat_deg + math.degrees(float(n) / _EARTH_RADIUS_M)
        lon = c.origin_lon_deg + math.degrees(
            float(e) / (_EARTH_RADIUS_M * math.cos(math.radians(c.origin_lat_deg)))
        )
        alt_mm = (c.origin_alt_m + pos_world_m[2]) * 1000.0
        return round(lat * 1e7), round(lon * 1e7), round(alt_mm)

    def _home_world_m(self) -> tuple[float, float, float] | None:
        home = self.autopilot.home_world_m
        return home if home is not None else self._first_pos_world_m

    def _heading_cdeg(self, s: VehicleState) -> int:
        yaw_ned = frames.yaw_enu_to_ned_rad(frames.yaw_rad_from_quat_xyzw(s.quat_world_xyzw))
        return round(math.degrees(float(yaw_ned)) * 100.0) % 36000

    def _global_position_int(self) -> object | None:
        s = self._state
        if s is None:
            return None
        lat, lon, alt_mm = self._geodetic(s.pos_world_m)
        home = self._home_world_m() or s.pos_world_m
        rel_mm = round((s.pos_world_m[2] - home[2]) * 1000.0)
        vn, ve, vd = (round(float(v) * 100.0) for v in frames.enu_to_ned(s.vel_world_m_s))
        return self._mav.global_position_int_encode(
            self._time_boot_ms, lat, lon, alt_mm, rel_mm, vn, ve, vd, self._heading_cdeg(s)
        )

    def _gps_raw_int(self) -> object | None:
        s = self._state
        if s is None:
            return None
        lat, lon, alt_mm = self._geodetic(s.pos_world_m)
        vn, ve, _ = frames.enu_to_ned(s.vel_world_m_s)
        speed_cm_s = round(math.hypot(float(vn), float(ve)) * 100.0)
        cog = round(math.degrees(math.atan2(float(ve), float(vn))) * 100.0) % 36000
        return self._mav.gps_raw_int_encode(
            round(self._t_sim_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, lat, lon, alt_mm,
            80, 120, speed_cm_s, cog, 12,
        )

    def _vfr_hud(self) -> object | None:
        s = self._state
        if s is None:
            return None
        speed = math.hypot(s.vel_world_m_s[0], s.vel_world_m_s[1])
        throttle = 0
        tick = self._tick
        if tick is not None and any(tick.motor_rpm):
            mean_rpm = sum(tick.motor_rpm) / 4.0
            throttle = round(min(100.0, 100.0 * mean_rpm / self.autopilot.params.max_rpm))
        heading_deg = self._heading_cdeg(s) // 100
        return self._mav.vfr_hud_encode(
            speed, speed, heading_deg, throttle,
            self.config.origin_alt_m + s.pos_world_m[2], s.vel_world_m_s[2],
        )

    def _position_target(self) -> object | None:
        tick = self._tick
        if tick is None or tick.reference is None:
            return None
        ref = tick.reference
        n, e, d = frames.enu_to_ned(ref.pos_world_m)
        yaw = float(frames.yaw_enu_to_ned_rad(ref.yaw_enu_rad))
        return self._mav.position_target_local_ned_encode(
            self._time_boot_ms, MAV_FRAME_LOCAL_NED, TYPE_MASK_POSITION_YAW,
            float(n), float(e), float(d), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, 0.0,
        )

    def _home_position(self) -> object | None:
        home = self._home_world_m()
        if home is None:
            return None
        lat, lon, alt_mm = self._geodetic(home)
        n, e, d = frames.enu_to_ned(home)
        return self._mav.home_position_encode(
            lat, lon, alt_mm, float(n), float(e), float(d), [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, round(self._t_sim_s * 1e6),
        )

    def _autopilot_version(self) -> object:
        return self._mav.autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0,
            b"\x00" * 8, b"\x00" * 8, b"\x00" * 8, 0, 0, self.config.system_id, [0] * 18,
        )

    # ------------------------------------------------------------------ handlers
    def _on_heartbeat(self, msg: object, _t_wall_s: float, _out: Frames) -> None:
        if msg.type == MAV_TYPE_GCS:  # type: ignore[attr-defined]
            self.autopilot.on_gcs_heartbeat(self._t_sim_s)

    def _on_timesync(self, msg: object, _t_wall_s: float, out: Frames) -> None:
        if msg.tc1 != 0:  # type: ignore[attr-defined]
            return  # a reply to someone else's request
        self._emit(
            self._mav.timesync_encode(round(self._t_sim_s * 1e9), msg.ts1),  # type: ignore[attr-defined]
            out,
        )

    def _on_ftp(self, msg: object, _t_wall_s: float, out: Frames) -> None:
        m = msg  # FILE_TRANSFER_PROTOCOL
        if not self._for_us(m.target_system, m.target_component):  # type: ignore[attr-defined]
            return
        payload = bytes(m.payload).ljust(12, b"\x00")  # type: ignore[attr-defined]
        seq = int.from_bytes(payload[0:2], "little")
        session = payload[2]
        opcode = payload[3]
        error = _FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_OPEN_LIKE else _FTP_ERR_UNKNOWN_COMMAND
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        reply[2] = session
        reply[3] = _FTP_NAK
        reply[4] = 1  # size
        reply[5] = opcode  # req_opcode
        reply[12] = error
        self._emit(
            self._mav.file_transfer_protocol_encode(
                0, m.get_srcSystem(), m.get_srcComponent(), list(reply)  # type: ignore[attr-defined]
            ),
            out,
        )

    def _on_mission_request_list(self, msg: object, _t_wall_s: float, out: Frames) -> None:
        if not self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
            return
        self._emit(
            self._mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), 0,  # type: ignore[attr-defined]
                msg.mission_type,  # type: ignore[attr-defined]
            ),
            out,
        )

    def _on_mission_count(self, msg: object, _t_wall_s: float, out: Frames) -> None:
        if not self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
            return
        result = _MISSION_ACCEPTED if msg.count == 0 else _MISSION_UNSUPPORTED  # type: ignore[attr-defined]
        self._mission_ack(msg, result, out)

    def _on_mission_clear_all(self, msg: object, _t_wall_s: float, out: Frames) -> None:
        if not self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
            return
        self._mission_ack(msg, _MISSION_ACCEPTED, out)

    def _mission_ack(self, msg: object, result: int, out: Frames) -> None:
        self._emit(
            self._mav.mission_ack_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), result,  # type: ignore[attr-defined]
                msg.mission_type,  # type: ignore[attr-defined]
            ),
            out,
        )

    # ---------------------------------------------------------------- offboard setpoints
    def _on_setpoint(self, msg: object, t_wall_s: float, out: Frames) -> None:
        m = msg  # SET_POSITION_TARGET_LOCAL_NED
        if not self._for_us(m.target_system, m.target_component):  # type: ignore[attr-defined]
            return
        frame = m.coordinate_frame  # type: ignore[attr-defined]
        mask = m.type_mask & 0xFFFF  # type: ignore[attr-defined]
        reason = None
        if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED):
            reason = f"setpoint frame {frame} unsupported"
        elif mask not in (TYPE_MASK_POSITION_YAW, TYPE_MASK_POSITION):
            reason = f"setpoint type_mask {mask} unsupported"
        if reason is not None:
            self.stats.rejected_setpoints += 1
            self._own_text(Severity.WARNING, reason, t_wall_s, out)
            return
        x, y, z = float(m.x), float(m.y), float(m.z)  # type: ignore[attr-defined]
        use_yaw = mask == TYPE_MASK_POSITION_YAW
        yaw_ned = float(m.yaw)  # type: ignore[attr-defined]
        if not _finite(x, y, z) or (use_yaw and not math.isfinite(yaw_ned)):
            raise _InvalidFieldError("non-finite setpoint")
        if frame == MAV_FRAME_LOCAL_NED:
            east, north, up = frames.ned_to_enu((x, y, z))
            pos = (float(east), float(north), float(up))
            yaw_enu = float(frames.yaw_ned_to_enu_rad(yaw_ned)) if use_yaw else None
        else:
            s = self._state
            if s is None:
                self.stats.rejected_setpoints += 1
                self._own_text(Severity.WARNING, "BODY_NED setpoint: no state", t_wall_s, out)
                return
            heading_enu = float(frames.yaw_rad_from_quat_xyzw(s.quat_world_xyzw))
            offset_flu = frames.frd_to_flu((x, y, z))
            offset_world = frames.rotate_vector_xyzw(
                frames.quat_xyzw_from_yaw_rad(heading_enu), offset_flu
            )
            pos = (
                s.pos_world_m[0] + float(offset_world[0]),
                s.pos_world_m[1] + float(offset_world[1]),
                s.pos_world_m[2] + float(offset_world[2]),
            )
            # Body yaw is clockwise (FRD): a positive yaw turns right, i.e. ENU yaw decreases.
            yaw_enu = (
                float(frames.wrap_angle_rad(heading_enu - yaw_ned)) if use_yaw else None
            )
        result = self.autopilot.on_setpoint(pos, yaw_enu, self._t_sim_s)
        if not result.accepted:
            self.stats.rejected_setpoints += 1

    # ---------------------------------------------------------------- modes and commands
    def _on_set_mode(self, msg: object, _t_wall_s: float, out: Frames) -> None:
        m = msg  # SET_MODE (legacy)
        if not self._for_us(m.target_system):  # type: ignore[attr-defined]
            return
        mode = None
        if m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:  # type: ignore[attr-defined]
            mode = decode_px4_custom_mode(m.custom_mode)  # type: ignore[attr-defined]
        result = (
            MavResult.DENIED
            if mode is None
            else self.autopilot.handle_command(SetMode(mode), self._t_sim_s).result
        )
        self._ack(mavlink.MAV_CMD_DO_SET_MODE, result, msg, out)

    def _on_command_long(self, msg: object, t_wall_s: float, out: Frames) -> None:
        m = msg
        if not self._for_us(m.target_system, m.target_component):  # type: ignore[attr-defined]
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)  # type: ignore[attr-defined]
        self._command(
            m.command, p=params, frame=None, msg=msg, t_wall_s=t_wall_s, out=out
        )  # type: ignore[attr-defined]

    def _on_command_int(self, msg: object, t_wall_s: float, out: Frames) -> None:
        m = msg
        if not self._for_us(m.target_system, m.target_component):  # type: ignore[attr-defined]
            return
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)  # type: ignore[attr-defined]
        self._command(
            m.command, p=params, frame=m.frame, msg=msg, t_wall_s=t_wall_s, out=out
        )  # type: ignore[attr-defined]

    def _command(
        self,
        command: int,
        *,
        p: tuple[float, ...],
        frame: int | None,
        msg: object,
        t_wall_s: float,
        out: Frames,
    ) -> None:
        extra: Frames = []
        result = self._execute(command, p, frame, t_wall_s, extra)
        self._ack(command, result, msg, out)
        out.extend(extra)

    def _execute(
        self, command: int, p: tuple[float, ...], frame: int | None, t_wall_s: float, out: Frames
    ) -> int:
        ap = self.autopilot
        t = self._t_sim_s
        cmd: Command | None = None
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == FORCE_MAGIC
            if p[0] == 1.0:
                cmd = Arm(force=force)
            elif p[0] == 0.0:
                cmd = Disarm(force=force)
            else:
                self._own_text(Severity.WARNING, f"arm/disarm: bad param1 {p[0]}", t_wall_s, out)
                return MavResult.DENIED
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            altitude = self._takeoff_altitude_m(p[6], frame)
            yaw_enu = (
                float(frames.yaw_ned_to_enu_rad(math.radians(p[3])))
                if math.isfinite(p[3]) else None
            )
            cmd = Takeoff(altitude_m=altitude, yaw_enu_rad=yaw_enu)
        elif command == mavlink.MAV_CMD_NAV_LAND:
            cmd = Land()
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            cmd = ReturnToLaunch()
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            mode = decode_do_set_mode(p[0], p[1], p[2], profile="px4")
            if mode is None:
                self._own_text(Severity.WARNING, "DO_SET_MODE: mode not available", t_wall_s, out)
                return MavResult.DENIED
            cmd = SetMode(mode)
        elif command == mavlink.MAV_CMD_MISSION_START:
            self._own_text(Severity.WARNING, "MISSION_START: no mission support", t_wall_s, out)
            return MavResult.DENIED
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not _finite(p[0], p[1]) or not self._set_interval(int(p[0]), p[1]):
                return MavResult.DENIED
            return MavResult.ACCEPTED
        elif command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]) or int(p[0]) not in self._builders:
                return MavResult.DENIED
            interval = self._intervals_s.get(int(p[0]))
            interval_us = 0 if int(p[0]) not in self._intervals_s else (
                -1 if interval is None else round(interval * 1e6)
            )
            self._emit(self._mav.message_interval_encode(int(p[0]), interval_us), out)
            return MavResult.ACCEPTED
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(p[0]) or int(p[0]) not in self._builders:
                return MavResult.DENIED
            reply = self._builders[int(p[0])]()
            if reply is None:
                return MavResult.TEMPORARILY_REJECTED  # no vehicle state / home yet
            self._emit(reply, out)
            return MavResult.ACCEPTED
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._emit(self._autopilot_version(), out)
            return MavResult.ACCEPTED
        elif command == mavlink.MAV_CMD_GET_HOME_POSITION:
            reply = self._home_position()
            if reply is None:
                return MavResult.TEMPORARILY_REJECTED
            self._emit(reply, out)
            return MavResult.ACCEPTED
        if cmd is None:
            return MavResult.UNSUPPORTED
        ack: Ack = ap.handle_command(cmd, t)
        return ack.result

    def _takeoff_altitude_m(self, p7: float, frame: int | None) -> float | None:
        """Take-off altitude above home, m, from NAV_TAKEOFF's param 7 / z.

        NaN means the default (``MIS_TAKEOFF_ALT``). COMMAND_INT says its frame: a relative-alt
        global frame is above home, a global frame AMSL. For COMMAND_LONG, PX4 reads AMSL and
        ArduCopter/MAVProxy relative: a value at or above home's AMSL altitude is taken as AMSL,
        one below it as relative (home is hundreds of metres AMSL at the default origin).
        """
        if not math.isfinite(p7):
            return None
        home = self._home_world_m()
        home_amsl_m = self.config.origin_alt_m + (home[2] if home is not None else 0.0)
        if frame in _GLOBAL_RELATIVE_FRAMES:
            return p7
        if frame in _GLOBAL_AMSL_FRAMES or p7 >= home_amsl_m:
            return p7 - home_amsl_m
        return p7

    # ---------------------------------------------------------------- parameters
    def _build_param_names(self) -> list[str]:
        names = list(self._param_values())
        return names

    def _param_values(self) -> dict[str, float]:
        c = self.autopilot.config
        values: dict[str, float] = {}
        if self._pids:
            values.update(self._pids[0].gains.to_params())  # type: ignore[attr-defined]
        n_lo, e_lo, d_lo = (float(v) for v in frames.enu_to_ned(c.geofence.max_world_m))
        n_hi, e_hi, d_hi = (float(v) for v in frames.enu_to_ned(c.geofence.min_world_m))
        n_lo, n_hi = sorted((n_lo, n_hi))
        e_lo, e_hi = sorted((e_lo, e_hi))
        d_lo, d_hi = sorted((d_lo, d_hi))
        values.update({
            "MIS_TAKEOFF_ALT": c.takeoff_alt_m,
            "COM_OF_LOSS_T": c.offboard_loss_timeout_s,
            "COM_DL_LOSS_T": c.gcs_loss_timeout_s,
            "COM_FAIL_ACT_T": c.gcs_loss_land_delay_s,
            "OFB_TRUST_RAD": c.trust_radius_m,
            "GF_NORTH_MIN": n_lo,
            "GF_NORTH_MAX": n_hi,
            "GF_EAST_MIN": e_lo,
            "GF_EAST_MAX": e_hi,
            "GF_DOWN_MIN": d_lo,
            "GF_DOWN_MAX": d_hi,
        })
        return values

    def _param_value_msg(self, name: str, values: dict[str, float]) -> object:
        return self._mav.param_value_encode(
            name.encode("ascii"), float(values[name]), mavlink.MAV_PARAM_TYPE_REAL32,
            len(self._param_names), self._param_names.index(name),
        )

    def _on_param_request_list(self, msg: object, _t_wall_s: float, out: Frames) -> None:
        if not self._for_us(msg.target_system, msg.target_component):  # type: ignore[attr-defined]
            return
        values = self._param_values()
        for name in self._param_names:
            self._emit(self._param_value_msg(name, values), out)

    def _on_param_request_read(self, msg: object, _t_wall_s: float, out: Frames) -> None:
        m = msg
        if not self._for_us(m.target_system, m.target_component):  # type: ignore[attr-defined]
            return
        index = m.param_index  # type: ignore[attr-defined]
        name = _param_id(m.param_id)  # type: ignore[attr-defined]
        if index >= 0:
            if index >= len(self._param_names):
                return
            name = self._param_names[index]
        if name not in self._param_names:
            logger.debug("PARAM_REQUEST_READ of unknown %r", name)
            return
        self._emit(self._param_value_msg(name, self._param_values()), out)

    def _on_param_set(self, msg: object, t_wall_s: float, out: Frames) -> None:
        m = msg
        if not self._for_us(m.target_system, m.target_component):  # type: ignore[attr-defined]
            return
        name = _param_id(m.param_id)  # type: ignore[attr-defined]
        if name not in self._param_names:
            self._own_text(Severity.WARNING, f"unknown param {name}", t_wall_s, out)
            return
        value = float(m.param_value)  # type: ignore[attr-defined]
        if not math.isfinite(value):
            raise _InvalidFieldError(f"{name} = {value}")
        try:
            self._apply_param(name, value)
        except (ValueError, KeyError) as exc:
            logger.warning("PARAM_SET %s = %s refused: %s", name, value, exc)
            self._own_text(Severity.WARNING, f"param {name} refused", t_wall_s, out)
        else:
            logger.info("param %s set to %s", name, value)
        self._emit(self._param_value_msg(name, self._param_values()), out)

    def _apply_param(self, name: str, value: float) -> None:
        ap = self.autopilot
        c = ap.config
        if name.startswith("CP_"):
            new = self._pids[0].gains.with_params({name: value})  # type: ignore[attr-defined]
            for pid in self._pids:
                pid.gains = new  # type: ignore[attr-defined]
            return
        simple = {
            "MIS_TAKEOFF_ALT": "takeoff_alt_m",
            "COM_OF_LOSS_T": "offboard_loss_timeout_s",
            "COM_DL_LOSS_T": "gcs_loss_timeout_s",
            "COM_FAIL_ACT_T": "gcs_loss_land_delay_s",
            "OFB_TRUST_RAD": "trust_radius_m",
        }
        if name in simple:
            if value < 0.0:
                raise ValueError("must be >= 0")
            ap.config = dataclasses.replace(c, **{simple[name]: value})
            return
        values = self._param_values()
        values[name] = value
        for axis in ("NORTH", "EAST", "DOWN"):
            if not values[f"GF_{axis}_MIN"] < values[f"GF_{axis}_MAX"]:
                raise ValueError(f"GF_{axis}_MIN must be < GF_{axis}_MAX")
        lo_ned = (values["GF_NORTH_MIN"], values["GF_EAST_MIN"], values["GF_DOWN_MIN"])
        hi_ned = (values["GF_NORTH_MAX"], values["GF_EAST_MAX"], values["GF_DOWN_MAX"])
        a = frames.ned_to_enu(lo_ned)
        b = frames.ned_to_enu(hi_ned)
        lo = tuple(float(min(u, v)) for u, v in zip(a, b, strict=True))
        hi = tuple(float(max(u, v)) for u, v in zip(a, b, strict=True))
        if not all(x < y for x, y in zip(lo, hi, strict=True)):
            raise ValueError("geofence min must be < max")
        ap.config = dataclasses.replace(c, geofence=Geofence(lo, hi))  # type: ignore[arg-type]


def _param_id(raw: object) -> str:
    """A PARAM_* ``param_id`` (char[16], NUL-padded) as a str."""
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def frame_msg_id(frame: bytes) -> int | None:
    """The message id in a MAVLink 2 (or 1) frame header, None if too short."""
    if len(frame) >= 10 and frame[0] == mavlink.PROTOCOL_MARKER_V2:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if len(frame) >= 6 and frame[0] == mavlink.PROTOCOL_MARKER_V1:
        return frame[5]
    return None


def signing_key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key MAVProxy derives from a passphrase: SHA-256 of it."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


__all__ = [
    "CAPABILITIES",
    "DEFAULT_STREAM_INTERVALS_S",
    "EndpointConfig",
    "EndpointStats",
    "MavlinkEndpoint",
    "signing_key_from_passphrase",
]
