"""The ground side's MAVLink client core: what MAVSDK does for an offboard app, as pure code.

It turns telemetry frames from the vehicle into a :class:`Telemetry` snapshot (ENU, sim time)
and builds the command and setpoint frames a mission needs: GCS heartbeat, parameter set and
read, arm/disarm, take-off, land, PX4-encoded mode changes (OFFBOARD, HOLD, AUTO.MISSION),
SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED (position + yaw, or position + velocity +
acceleration feed-forward + yaw), and the ground side of a mission upload (MISSION_COUNT,
MISSION_ITEM_INT, MISSION_START, REQUEST_MESSAGE for the vehicle's GPS_GLOBAL_ORIGIN). Every
number of the profile (modes, masks, commands, the crash signal) comes from
:mod:`protocol.px4`. No sockets, no Zenoh, no clocks: the caller passes wall time in where a
timeout needs it and sends the frames it gets back.

Identity: system 245, component 190, as MAVSDK uses; the vehicle is system 1, component 1.
Sim time is read from the vehicle's ``time_boot_ms`` (the vehicle stamps it with sim time),
so references indexed by it are correct at any ``--speed``.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from typing import NamedTuple

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2

from protocol.frames import (
    enu_to_ned,
    ned_to_enu,
    yaw_enu_to_ned_rad,
    yaw_ned_to_enu_rad,
)
from protocol.geodetic import GeodeticOrigin
from protocol.px4 import (
    MAV_FRAME_LOCAL_NED,
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    PX4_OFFBOARD,
    TYPE_MASK_FULL,
    TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW,
    TYPE_MASK_POSITION_YAW,
    MavCmd,
    MissionType,
    Px4Main,
    Px4Mode,
    decode_px4_custom_mode,
    is_armed,
    is_booting_status,
    is_crash_status,
    param_id_str,
    signing_timestamp,
)

logger = logging.getLogger(__name__)

_BASE_MODE_CUSTOM = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


@dataclass(slots=True)
class Telemetry:
    """The latest vehicle telemetry, in the world ENU frame.

    Attributes:
        t_sim_s: Vehicle time of the newest timed message, s (sim time).
        pos_world_m: Position ENU, m (from LOCAL_POSITION_NED), or None before the first.
        vel_world_m_s: Velocity ENU, m/s.
        yaw_enu_rad: Yaw, rad (from ATTITUDE / ATTITUDE_QUATERNION).
        armed: From HEARTBEAT base_mode.
        px4_main_mode / px4_sub_mode: From HEARTBEAT custom_mode (PX4 encoding).
        crashed: The vehicle reports a crash (HEARTBEAT ``system_status``, the typed signal of
            :func:`protocol.px4.is_crash_status`; cleared when it is armed again).
        landed_state: EXTENDED_SYS_STATE landed_state (MAV_LANDED_STATE).
        last_heartbeat_wall_s: Wall time of the last vehicle heartbeat, s.
        last_rx_wall_s: Wall time of the last frame from the vehicle, s.
        sim_restarts: Times the vehicle's clock went back by more than
            :data:`SIM_RESTART_BACKSTEP_S` (its simulator restarted: a new timeline).
        status_texts: STATUSTEXT strings received (newest last), for people.
        params: PARAM_VALUEs received, id → value.
        origin: The geodetic origin of the vehicle's world frame (GPS_GLOBAL_ORIGIN), or None
            before one arrives.
        mission_seq / mission_total / mission_state: The last MISSION_CURRENT: the item being
            flown (the count once complete), the item count and ``MISSION_STATE``
            (:class:`protocol.px4.MissionState`); None before the first.
    """

    t_sim_s: float = 0.0
    pos_world_m: tuple[float, float, float] | None = None
    vel_world_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_enu_rad: float = 0.0
    armed: bool = False
    px4_main_mode: int = 0
    px4_sub_mode: int = 0
    crashed: bool = False
    landed_state: int = mavlink2.MAV_LANDED_STATE_UNDEFINED
    last_heartbeat_wall_s: float | None = None
    last_rx_wall_s: float | None = None
    sim_restarts: int = 0
    status_texts: list[str] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    origin: GeodeticOrigin | None = None
    mission_seq: int | None = None
    mission_total: int | None = None
    mission_state: int | None = None

    @property
    def in_offboard(self) -> bool:
        """True while the vehicle reports OFFBOARD."""
        return self.px4_main_mode == Px4Main.OFFBOARD

    @property
    def mode(self) -> Px4Mode:
        """The PX4 (main, sub) mode of the last HEARTBEAT."""
        return Px4Mode(self.px4_main_mode, self.px4_sub_mode)


class MissionItemInt(NamedTuple):
    """The fields of one MISSION_ITEM_INT after the target (see the MAVLink message).

    Attributes:
        seq: Index in the mission, 0-based.
        frame: ``MAV_FRAME`` of x/y/z.
        command: ``MAV_CMD`` of the item.
        param1, param2, param3, param4: The command's parameters (units per command).
        x, y: Latitude / longitude, degE7 (global frames).
        z: Altitude, m (AMSL in ``MAV_FRAME_GLOBAL_INT``).
    """

    seq: int
    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float


SIM_RESTART_BACKSTEP_S = 1.0
"""A vehicle clock that goes back by more than this, s, means the simulator restarted."""


class VehicleClient:
    """Encodes commands for, and decodes telemetry from, one vehicle."""

    def __init__(self, target_system: int = 1, target_component: int = 1,
                 own_system: int = 245, own_component: int = 190) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self._mav = mavlink2.MAVLink(None, srcSystem=own_system, srcComponent=own_component)
        self._mav.robust_parsing = True
        self._parser = mavlink2.MAVLink(None, srcSystem=own_system, srcComponent=own_component)
        self._parser.robust_parsing = True
        self.telemetry = Telemetry()
        self.acks: dict[int, int] = {}
        self.rejected_frames = 0

    # ------------------------------------------------------------------ telemetry
    def feed(self, frame: bytes, wall_s: float) -> list[mavlink2.MAVLink_message]:
        """Decode one frame from the vehicle; update :attr:`telemetry`; return the messages."""
        try:
            messages = self._parser.parse_buffer(frame) or []
        except mavlink2.MAVError as exc:
            self.rejected_frames += 1
            logger.debug("undecodable frame from the vehicle: %s", exc)
            return []
        out = []
        for msg in messages:
            if msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != self.target_system:
                self.rejected_frames += msg.get_type() == "BAD_DATA"
                continue
            self._apply(msg, wall_s)
            out.append(msg)
        return out

    def _apply(self, msg: mavlink2.MAVLink_message, wall_s: float) -> None:
        tel = self.telemetry
        tel.last_rx_wall_s = wall_s
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcComponent() == self.target_component:
            tel.last_heartbeat_wall_s = wall_s
            if is_booting_status(msg.system_status):
                return  # alive, but its arming and mode say nothing yet (a restarted autopilot)
            tel.armed = is_armed(msg.base_mode)
            tel.px4_main_mode, tel.px4_sub_mode = decode_px4_custom_mode(msg.custom_mode)
            tel.crashed = is_crash_status(msg.system_status)
        elif kind == "LOCAL_POSITION_NED":
            self._vehicle_time(msg.time_boot_ms / 1000.0, latest=True)
            pos = ned_to_enu((msg.x, msg.y, msg.z))
            vel = ned_to_enu((msg.vx, msg.vy, msg.vz))
            tel.pos_world_m = (float(pos[0]), float(pos[1]), float(pos[2]))
            tel.vel_world_m_s = (float(vel[0]), float(vel[1]), float(vel[2]))
        elif kind == "ATTITUDE":
            self._vehicle_time(msg.time_boot_ms / 1000.0, latest=False)
            tel.yaw_enu_rad = float(yaw_ned_to_enu_rad(msg.yaw))
        elif kind == "EXTENDED_SYS_STATE":
            tel.landed_state = msg.landed_state
        elif kind == "COMMAND_ACK":
            self.acks[msg.command] = msg.result
        elif kind == "PARAM_VALUE":
            tel.params[param_id_str(msg.param_id)] = float(msg.param_value)
        elif kind == "GPS_GLOBAL_ORIGIN":
            tel.origin = GeodeticOrigin.from_e7(msg.latitude, msg.longitude, msg.altitude)
        elif kind == "MISSION_CURRENT":
            tel.mission_seq, tel.mission_total = int(msg.seq), int(msg.total)
            tel.mission_state = int(msg.mission_state)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            tel.status_texts.append(text.rstrip("\0"))
            logger.info("vehicle: %s", text.rstrip("\0"))

    def _vehicle_time(self, t_s: float, *, latest: bool) -> None:
        """Take a message's vehicle time: a step back of more than
        :data:`SIM_RESTART_BACKSTEP_S` is a restarted simulator (counted; the new timeline
        starts); smaller reorderings keep the newest time unless ``latest``."""
        tel = self.telemetry
        if t_s < tel.t_sim_s - SIM_RESTART_BACKSTEP_S:
            tel.sim_restarts += 1
            logger.warning("vehicle time went back from %.2f to %.2f s: simulator restarted",
                           tel.t_sim_s, t_s)
            tel.t_sim_s = t_s
        else:
            tel.t_sim_s = t_s if latest else max(tel.t_sim_s, t_s)

    def use_signing(self, key: bytes | None, t_wall_s: float, link_id: int = 2) -> None:
        """Sign every frame from now on with ``key`` (32 bytes; None: stop signing).

        Args:
            key: The vehicle's MAVLink 2 signing key.
            t_wall_s: Wall time now, Unix s (starts the signing timestamp).
            link_id: The signing link id of this client's stream.
        """
        signing = self._mav.signing
        if key is None:
            signing.secret_key, signing.sign_outgoing = None, False
            return
        if len(key) != 32:
            raise ValueError(f"a signing key has 32 bytes, got {len(key)}")
        signing.secret_key, signing.sign_outgoing, signing.link_id = bytes(key), True, link_id
        signing.timestamp = max(signing.timestamp, signing_timestamp(t_wall_s))

    # ------------------------------------------------------------------ commands
    def _pack(self, message: mavlink2.MAVLink_message) -> bytes:
        return bytes(message.pack(self._mav))

    def heartbeat(self) -> bytes:
        """A GCS heartbeat (proof of life for the vehicle's GCS-loss failsafe)."""
        return self._pack(self._mav.heartbeat_encode(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE))

    def command_long(self, command: int, *params: float) -> bytes:
        """A COMMAND_LONG to the vehicle (missing params are 0); forgets any older ack of it."""
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.pop(command, None)
        return self._pack(self._mav.command_long_encode(
            self.target_system, self.target_component, command, 0, *p))

    def arm(self) -> bytes:
        """MAV_CMD_COMPONENT_ARM_DISARM(1)."""
        return self.command_long(MavCmd.COMPONENT_ARM_DISARM, 1.0)

    def disarm(self) -> bytes:
        """MAV_CMD_COMPONENT_ARM_DISARM(0)."""
        return self.command_long(MavCmd.COMPONENT_ARM_DISARM, 0.0)

    def takeoff(self) -> bytes:
        """MAV_CMD_NAV_TAKEOFF with NaN altitude: climb to MIS_TAKEOFF_ALT (as MAVSDK does)."""
        nan = math.nan
        return self.command_long(MavCmd.NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)

    def land(self) -> bytes:
        """MAV_CMD_NAV_LAND here."""
        nan = math.nan
        return self.command_long(MavCmd.NAV_LAND, nan, nan, nan, nan, nan, nan, nan)

    def set_mode(self, mode: Px4Mode) -> bytes:
        """MAV_CMD_DO_SET_MODE in the PX4 encoding (base_mode with CUSTOM_MODE_ENABLED)."""
        return self.command_long(MavCmd.DO_SET_MODE, float(_BASE_MODE_CUSTOM),
                                 float(mode.main), float(mode.sub))

    def set_mode_offboard(self) -> bytes:
        """Switch to OFFBOARD (needs a setpoint stream first)."""
        return self.set_mode(PX4_OFFBOARD)

    def set_mode_hold(self) -> bytes:
        """Switch to AUTO.LOITER (hold position)."""
        return self.set_mode(PX4_AUTO_LOITER)

    def set_mode_mission(self) -> bytes:
        """Switch to AUTO.MISSION (fly the uploaded mission on from its current item)."""
        return self.set_mode(PX4_AUTO_MISSION)

    def request_message(self, msg_id: int) -> bytes:
        """MAV_CMD_REQUEST_MESSAGE: have the vehicle send message ``msg_id`` once."""
        return self.command_long(MavCmd.REQUEST_MESSAGE, float(msg_id))

    def request_origin(self) -> bytes:
        """REQUEST_MESSAGE of GPS_GLOBAL_ORIGIN (the answer lands in ``telemetry.origin``)."""
        return self.request_message(mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)

    def mission_start(self, first: int, last: int) -> bytes:
        """MAV_CMD_MISSION_START: fly the mission from item ``first`` to ``last``."""
        return self.command_long(MavCmd.MISSION_START, float(first), float(last))

    def mission_count(self, count: int) -> bytes:
        """MISSION_COUNT of a mission upload (mission type MISSION)."""
        return self._pack(self._mav.mission_count_encode(
            self.target_system, self.target_component, count, MissionType.MISSION))

    def mission_item_int(self, item: MissionItemInt) -> bytes:
        """MISSION_ITEM_INT (mission type MISSION, autocontinue, not current)."""
        return self._pack(self._mav.mission_item_int_encode(
            self.target_system, self.target_component, item.seq, item.frame, item.command, 0,
            1, item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
            MissionType.MISSION))

    def addressed_to_us(self, msg: mavlink2.MAVLink_message) -> bool:
        """True if ``msg`` (with target fields) is addressed to this ground station."""
        return bool(msg.target_system == self._mav.srcSystem
                    and msg.target_component in (0, self._mav.srcComponent))

    def param_set(self, name: str, value: float) -> bytes:
        """PARAM_SET of a REAL32 parameter."""
        return self._pack(self._mav.param_set_encode(
            self.target_system, self.target_component, name.encode(), float(value),
            mavlink2.MAV_PARAM_TYPE_REAL32))

    def param_request_read(self, name: str) -> bytes:
        """PARAM_REQUEST_READ of one parameter by id (the answer lands in ``telemetry.params``)."""
        return self._pack(self._mav.param_request_read_encode(
            self.target_system, self.target_component, name.encode(), -1))

    def setpoint(self, pos_world_m: tuple[float, float, float], yaw_enu_rad: float,
                 t_sim_s: float, *, vel_world_m_s: tuple[float, float, float] | None = None,
                 acc_world_m_s2: tuple[float, float, float] | None = None,
                 yaw_rate_enu_rad_s: float | None = None) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, stamped with the sample's sim time.

        Without feed-forward: position + yaw (:data:`~protocol.px4.TYPE_MASK_POSITION_YAW`).
        With ``vel_world_m_s`` and ``acc_world_m_s2`` (world ENU, m/s and m/s², both or
        neither): position + velocity + acceleration + yaw
        (:data:`~protocol.px4.TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW`, what MAVSDK's
        ``set_position_velocity_acceleration_ned`` sends); with ``yaw_rate_enu_rad_s`` too,
        the full setpoint (:data:`~protocol.px4.TYPE_MASK_FULL`: yaw and its rate, as PX4's
        trajectory setpoint takes them).
        """
        if (vel_world_m_s is None) != (acc_world_m_s2 is None):
            raise ValueError("give both velocity and acceleration feed-forward, or neither")
        n, e, d = (float(v) for v in enu_to_ned(pos_world_m))
        vn = ve = vd = an = ae = ad = rate_ned = 0.0
        mask = TYPE_MASK_POSITION_YAW
        if vel_world_m_s is not None and acc_world_m_s2 is not None:
            vn, ve, vd = (float(v) for v in enu_to_ned(vel_world_m_s))
            an, ae, ad = (float(v) for v in enu_to_ned(acc_world_m_s2))
            mask = TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW
            if yaw_rate_enu_rad_s is not None:
                rate_ned = -float(yaw_rate_enu_rad_s)  # NED yaw turns clockwise
                mask = TYPE_MASK_FULL
        return self._pack(self._mav.set_position_target_local_ned_encode(
            round(t_sim_s * 1000) & 0xFFFFFFFF, self.target_system, self.target_component,
            MAV_FRAME_LOCAL_NED, mask, n, e, d, vn, ve, vd, an, ae, ad,
            float(yaw_enu_to_ned_rad(yaw_enu_rad)), rate_ned))

