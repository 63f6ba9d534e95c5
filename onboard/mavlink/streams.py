"""The endpoint's telemetry streams: pacing, intervals and the message builders.

A mixin of :class:`~onboard.mavlink.endpoint.MavlinkEndpoint`. Streams in
:data:`~onboard.mavlink.telemetry.SIM_CLOCK_STREAMS` are paced on sim time, the others on
the wall clock; a stream keeps its cadence after a pause but never bursts to catch up. The
field values come from the pure functions of :mod:`onboard.mavlink.telemetry`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from onboard.autopilot import Autopilot, Tick
from onboard.mavlink import telemetry as tm
from onboard.mavlink.commands import MavMessage
from onboard.mavlink.config import EndpointConfig, EndpointStats, Frames
from onboard.mavlink.modes import heartbeat_fields
from protocol.geodetic import GeodeticOrigin, geodetic
from protocol.messages import VehicleState
from protocol.px4 import (
    MAV_AUTOPILOT_PX4,
    MAV_FRAME_LOCAL_NED,
    MAV_TYPE_QUADROTOR,
)


class StreamsMixin:
    """Stream pacing and message builders of the endpoint."""

    autopilot: Autopilot
    config: EndpointConfig
    stats: EndpointStats
    _mav: MavMessage
    _state: VehicleState | None
    _tick: Tick | None
    _t_sim_s: float
    _first_pos_world_m: tuple[float, float, float] | None
    _origin: GeodeticOrigin
    _intervals_s: dict[int, float | None]
    _next_due_s: dict[int, float]
    _next_any_due_s: float
    _next_any_due_sim_s: float
    _mission_current: Callable[[], MavMessage]  # MISSION_CURRENT now (the services mixin)
    _signing_key: bytes | None

    def emit(self, msg: MavMessage | None, out: Frames) -> None:  # pragma: no cover
        """Encode ``msg`` onto ``out`` (implemented by the endpoint)."""
        raise NotImplementedError

    def _bump_signing_timestamp(self, t_wall_s: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def _init_streams(self) -> None:
        c = self.config
        self._origin = GeodeticOrigin(c.origin_lat_deg, c.origin_lon_deg, c.origin_alt_m)
        self._intervals_s = dict(c.stream_intervals_s)
        self._next_due_s = {msg_id: 0.0 for msg_id in self._intervals_s}
        self._next_any_due_s = 0.0
        self._next_any_due_sim_s = 0.0
        self._builders: dict[int, Callable[[], MavMessage | None]] = {
            tm.MSG_HEARTBEAT: self._heartbeat,
            tm.MSG_SYS_STATUS: self._sys_status,
            tm.MSG_EXTENDED_SYS_STATE: self._extended_sys_state,
            tm.MSG_ATTITUDE: self._attitude,
            tm.MSG_ATTITUDE_QUATERNION: self._attitude_quaternion,
            tm.MSG_LOCAL_POSITION_NED: self._local_position_ned,
            tm.MSG_GLOBAL_POSITION_INT: self._global_position_int,
            tm.MSG_GPS_RAW_INT: self._gps_raw_int,
            tm.MSG_VFR_HUD: self._vfr_hud,
            tm.MSG_POSITION_TARGET_LOCAL_NED: self._position_target,
            tm.MSG_HOME_POSITION: self._home_position,
            tm.MSG_AUTOPILOT_VERSION: self._autopilot_version,
            tm.MSG_MISSION_CURRENT: self._mission_current,
            tm.MSG_GPS_GLOBAL_ORIGIN: self._gps_global_origin,
        }

    def can_build(self, msg_id: int) -> bool:
        """True for the messages REQUEST_MESSAGE / GET_MESSAGE_INTERVAL know."""
        return msg_id in self._builders

    def build(self, msg_id: int) -> MavMessage | None:
        """Message ``msg_id`` now (None: no data yet)."""
        return self._builders[msg_id]()

    def message_interval(self, msg_id: int) -> MavMessage:
        """MESSAGE_INTERVAL of a stream: µs, -1 disabled, 0 not streamed."""
        interval = self._intervals_s.get(msg_id)
        interval_us = 0 if msg_id not in self._intervals_s else (
            -1 if interval is None else round(interval * 1e6)
        )
        return self._mav.message_interval_encode(msg_id, interval_us)

    @property
    def home_amsl_m(self) -> float:
        """Altitude AMSL of home (the first position before the first arming), m."""
        home = self._home_world_m()
        return self.config.origin_alt_m + (home[2] if home is not None else 0.0)


    @property
    def _time_boot_ms(self) -> int:
        return int(self._t_sim_s * 1000.0) & 0xFFFFFFFF

    # ------------------------------------------------------------------ streams
    def _stream(self, t_wall_s: float, out: Frames) -> None:
        if self._signing_key is not None:  # the key in force (configured or SETUP_SIGNING)
            self._bump_signing_timestamp(t_wall_s)
        next_wall = next_sim = math.inf
        have_state = self._state is not None
        for msg_id, interval in self._intervals_s.items():
            if interval is None:
                continue
            on_sim = msg_id in tm.SIM_CLOCK_STREAMS
            if on_sim and not have_state:
                continue
            now = self._t_sim_s if on_sim else t_wall_s
            due = self._next_due_s[msg_id]
            if now >= due:
                self.emit(self._builders[msg_id](), out)
                # Keep the cadence but never burst to catch up after a pause.
                due = due + interval if now - due < interval else now + interval
                self._next_due_s[msg_id] = due
            if on_sim:
                next_sim = min(next_sim, due)
            else:
                next_wall = min(next_wall, due)
        self._next_any_due_s = next_wall
        self._next_any_due_sim_s = next_sim

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: µs > 0, 0 = default, -1 = off; False if refused."""
        if msg_id not in self._intervals_s:
            return False
        if interval_us == -1:
            self._intervals_s[msg_id] = None
        elif interval_us == 0:
            self._intervals_s[msg_id] = self.config.stream_intervals_s.get(
                msg_id, tm.DEFAULT_STREAM_INTERVALS_S[msg_id]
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
    def _heartbeat(self) -> MavMessage:
        ap = self.autopilot
        base_mode, custom_mode, status = heartbeat_fields(ap.mode, ap.armed, ap.crashed,
                                                          booting=self._state is None)
        return self._mav.heartbeat_encode(
            MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base_mode, custom_mode, status
        )

    def _sys_status(self) -> MavMessage:
        ap = self.autopilot
        s = self._state
        health = tm.sensor_health(
            prearm_ok=ap.armed or ap.prearm_failure(self._t_sim_s) is None,
            in_geofence=s is None or ap.config.geofence.contains(s.pos_world_m),
        )
        st = self.stats
        return self._mav.sys_status_encode(
            tm.SENSORS_PRESENT, tm.SENSORS_PRESENT, health, 0,
            tm.UINT16_MAX, -1, -1,
            tm.drop_rate_comm(st.dropped, st.received), tm.u16(st.dropped),
            tm.u16(st.undecodable), tm.u16(st.unknown), tm.u16(st.bad_signature),
            tm.u16(st.invalid),
        )

    def _extended_sys_state(self) -> MavMessage:
        return self._mav.extended_sys_state_encode(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(self.autopilot.landed_state)
        )

    def _attitude(self) -> MavMessage | None:
        s = self._state
        if s is None:
            return None
        return self._mav.attitude_encode(self._time_boot_ms, *tm.attitude_fields(s))

    def _attitude_quaternion(self) -> MavMessage | None:
        s = self._state
        if s is None:
            return None
        return self._mav.attitude_quaternion_encode(
            self._time_boot_ms, *tm.attitude_quaternion_fields(s)
        )

    def _local_position_ned(self) -> MavMessage | None:
        s = self._state
        if s is None:
            return None
        return self._mav.local_position_ned_encode(
            self._time_boot_ms, *tm.local_position_ned_fields(s)
        )

    def _home_world_m(self) -> tuple[float, float, float] | None:
        home = self.autopilot.home_world_m
        return home if home is not None else self._first_pos_world_m

    def _global_position_int(self) -> MavMessage | None:
        s = self._state
        if s is None:
            return None
        home = self._home_world_m() or s.pos_world_m
        return self._mav.global_position_int_encode(
            self._time_boot_ms, *tm.global_position_int_fields(s, home, self._origin)
        )

    def _gps_raw_int(self) -> MavMessage | None:
        s = self._state
        if s is None:
            return None
        return self._mav.gps_raw_int_encode(
            round(self._t_sim_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX,
            *tm.gps_raw_int_fields(s, self._origin),
        )

    def _vfr_hud(self) -> MavMessage | None:
        s = self._state
        if s is None:
            return None
        rpm = self._tick.motor_rpm if self._tick is not None else None
        return self._mav.vfr_hud_encode(*tm.vfr_hud_fields(
            s, rpm, self.autopilot.params.max_rpm, self.config.origin_alt_m
        ))

    def _position_target(self) -> MavMessage | None:
        tick = self._tick
        if tick is None or tick.reference is None:
            return None
        return self._mav.position_target_local_ned_encode(
            self._time_boot_ms, MAV_FRAME_LOCAL_NED, *tm.position_target_fields(tick.reference)
        )

    def _home_position(self) -> MavMessage | None:
        home = self._home_world_m()
        if home is None:
            return None
        lat, lon, alt_mm = geodetic(home, self._origin)
        n, e, d = tm.ned(home)
        return self._mav.home_position_encode(
            lat, lon, alt_mm, n, e, d, [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, round(self._t_sim_s * 1e6),
        )

    def _gps_global_origin(self) -> MavMessage:
        """GPS_GLOBAL_ORIGIN (on request only): the fixed origin of world ENU, the one every
        lat/lon of telemetry and missions is converted about (a ground station encodes its
        mission items with it)."""
        lat, lon, alt_mm = self._origin.to_e7()
        return self._mav.gps_global_origin_encode(lat, lon, alt_mm, round(self._t_sim_s * 1e6))

    def _autopilot_version(self) -> MavMessage:
        return self._mav.autopilot_version_encode(
            tm.CAPABILITIES, tm.FLIGHT_SW_VERSION, 0, 0, 0,
            b"\x00" * 8, b"\x00" * 8, b"\x00" * 8, 0, 0, self.config.system_id, [0] * 18,
        )
