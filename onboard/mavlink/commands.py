"""COMMAND_LONG / COMMAND_INT of the onboard endpoint: a dispatch table ``{MAV_CMD: handler}``.

Every handler takes the endpoint (as a :class:`CommandHost`), the command's arguments and
the list of frames to send after the COMMAND_ACK, and returns the ``MAV_RESULT`` of the ack.
A command id outside :data:`COMMAND_HANDLERS` is answered UNSUPPORTED (:func:`execute`).

============================== ====================================================
``MavCmd``                     handler
============================== ====================================================
COMPONENT_ARM_DISARM           arm (param1 1) / disarm (0); param2 ``FORCE_MAGIC`` forces
NAV_TAKEOFF                    climb to param7 (AMSL or relative, see :func:`takeoff_altitude_m`)
NAV_LAND, NAV_RETURN_TO_LAUNCH land here / return to launch
DO_SET_MODE                    PX4 or ArduCopter encoding (:mod:`onboard.mavlink.modes`)
MISSION_START                  fly the mission (AUTO.MISSION) from param1 if a valid item
DO_SET_MISSION_CURRENT         the item to fly next (param1)
SET/GET_MESSAGE_INTERVAL       stream rates
REQUEST_MESSAGE                any streamable message once
REQUEST_AUTOPILOT_CAPABILITIES AUTOPILOT_VERSION
GET_HOME_POSITION              HOME_POSITION
============================== ====================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from onboard.autopilot import (
    Arm,
    Autopilot,
    Command,
    Disarm,
    Land,
    ReturnToLaunch,
    SetMissionCurrent,
    SetMode,
    StartMission,
    Takeoff,
)
from onboard.failsafe import Severity
from onboard.mavlink.modes import decode_do_set_mode
from onboard.mavlink.telemetry import MSG_AUTOPILOT_VERSION, MSG_HOME_POSITION
from protocol import frames
from protocol.px4 import (
    FORCE_MAGIC,
    GLOBAL_AMSL_FRAMES,
    GLOBAL_RELATIVE_FRAMES,
    MavCmd,
    MavResult,
)

Frames = list[bytes]
MavMessage = Any
"""A pymavlink message object (pymavlink has no type information)."""


class CommandHost(Protocol):
    """What a command handler may use of the endpoint."""

    @property
    def autopilot(self) -> Autopilot:
        """The autopilot the commands drive."""

    @property
    def t_sim_s(self) -> float:
        """Sim time the command is executed at, s."""

    @property
    def home_amsl_m(self) -> float:
        """Altitude AMSL of home (or of the first position seen), m."""

    def can_build(self, msg_id: int) -> bool:
        """True if ``msg_id`` is a message the endpoint can send on request."""

    def build(self, msg_id: int) -> MavMessage | None:
        """The message ``msg_id`` now (None: no data yet, e.g. no vehicle state)."""

    def message_interval(self, msg_id: int) -> MavMessage:
        """The MESSAGE_INTERVAL reply for a stream."""

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """Change a stream's interval (SET_MESSAGE_INTERVAL semantics); False if refused."""

    def emit(self, msg: MavMessage | None, out: Frames) -> None:
        """Encode a message onto ``out``."""

    def own_text(self, severity: Severity, text: str, t_wall_s: float, out: Frames) -> None:
        """A rate-limited STATUSTEXT of the endpoint's own."""


@dataclass(frozen=True, slots=True)
class CommandArgs:
    """The arguments of one COMMAND_LONG / COMMAND_INT.

    Attributes:
        p: param1..param7 (COMMAND_INT: x and y as floats, z).
        frame: COMMAND_INT's frame (None for COMMAND_LONG).
        t_wall_s: Wall time of arrival, Unix s.
    """

    p: tuple[float, float, float, float, float, float, float]
    frame: int | None
    t_wall_s: float


Handler = Callable[[CommandHost, CommandArgs, Frames], int]


def takeoff_altitude_m(p7: float, frame: int | None, home_amsl_m: float) -> float | None:
    """Take-off altitude above home, m, from NAV_TAKEOFF's param 7 / z.

    NaN means the default (``MIS_TAKEOFF_ALT``). COMMAND_INT says its frame: a relative-alt
    global frame is above home, a global frame AMSL. For COMMAND_LONG, PX4 reads AMSL and
    ArduCopter/MAVProxy relative: a value at or above home's AMSL altitude is taken as AMSL,
    one below it as relative (home is hundreds of metres AMSL at the default origin).
    """
    if not math.isfinite(p7):
        return None
    if frame in GLOBAL_RELATIVE_FRAMES:
        return p7
    if frame in GLOBAL_AMSL_FRAMES or p7 >= home_amsl_m:
        return p7 - home_amsl_m
    return p7


def _to_autopilot(host: CommandHost, command: Command) -> int:
    return host.autopilot.handle_command(command, host.t_sim_s).result


def _arm_disarm(host: CommandHost, a: CommandArgs, out: Frames) -> int:
    force = a.p[1] == FORCE_MAGIC
    if a.p[0] == 1.0:
        return _to_autopilot(host, Arm(force=force))
    if a.p[0] == 0.0:
        return _to_autopilot(host, Disarm(force=force))
    host.own_text(Severity.WARNING, f"arm/disarm: bad param1 {a.p[0]}", a.t_wall_s, out)
    return MavResult.DENIED


def _takeoff(host: CommandHost, a: CommandArgs, _out: Frames) -> int:
    altitude = takeoff_altitude_m(a.p[6], a.frame, host.home_amsl_m)
    yaw_enu = (
        float(frames.yaw_ned_to_enu_rad(math.radians(a.p[3]))) if math.isfinite(a.p[3]) else None
    )
    return _to_autopilot(host, Takeoff(altitude_m=altitude, yaw_enu_rad=yaw_enu))


def _land(host: CommandHost, _a: CommandArgs, _out: Frames) -> int:
    return _to_autopilot(host, Land())


def _return_to_launch(host: CommandHost, _a: CommandArgs, _out: Frames) -> int:
    return _to_autopilot(host, ReturnToLaunch())


def _do_set_mode(host: CommandHost, a: CommandArgs, out: Frames) -> int:
    mode = decode_do_set_mode(a.p[0], a.p[1], a.p[2], profile="px4")
    if mode is None:
        host.own_text(Severity.WARNING, "DO_SET_MODE: mode not available", a.t_wall_s, out)
        return MavResult.DENIED
    return _to_autopilot(host, SetMode(mode))


def _mission_start(host: CommandHost, a: CommandArgs, out: Frames) -> int:
    first = a.p[0]
    count = len(host.autopilot.mission)
    start = int(first) if math.isfinite(first) and 0 <= first < count else None
    ack = host.autopilot.handle_command(StartMission(start), host.t_sim_s)
    if not ack.accepted:
        host.own_text(Severity.WARNING, f"MISSION_START: {ack.reason}", a.t_wall_s, out)
    return ack.result


def _set_mission_current(host: CommandHost, a: CommandArgs, out: Frames) -> int:
    if not math.isfinite(a.p[0]):
        return MavResult.DENIED
    ack = host.autopilot.handle_command(SetMissionCurrent(int(a.p[0])), host.t_sim_s)
    if not ack.accepted:
        host.own_text(Severity.WARNING, f"set current item: {ack.reason}", a.t_wall_s, out)
    return ack.result


def _set_message_interval(host: CommandHost, a: CommandArgs, _out: Frames) -> int:
    ok = math.isfinite(a.p[0]) and math.isfinite(a.p[1]) and host.set_interval(int(a.p[0]), a.p[1])
    return MavResult.ACCEPTED if ok else MavResult.DENIED


def _requested_id(host: CommandHost, a: CommandArgs) -> int | None:
    """param1 as a message id the endpoint can send, else None."""
    if not math.isfinite(a.p[0]) or not host.can_build(int(a.p[0])):
        return None
    return int(a.p[0])


def _get_message_interval(host: CommandHost, a: CommandArgs, out: Frames) -> int:
    msg_id = _requested_id(host, a)
    if msg_id is None:
        return MavResult.DENIED
    host.emit(host.message_interval(msg_id), out)
    return MavResult.ACCEPTED


def _reply(host: CommandHost, msg_id: int, out: Frames) -> int:
    """Send ``msg_id`` once; TEMPORARILY_REJECTED while there is nothing to send yet."""
    reply = host.build(msg_id)
    if reply is None:
        return MavResult.TEMPORARILY_REJECTED  # no vehicle state / home yet
    host.emit(reply, out)
    return MavResult.ACCEPTED


def _request_message(host: CommandHost, a: CommandArgs, out: Frames) -> int:
    msg_id = _requested_id(host, a)
    return MavResult.DENIED if msg_id is None else _reply(host, msg_id, out)


def _request_capabilities(host: CommandHost, _a: CommandArgs, out: Frames) -> int:
    return _reply(host, MSG_AUTOPILOT_VERSION, out)


def _get_home_position(host: CommandHost, _a: CommandArgs, out: Frames) -> int:
    return _reply(host, MSG_HOME_POSITION, out)


COMMAND_HANDLERS: Mapping[int, Handler] = {
    MavCmd.COMPONENT_ARM_DISARM: _arm_disarm,
    MavCmd.NAV_TAKEOFF: _takeoff,
    MavCmd.NAV_LAND: _land,
    MavCmd.NAV_RETURN_TO_LAUNCH: _return_to_launch,
    MavCmd.DO_SET_MODE: _do_set_mode,
    MavCmd.MISSION_START: _mission_start,
    MavCmd.DO_SET_MISSION_CURRENT: _set_mission_current,
    MavCmd.SET_MESSAGE_INTERVAL: _set_message_interval,
    MavCmd.GET_MESSAGE_INTERVAL: _get_message_interval,
    MavCmd.REQUEST_MESSAGE: _request_message,
    MavCmd.REQUEST_AUTOPILOT_CAPABILITIES: _request_capabilities,
    MavCmd.GET_HOME_POSITION: _get_home_position,
}
"""The commands the vehicle answers other than UNSUPPORTED."""


def execute(host: CommandHost, command: int, args: CommandArgs, out: Frames) -> int:
    """Run one command; the ``MAV_RESULT`` for its COMMAND_ACK (UNSUPPORTED if unknown)."""
    handler = COMMAND_HANDLERS.get(command)
    if handler is None:
        return MavResult.UNSUPPORTED
    return handler(host, args, out)
