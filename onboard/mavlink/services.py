"""The endpoint's request/response services: parameters, TIMESYNC, FTP NAK, missions.

A mixin of :class:`~onboard.mavlink.endpoint.MavlinkEndpoint`; each handler takes the decoded
pymavlink message (typed by its class), the wall time and the list of frames to send.

- PARAM_REQUEST_LIST / _READ / _SET → PARAM_VALUE from the one table of
  :mod:`onboard.mavlink.params`; a refused value (wrong ``param_type``, out of range,
  inconsistent, non-finite) is not applied and gets the unchanged PARAM_VALUE and a
  STATUSTEXT naming the reason, and is counted (``rejected_params``; a non-finite one also
  as ``invalid``); an unknown id gets a STATUSTEXT only (the protocol has no PARAM_VALUE for
  it).
- TIMESYNC requests are answered with ``tc1`` = sim time in ns.
- Every MAVLink-FTP request gets a NAK (file not found / unknown command).
- The mission protocol (upload, download, clear, set current, re-requests): the pure
  :class:`~onboard.mavlink.mission.MissionServer`, whose replies are encoded here; an
  accepted mission is converted to world steps (:func:`~onboard.mavlink.mission.step_of`)
  and loaded into the autopilot; MISSION_CURRENT is sent on every change.
"""

from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import common as mavlink

from onboard.autopilot import Autopilot, Mode, SetMissionCurrent
from onboard.failsafe import Severity
from onboard.mavlink import mission
from onboard.mavlink.commands import MavMessage
from onboard.mavlink.config import EndpointConfig, EndpointStats, Frames, Persistence
from onboard.mavlink.params import ParamTable
from onboard.mavlink.setpoints import InvalidFieldError
from protocol.geodetic import GeodeticOrigin
from protocol.px4 import param_id_str

logger = logging.getLogger(__name__)

_FTP_NAK = 129
_FTP_ERR_UNKNOWN_COMMAND = 7
_FTP_ERR_FILE_NOT_FOUND = 10
_FTP_OPEN_LIKE = (3, 4, 5, 6, 10, 11, 12, 13, 14, 15)  # list, open, read, create, ...
_FTP_PAYLOAD_LEN = 251


def ftp_nak_payload(request_payload: bytes) -> list[int]:
    """The FTP payload NAKing a request: file not found for open-like ops, else unknown."""
    payload = bytes(request_payload).ljust(12, b"\x00")
    seq = int.from_bytes(payload[0:2], "little")
    opcode = payload[3]
    reply = bytearray(_FTP_PAYLOAD_LEN)
    reply[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
    reply[2] = payload[2]  # session
    reply[3] = _FTP_NAK
    reply[4] = 1  # size
    reply[5] = opcode  # req_opcode
    reply[12] = _FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_OPEN_LIKE else _FTP_ERR_UNKNOWN_COMMAND
    return list(reply)


class ServicesMixin:
    """Parameter, TIMESYNC, FTP and mission handlers of the endpoint."""

    autopilot: Autopilot
    config: EndpointConfig
    stats: EndpointStats
    params: ParamTable
    missions: mission.MissionServer
    persistence: Persistence | None
    _mav: MavMessage
    _t_sim_s: float
    _origin: GeodeticOrigin
    _last_mission_current: tuple[int, int, int] | None

    def emit(self, msg: MavMessage | None, out: Frames) -> None:  # pragma: no cover
        """Encode ``msg`` onto ``out`` (implemented by the endpoint)."""
        raise NotImplementedError

    def own_text(
        self, severity: Severity, text: str, t_wall_s: float, out: Frames
    ) -> None:  # pragma: no cover
        """A rate-limited STATUSTEXT (implemented by the endpoint)."""
        raise NotImplementedError

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        c = self.config
        ok = target_system in (0, c.system_id) and (
            target_component is None or target_component in (0, c.component_id)
        )
        if not ok:
            self.stats.not_for_us += 1
        return ok

    # ---------------------------------------------------------------- parameters
    def _param_value_msg(self, name: str) -> MavMessage:
        spec = self.params.specs[name]
        return self._mav.param_value_encode(
            name.encode("ascii"), spec.read(self.params), spec.param_type,
            len(self.params.names), self.params.index(name),
        )

    def _on_param_request_list(
        self, m: mavlink.MAVLink_param_request_list_message, _t: float, out: Frames
    ) -> None:
        if self._for_us(m.target_system, m.target_component):
            for name in self.params.names:
                self.emit(self._param_value_msg(name), out)

    def _on_param_request_read(
        self, m: mavlink.MAVLink_param_request_read_message, _t: float, out: Frames
    ) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        index = int(m.param_index)
        names = self.params.names
        if index >= len(names):
            return
        name = names[index] if index >= 0 else param_id_str(m.param_id)
        if name not in self.params.specs:
            logger.debug("PARAM_REQUEST_READ of unknown %r", name)
            return
        self.emit(self._param_value_msg(name), out)

    def _on_param_set(
        self, m: mavlink.MAVLink_param_set_message, t_wall_s: float, out: Frames
    ) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        name = param_id_str(m.param_id)
        if name not in self.params.specs:
            self.stats.rejected_params += 1
            logger.warning("PARAM_SET of unknown parameter %r refused", name)
            self.own_text(Severity.WARNING, f"unknown param {name}", t_wall_s, out)
            return
        value = float(m.param_value)
        try:
            self.params.check_type(name, int(m.param_type))
            self.params.set(name, value)
        except (ValueError, KeyError) as exc:
            # Refused: the value is kept, and reported (PARAM_VALUE with it, a STATUSTEXT).
            self.stats.rejected_params += 1
            logger.warning("PARAM_SET %s = %s (type %d) from %d/%d refused: %s; kept %s",
                           name, value, m.param_type, m.get_srcSystem(),
                           m.get_srcComponent(), exc, self.params.get(name))
            self.own_text(Severity.WARNING, f"{name} refused: {exc}", t_wall_s, out)
            self.emit(self._param_value_msg(name), out)
            if not math.isfinite(value):
                raise InvalidFieldError(f"{name} = {value}") from None  # counted as invalid
            return
        else:
            logger.info("param %s set to %s by %d/%d", name, value, m.get_srcSystem(),
                        m.get_srcComponent())
            self._persist_param(name)
        self.emit(self._param_value_msg(name), out)

    def _persist_param(self, name: str) -> None:
        if self.persistence is None:
            return
        try:
            self.persistence.save_param(name, self.params.get(name))
        except OSError as exc:
            self.stats.persist_errors += 1
            logger.error("parameter %s could not be saved (%s): a restarted autopilot will "
                         "not have it", name, exc)

    # ---------------------------------------------------------------- TIMESYNC, FTP
    def _on_timesync(self, m: mavlink.MAVLink_timesync_message, _t: float, out: Frames) -> None:
        if m.tc1 != 0:
            return  # a reply to someone else's request
        self.emit(self._mav.timesync_encode(round(self._t_sim_s * 1e9), m.ts1), out)

    def _on_ftp(
        self, m: mavlink.MAVLink_file_transfer_protocol_message, _t: float, out: Frames
    ) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.emit(self._mav.file_transfer_protocol_encode(
                0, m.get_srcSystem(), m.get_srcComponent(), ftp_nak_payload(bytes(m.payload))
            ), out)

    # ---------------------------------------------------------------- missions
    def _mission_replies(self, replies: list[mission.Reply], out: Frames) -> None:
        """Encode the mission server's replies; hand a committed mission to the autopilot."""
        for r in replies:
            match r:
                case mission.SendRequest(peer=(sys_id, comp_id), seq=seq, mission_type=kind):
                    self.emit(self._mav.mission_request_int_encode(sys_id, comp_id, seq, kind),
                              out)
                case mission.SendAck(peer=(sys_id, comp_id), result=result, mission_type=kind):
                    self.emit(self._mav.mission_ack_encode(sys_id, comp_id, int(result), kind),
                              out)
                case mission.SendCount(peer=(sys_id, comp_id), count=count, mission_type=kind):
                    self.emit(self._mav.mission_count_encode(sys_id, comp_id, count, kind), out)
                case mission.SendItem(peer=(sys_id, comp_id), item=it):
                    self.emit(self._mav.mission_item_int_encode(
                        sys_id, comp_id, it.seq, it.frame, it.command, it.current,
                        it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x, it.y,
                        it.z, it.mission_type), out)
                case mission.Committed(items=items):
                    steps = tuple(mission.step_of(it, self._origin) for it in items)
                    self.autopilot.load_mission(steps, self._t_sim_s)

    def _mission_poll(self, t_wall_s: float, out: Frames) -> None:
        """Re-requests due, and MISSION_CURRENT when the current item or state changed."""
        if t_wall_s >= self.missions.deadline_s:
            self._mission_replies(self.missions.poll(t_wall_s), out)
        ap = self.autopilot
        key = (ap.mission_current_seq, len(ap.mission), ap.mission_state)
        if key != self._last_mission_current:
            self._last_mission_current = key
            self.emit(self._mission_current(), out)

    def _mission_current(self) -> MavMessage:
        ap = self.autopilot
        in_mission = 1 if ap.mode == Mode.MISSION else 2
        return self._mav.mission_current_encode(
            ap.mission_current_seq, len(ap.mission), int(ap.mission_state), in_mission)

    @staticmethod
    def _peer(m: MavMessage) -> mission.Peer:
        return (m.get_srcSystem(), m.get_srcComponent())

    def _on_mission_count(
        self, m: mavlink.MAVLink_mission_count_message, t_wall_s: float, out: Frames
    ) -> None:
        if self._for_us(m.target_system, m.target_component):
            self._mission_replies(self.missions.on_count(
                self._peer(m), int(m.count), int(m.mission_type), t_wall_s,
                busy=self.autopilot.mission_busy()), out)

    def _on_mission_item(self, m: MavMessage, t_wall_s: float, out: Frames) -> None:
        """MISSION_ITEM_INT and the legacy float MISSION_ITEM."""
        if self._for_us(m.target_system, m.target_component):
            self._mission_replies(self.missions.on_item(
                self._peer(m), mission.item_of(m), t_wall_s,
                busy=self.autopilot.mission_busy()), out)

    def _on_mission_request_list(
        self, m: mavlink.MAVLink_mission_request_list_message, _t: float, out: Frames
    ) -> None:
        if self._for_us(m.target_system, m.target_component):
            self._mission_replies(
                self.missions.on_request_list(self._peer(m), int(m.mission_type)), out)

    def _on_mission_request(self, m: MavMessage, _t: float, out: Frames) -> None:
        """MISSION_REQUEST_INT and the legacy MISSION_REQUEST (both answered with _INT)."""
        if self._for_us(m.target_system, m.target_component):
            self._mission_replies(self.missions.on_request(
                self._peer(m), int(m.seq), int(m.mission_type),
                self.autopilot.mission_current_seq), out)

    def _on_mission_ack(self, m: mavlink.MAVLink_mission_ack_message, _t: float,
                        _out: Frames) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.missions.on_ack(self._peer(m), int(m.type))

    def _on_mission_clear_all(
        self, m: mavlink.MAVLink_mission_clear_all_message, _t: float, out: Frames
    ) -> None:
        if self._for_us(m.target_system, m.target_component):
            self._mission_replies(self.missions.on_clear(
                self._peer(m), int(m.mission_type), busy=self.autopilot.mission_busy()), out)

    def _on_mission_set_current(
        self, m: mavlink.MAVLink_mission_set_current_message, t_wall_s: float, out: Frames
    ) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        ack = self.autopilot.handle_command(SetMissionCurrent(int(m.seq)), self._t_sim_s)
        if ack.accepted:
            self._last_mission_current = None
            self._mission_poll(t_wall_s, out)  # MISSION_CURRENT at once
        else:
            self.own_text(Severity.WARNING, f"set current item {m.seq}: {ack.reason}",
                          t_wall_s, out)
