"""The onboard MAVLink 2 endpoint (system 1, component 1), pure: frames and times in, frames out.

The onboard node feeds it

- every raw frame from ``mavlink/up`` (:meth:`MavlinkEndpoint.on_frame`),
- every autopilot tick (:meth:`MavlinkEndpoint.on_tick`, after the motor command is out),
- a periodic :meth:`MavlinkEndpoint.poll` while no vehicle state arrives,

and publishes the frames each call returns on ``mavlink/down``, one frame per sample. Nothing
here reads a clock or touches Zenoh: ``t_wall_s`` (Unix time, s) paces the telemetry streams and
the signing timestamp; the sim time of the last vehicle state stamps every ``time_boot_ms`` /
``time_usec`` and is the time the autopilot sees commands and setpoints at.

What it implements (``reference/mavlink.md`` §0, PX4 profile of :mod:`protocol.px4`), each job
in its own module of :mod:`onboard.mavlink`:

- **Telemetry** (:mod:`~onboard.mavlink.telemetry`), paced on the wall clock (GCS/SDK timeouts
  are wall-clock; ``mavlink.md`` §4.5) at PX4's "onboard" (API) profile rates by default; the
  ground-station gateway thins them for the GCS link. HEARTBEAT 1 Hz (also while the sim is
  stalled; ``system_status`` EMERGENCY after a crash, the typed crash signal), SYS_STATUS and
  EXTENDED_SYS_STATE 5 Hz, ATTITUDE and ATTITUDE_QUATERNION 50 Hz, LOCAL_POSITION_NED 30 Hz,
  GLOBAL_POSITION_INT 50 Hz (flat-earth from a fixed, configurable geodetic origin), GPS_RAW_INT
  5 Hz, VFR_HUD 4 Hz, POSITION_TARGET_LOCAL_NED 10 Hz, HOME_POSITION 0.5 Hz. Rates change with
  ``SET_MESSAGE_INTERVAL``; any stream is sent once on ``REQUEST_MESSAGE``, and so is
  GPS_GLOBAL_ORIGIN (the geodetic origin, :mod:`protocol.geodetic`; on request only).
- **Commands** (:mod:`~onboard.mavlink.commands`, COMMAND_LONG and COMMAND_INT) each answered
  by COMMAND_ACK; anything outside the dispatch table UNSUPPORTED. The legacy SET_MODE message
  is answered with a COMMAND_ACK for DO_SET_MODE.
- **Offboard** (:mod:`~onboard.mavlink.setpoints`): SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED
  or BODY_NED with the masks PX4 multicopters accept (position; velocity; position + velocity;
  position + velocity + acceleration; with yaw or yaw rate;
  :data:`protocol.px4.SETPOINT_TYPE_MASKS`), evaluated by the autopilot at its tick
  (:mod:`onboard.offboard`); POSITION_TARGET_LOCAL_NED echoes the reference flown. Other
  masks and frames are rejected with a STATUSTEXT (rate-limited) and counted.
- **Parameters** (:mod:`~onboard.mavlink.params`, PARAM_REQUEST_LIST / _READ / _SET →
  PARAM_VALUE, all REAL32). A refused value is answered with the unchanged PARAM_VALUE and a
  STATUSTEXT.
- TIMESYNC (answers requests, ``tc1`` = sim time in ns), AUTOPILOT_VERSION (capabilities: MAVLINK2,
  PARAM_FLOAT, COMMAND_INT, SET_POSITION_TARGET_LOCAL_NED, MISSION_INT — exactly what is
  implemented), a NAK to every MAVLink-FTP request (:mod:`~onboard.mavlink.services`).
- **Missions** (:mod:`~onboard.mavlink.mission`, PX4 semantics): upload with re-requests and
  timeouts, download, clear, set current, MISSION_CURRENT (1 Hz and on change),
  MISSION_ITEM_REACHED; the autopilot flies them in AUTO.MISSION (:mod:`onboard.mission`).
- **STATUSTEXT** for every autopilot event.
- **Signing** (optional): with a key, outgoing frames are signed and incoming frames that are
  unsigned or wrongly signed are dropped and counted (except message ids on an explicit
  allow-list), so no command passes without the key while telemetry still flows. The
  signature is checked in constant time (:func:`~onboard.mavlink.signing.signature_ok`).
  The key comes from the configuration (``--signing-key-file``) or from a ``SETUP_SIGNING``
  (an all-zero key turns signing off), which is taken only from the gateway's loopback link
  (``on_frame(..., local_link=True)``, fed from :attr:`protocol.keys.Keys.mavlink_local`)
  and, while signing is on, only signed with the current key; from anywhere else it is
  refused, counted (``setup_signing_refused``) and answered with a STATUSTEXT. A key set so
  is handed to the :class:`~onboard.mavlink.config.Persistence` (the state directory), as
  is every parameter a PARAM_SET changed, so a restarted autopilot keeps both.
- **Bad input**: an undecodable frame, a bad CRC, an unknown message id, a bad signature or a
  non-finite value where a number is required is counted (SYS_STATUS ``errors_comm``,
  ``drop_rate_comm`` and ``errors_count1..4``, see :class:`EndpointStats`), logged (rate-limited)
  and dropped; nothing raises.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable

from pymavlink.dialects.v20 import common as mavlink

from onboard.autopilot import Autopilot, SetMode, Tick
from onboard.failsafe import Severity
from onboard.mavlink import services
from onboard.mavlink.commands import CommandArgs, MavMessage, execute
from onboard.mavlink.config import EndpointConfig, EndpointStats, Frames, Persistence
from onboard.mavlink.mission import MissionProtocolConfig, MissionServer
from onboard.mavlink.modes import decode_px4_custom_mode
from onboard.mavlink.params import ParamTable
from onboard.mavlink.setpoints import InvalidFieldError, setpoint_to_world, unsupported_reason
from onboard.mavlink.signing import is_signed, signature_ok, signing_timestamp
from onboard.mavlink.streams import StreamsMixin
from protocol.messages import VehicleState
from protocol.px4 import (
    MAV_TYPE_GCS,
    MavCmd,
    MavResult,
    frame_msg_id,
)
from protocol.state_dir import untag_local_frame

logger = logging.getLogger(__name__)

Handler = Callable[[MavMessage, float, Frames], None]


class MavlinkEndpoint(StreamsMixin, services.ServicesMixin):
    """MAVLink 2 endpoint of the autopilot (pure: no clock, no I/O).

    Args:
        autopilot: The autopilot state machine this endpoint drives.
        config: Endpoint settings.
        pid_controllers: Controllers whose ``gains`` (a ``PidGains``) are the ``CP_*``
            parameters; a PARAM_SET applies to all of them (the primary and/or fallback).
        t_wall_s: Wall time at construction, Unix s (starts the signing timestamp).
        mission_config: Re-request timing of mission uploads.
        persistence: Where accepted PARAM_SETs and SETUP_SIGNINGs are kept across restarts
            (None: nowhere).
    """

    def __init__(
        self,
        autopilot: Autopilot,
        config: EndpointConfig | None = None,
        *,
        pid_controllers: Iterable[object] = (),
        t_wall_s: float = 0.0,
        mission_config: MissionProtocolConfig | None = None,
        persistence: Persistence | None = None,
    ) -> None:
        self.autopilot = autopilot
        self.config = config if config is not None else EndpointConfig()
        c = self.config
        self.persistence = persistence
        self.local_link_secret: bytes | None = None
        """The host's local-link secret (:mod:`protocol.state_dir`); None: no local link."""
        self._mav = mavlink.MAVLink(None, srcSystem=c.system_id, srcComponent=c.component_id)
        self._mav.robust_parsing = True
        self._signing_key: bytes | None = None
        if c.signing_key is not None:
            self._set_signing_key(c.signing_key, signing_timestamp(t_wall_s))
        self.params = ParamTable(autopilot, list(pid_controllers))
        self.stats = EndpointStats()
        self._state: VehicleState | None = None
        self._tick: Tick | None = None
        self._t_sim_s = 0.0
        self._first_pos_world_m: tuple[float, float, float] | None = None
        self._last_mode_armed: tuple[object, bool] | None = None
        self._last_own_text_s = -math.inf
        self._last_drop_log_s = -math.inf
        self._init_streams()
        self.missions = MissionServer(mission_config)
        self._last_mission_current: tuple[int, int, int] | None = None
        self._gcs_heard: set[tuple[int, int]] = set()  # (system, component) of GCSs heard
        self._handlers: dict[int, Handler] = {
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
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._on_mission_item,
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM: self._on_mission_item,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._on_mission_request,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST: self._on_mission_request,
            mavlink.MAVLINK_MSG_ID_MISSION_ACK: self._on_mission_ack,
            mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
            mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT: self._on_mission_set_current,
        }

    # ------------------------------------------------------------------ read-outs
    @property
    def t_sim_s(self) -> float:
        """Sim time of the last vehicle state seen, s (0 before the first)."""
        return self._t_sim_s

    def param_values(self) -> dict[str, float]:
        """Every parameter the endpoint exposes, id → current value (in PARAM_VALUE order)."""
        return self.params.values()

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter as a PARAM_SET would (start-up configuration, tests).

        Raises:
            KeyError: Unknown parameter.
            ValueError: Value refused (non-finite, out of range).
        """
        if name not in self.params.specs:
            raise KeyError(f"unknown parameter {name!r}")
        self.params.set(name, float(value))

    @property
    def signing_key(self) -> bytes | None:
        """The signing key in force (None: signing off)."""
        return self._signing_key

    def set_signing_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Turn signing on with ``key`` (32 bytes) or off (None), as a SETUP_SIGNING would,
        without persisting it (start-up configuration: the key file or the state directory).

        Raises:
            ValueError: ``key`` is not 32 bytes.
        """
        if key is not None and len(key) != 32:
            raise ValueError(f"a signing key has 32 bytes, got {len(key)}")
        self._set_signing_key(key, initial_timestamp)

    def _set_signing_key(self, key: bytes | None, initial_timestamp: int) -> None:
        signing = self._mav.signing
        signing.stream_timestamps = {}
        if key is None:
            self._signing_key = None
            signing.secret_key = None
            signing.sign_outgoing = False
            signing.allow_unsigned_callback = None
            return
        self._signing_key = bytes(key)
        signing.secret_key = self._signing_key
        signing.sign_outgoing = True
        signing.link_id = 0
        allowed = self.config.unsigned_allowed_ids
        signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
        signing.timestamp = max(signing.timestamp, int(initial_timestamp))

    def stream_interval_s(self, msg_id: int) -> float | None:
        """The current wall-clock interval of a stream, s (None: disabled or not streamable)."""
        return self._intervals_s.get(msg_id)

    # ------------------------------------------------------------------ inputs
    def on_tick(self, state: VehicleState, tick: Tick, t_wall_s: float) -> Frames:
        """Take note of one autopilot tick; STATUSTEXT its events and send due telemetry.

        Cheap when nothing is due (the lockstep hot path): a few attribute stores and one
        comparison.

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
                and (tick.mode, tick.armed) == self._last_mode_armed \
                and not tick.reached and t_wall_s < self.missions.deadline_s:
            return []
        out: Frames = []
        for event in tick.events:
            self.emit(self._statustext(int(event.severity), event.text), out)
        for seq in tick.reached:
            self.emit(self._mav.mission_item_reached_encode(seq), out)
        self._mission_poll(t_wall_s, out)
        if self._last_mode_armed is None:
            self._last_mode_armed = (tick.mode, tick.armed)
        elif (tick.mode, tick.armed) != self._last_mode_armed:
            # A mode or arming change is announced at once with an extra HEARTBEAT (the 1 Hz
            # wall-clock one would report it up to ~30 s of sim time late at --speed max),
            # after the position of the same tick: a GCS then knows when (in sim time) and
            # where it happened before it hears of it (after a simulator restart, that the
            # clock went back before that the vehicle disarmed).
            self._last_mode_armed = (tick.mode, tick.armed)
            position = self._local_position_ned()
            if position is not None:
                self.emit(position, out)
            self.emit(self._heartbeat(), out)
        if t_wall_s >= self._next_any_due_s or state.t_sim_s >= self._next_any_due_sim_s:
            self._stream(t_wall_s, out)
        return out

    def poll(self, t_wall_s: float) -> Frames:
        """Send due telemetry when no vehicle state is arriving (HEARTBEAT keeps flowing)."""
        out: Frames = []
        if t_wall_s >= self._next_any_due_s:
            self._stream(t_wall_s, out)
        self._mission_poll(t_wall_s, out)
        return out

    def on_frame(self, frame: bytes, t_wall_s: float, *, local_link: bool = False) -> Frames:
        """Handle one raw MAVLink frame from ``mavlink/up`` (never raises on bad input).

        Args:
            frame: One raw frame.
            t_wall_s: Wall time of arrival, Unix s.
            local_link: The frame came over the gateway's loopback link (``mavlink/local``,
                its tag checked by the caller): the only source a SETUP_SIGNING is taken from.

        Returns:
            Frames to send in answer (ACKs, PARAM_VALUEs, ...).
        """
        self.stats.received += 1
        out: Frames = []
        msg = self._decode(frame, t_wall_s)
        if msg is None:
            return out
        msg_id = msg.get_msgId()
        handler = self._handlers.get(msg_id)
        try:
            if msg_id == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING:
                self._on_setup_signing(msg, t_wall_s, out, local_link)
            elif handler is not None:
                handler(msg, t_wall_s, out)
            self.stats.handled += 1
        except InvalidFieldError as exc:
            self._drop("invalid", f"{msg.get_type()}: {exc}", t_wall_s)
        except Exception:  # a bug must not take the vehicle down: log it, drop the frame
            logger.exception("error handling %s; frame dropped", msg.get_type())
            self._drop("invalid", f"{msg.get_type()}: handler error", t_wall_s)
        return out

    def on_local_frame(self, payload: bytes, t_wall_s: float) -> Frames:
        """Handle a tagged frame from ``mavlink/local`` (the gateway's loopback link).

        The tag (HMAC-SHA256 with :attr:`local_link_secret`) is checked in constant time; a
        payload with a wrong tag, or any while there is no secret, is refused and counted
        (``local_link_refused``), never handled.
        """
        secret = self.local_link_secret
        frame = untag_local_frame(secret, payload) if secret is not None else None
        if frame is None:
            self.stats.received += 1
            self.stats.local_link_refused += 1
            if t_wall_s - self._last_drop_log_s >= 5.0:
                self._last_drop_log_s = t_wall_s
                logger.warning("refused a frame on the local link (%s); %d so far",
                               "no local-link secret" if secret is None else "wrong tag",
                               self.stats.local_link_refused)
            return []
        return self.on_frame(frame, t_wall_s, local_link=True)

    # ------------------------------------------------------------------ decoding
    def _decode(self, frame: bytes, t_wall_s: float) -> MavMessage | None:
        if len(frame) < 8 or frame[0] not in (
            mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1
        ):
            self._drop("undecodable", "not a MAVLink frame", t_wall_s)
            return None
        if frame[0] == mavlink.PROTOCOL_MARKER_V2 and frame[2] & ~mavlink.MAVLINK_IFLAG_SIGNED:
            self._drop("undecodable", f"incompat flags 0x{frame[2]:02x}", t_wall_s)
            return None
        key = self._signing_key
        if key is not None:
            self._bump_signing_timestamp(t_wall_s)
            # Check the signature before pymavlink does: it records a stream's timestamp
            # even for a wrong signature, which would let a wrong-key sender lock a stream out.
            # (pymavlink then compares the signature again, with `!=`, but only for frames
            # that already passed this constant-time check.)
            if is_signed(frame) and not signature_ok(key, frame) \
                    and frame_msg_id(frame) not in self.config.unsigned_allowed_ids:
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

    # ------------------------------------------------------------------ output (CommandHost)
    def emit(self, msg: MavMessage | None, out: Frames) -> None:
        """Encode ``msg`` (if any) onto ``out``."""
        if msg is None:
            return
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        out.append(buf)
        self.stats.sent += 1

    def own_text(self, severity: Severity, text: str, t_wall_s: float, out: Frames) -> None:
        """A STATUSTEXT of the endpoint's own (rejections), rate-limited."""
        if t_wall_s - self._last_own_text_s < self.config.statustext_min_interval_s:
            return
        self._last_own_text_s = t_wall_s
        self.emit(self._statustext(int(severity), text), out)

    def _bump_signing_timestamp(self, t_wall_s: float) -> None:
        self._mav.signing.timestamp = max(self._mav.signing.timestamp,
                                          signing_timestamp(t_wall_s))

    def _statustext(self, severity: int, text: str) -> MavMessage:
        return self._mav.statustext_encode(severity, text[:50].encode("ascii", "replace"))

    def _ack(self, command: int, result: int, msg: MavMessage, out: Frames) -> None:
        self.emit(
            self._mav.command_ack_encode(
                command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
            out,
        )

    # ------------------------------------------------------------------ handlers
    def _on_heartbeat(self, m: mavlink.MAVLink_heartbeat_message, _t: float, out: Frames) -> None:
        if m.type == MAV_TYPE_GCS:
            self.autopilot.on_gcs_heartbeat(self._t_sim_s)
            gcs = (m.get_srcSystem(), m.get_srcComponent())
            if gcs not in self._gcs_heard:
                # A GCS heard for the first time gets a HEARTBEAT at once: it need not wait
                # for the 1 Hz one (up to 1 s of wall time) to know the vehicle is there.
                self._gcs_heard.add(gcs)
                self.emit(self._heartbeat(), out)

    def _on_setup_signing(
        self, m: mavlink.MAVLink_setup_signing_message, t_wall_s: float, out: Frames,
        local_link: bool,
    ) -> None:
        """SETUP_SIGNING: a new key (all zeros: signing off), from the local link only."""
        if not local_link:
            self.stats.setup_signing_refused += 1
            logger.warning("SETUP_SIGNING from %d/%d refused: it did not come over the "
                           "gateway's loopback link", m.get_srcSystem(), m.get_srcComponent())
            self.own_text(Severity.WARNING, "SETUP_SIGNING refused: not local", t_wall_s, out)
            return
        if not self._for_us(m.target_system, m.target_component):
            return
        key = bytes(m.secret_key)
        new_key = None if not any(key) else key
        stamp = int(m.initial_timestamp)
        self._set_signing_key(new_key, stamp)
        logger.warning("SETUP_SIGNING from %d/%d: signing %s", m.get_srcSystem(),
                       m.get_srcComponent(), "on (new key)" if new_key else "off")
        if self.persistence is not None:
            try:
                self.persistence.save_signing(new_key, stamp)
            except OSError as exc:
                self.stats.persist_errors += 1
                logger.error("the signing key could not be saved (%s): a restarted autopilot "
                             "will not have it", exc)
        self.emit(self._statustext(int(Severity.NOTICE),
                                   "signing on" if new_key else "signing off"), out)

    def _on_setpoint(
        self, m: mavlink.MAVLink_set_position_target_local_ned_message, t_wall_s: float,
        out: Frames,
    ) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        reason = unsupported_reason(m.coordinate_frame, m.type_mask)
        if reason is not None:
            self.stats.rejected_setpoints += 1
            self.own_text(Severity.WARNING, reason, t_wall_s, out)
            return
        sp = setpoint_to_world(m, self._state)
        if sp is None:
            self.stats.rejected_setpoints += 1
            self.own_text(Severity.WARNING, "BODY_NED setpoint: no state", t_wall_s, out)
            return
        if not self.autopilot.on_offboard_setpoint(sp, self._t_sim_s).accepted:
            self.stats.rejected_setpoints += 1

    def _on_set_mode(self, m: mavlink.MAVLink_set_mode_message, _t: float, out: Frames) -> None:
        if not self._for_us(m.target_system):
            return
        mode = None
        if m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = decode_px4_custom_mode(m.custom_mode)
        result = (
            MavResult.DENIED
            if mode is None
            else self.autopilot.handle_command(SetMode(mode), self._t_sim_s).result
        )
        if result == MavResult.ACCEPTED:
            logger.info("SET_MODE %s from %d/%d accepted", mode, m.get_srcSystem(),
                        m.get_srcComponent())
        self._ack(MavCmd.DO_SET_MODE, result, m, out)

    def _on_command_long(
        self, m: mavlink.MAVLink_command_long_message, t_wall_s: float, out: Frames
    ) -> None:
        if self._for_us(m.target_system, m.target_component):
            p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            self._command(m, m.command, CommandArgs(p, None, t_wall_s), out)

    def _on_command_int(
        self, m: mavlink.MAVLink_command_int_message, t_wall_s: float, out: Frames
    ) -> None:
        if self._for_us(m.target_system, m.target_component):
            p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
            self._command(m, m.command, CommandArgs(p, m.frame, t_wall_s), out)

    def _command(self, msg: MavMessage, command: int, args: CommandArgs, out: Frames) -> None:
        extra: Frames = []
        result = execute(self, command, args, extra)
        if result == MavResult.ACCEPTED:
            logger.info("command %d from %d/%d accepted (params %s)", command,
                        msg.get_srcSystem(), msg.get_srcComponent(),
                        ", ".join(f"{p:g}" for p in args.p))
        self._ack(command, result, msg, out)
        out.extend(extra)
