"""The vehicle side of the MAVLink mission protocol, pure: messages and times in, replies out.

Source: the mission protocol (mavlink.io ``services/mission``) and ``reference/mavlink.md``
§1.8, with PX4's semantics. :class:`MissionServer` knows nothing of frames or sockets; the
endpoint (:mod:`onboard.mavlink.endpoint`) decodes the messages, calls in with the wall time
(GCS timeouts are wall-clock) and encodes the :data:`Reply` values it gets back.

- **Upload.** ``MISSION_COUNT(n)`` → ``MISSION_REQUEST_INT(0)``; each ``MISSION_ITEM_INT(seq)``
  (or the legacy float ``MISSION_ITEM``) in order → ``MISSION_REQUEST_INT(seq + 1)``; after
  the last one ``MISSION_ACK(ACCEPTED)`` and only then the new mission replaces the old
  (:class:`Committed`). Re-requests are the vehicle's job: with no item for
  ``retry_timeout_s`` the request is sent again, up to ``max_retries`` times, then the
  transfer is given up with ``MISSION_ACK(OPERATION_CANCELLED)`` and the old mission kept.
  An item with a later seq than expected is dropped and the expected one re-requested; an
  earlier one (a duplicate after a re-request) is ignored. An item the vehicle cannot fly is
  refused at once with the result that says why (:func:`item_refusal`: UNSUPPORTED for an
  unknown command, UNSUPPORTED_FRAME, INVALID_PARAMn for a bad number) and the old mission
  kept. ``MISSION_COUNT(0)`` clears. A second ground station starting an upload while one is
  running gets DENIED; the same one restarting replaces its own transfer.
- **Download.** ``MISSION_REQUEST_LIST`` → ``MISSION_COUNT``; ``MISSION_REQUEST_INT(seq)``
  (or ``MISSION_REQUEST``) → ``MISSION_ITEM_INT(seq)``; a seq out of range →
  ``MISSION_ACK(INVALID_SEQUENCE)``. The ground station drives the retries; its final
  ``MISSION_ACK`` is taken note of.
- **Clear.** ``MISSION_CLEAR_ALL`` → ``MISSION_ACK(ACCEPTED)``.
- **Fence and rally** plans are not kept: a download gets count 0, an upload UNSUPPORTED.
- **Refusals by the vehicle** (e.g. no new mission while one is being flown) come from the
  ``busy`` argument: DENIED.

Every refusal is counted (:attr:`MissionServer.refused`) and logged.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Any

from onboard.mission import MissionStep, StepKind
from protocol import frames
from protocol.geodetic import GeodeticOrigin, local_of_geodetic
from protocol.px4 import (
    GLOBAL_AMSL_FRAMES,
    GLOBAL_RELATIVE_FRAMES,
    MISSION_COMMANDS,
    MISSION_DO_COMMANDS,
    MavCmd,
    MissionResult,
    MissionType,
)

logger = logging.getLogger(__name__)

Peer = tuple[int, int]
"""(system id, component id) of a ground station."""

GLOBAL_FRAMES: tuple[int, ...] = GLOBAL_AMSL_FRAMES + GLOBAL_RELATIVE_FRAMES
MAX_ITEMS = 500
"""The most items a mission may have (more: MAV_MISSION_NO_SPACE)."""


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One mission item as on the wire (``MISSION_ITEM_INT``).

    Attributes:
        seq: Index in the mission, 0-based.
        frame: ``MAV_FRAME`` of x/y/z.
        command: ``MAV_CMD`` of the item.
        current: 1 for the current item (informational at upload).
        autocontinue: 1 to go on to the next item when this one is reached.
        param1, param2, param3, param4: The command's parameters (units per command).
        x, y: Latitude / longitude, degE7, in global frames; m × 1e4 in local ones.
        z: Altitude, m (AMSL or relative to home, per ``frame``).
        mission_type: ``MAV_MISSION_TYPE`` (always MISSION here).
    """

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = int(MissionType.MISSION)


def item_of(m: Any) -> MissionItem | None:
    """The item a pymavlink ``MISSION_ITEM_INT`` or legacy float ``MISSION_ITEM`` carries.

    A float item's x/y become the int encoding (degE7 in global frames, m × 1e4 in local
    ones). None: a float item whose x/y are not finite where the command needs a position.
    """
    x, y, command = m.x, m.y, int(m.command)
    if isinstance(x, float) or isinstance(y, float):
        if not (math.isfinite(x) and math.isfinite(y)):
            if command in MISSION_DO_COMMANDS or command == MavCmd.NAV_RETURN_TO_LAUNCH:
                x = y = 0.0  # position unused: NaN is fine
            else:
                return None
        scale = 1e7 if m.frame in GLOBAL_FRAMES else 1e4
        x, y = round(x * scale), round(y * scale)
    return MissionItem(int(m.seq), int(m.frame), command, int(m.current), int(m.autocontinue),
                       float(m.param1), float(m.param2), float(m.param3), float(m.param4),
                       int(x), int(y), float(m.z), int(m.mission_type))


def item_refusal(item: MissionItem) -> MissionResult | None:
    """Why the vehicle cannot fly ``item`` (a MISSION_ACK result), None if it can.

    Nav items with a position need a global frame (lat/lon, as PX4 missions: MAVSDK's
    mission plugin and QGC send ``GLOBAL_RELATIVE_ALT_INT``); DO_/CONDITION_ items take any
    frame (their position fields are unused, ``MAV_FRAME_MISSION`` normally). Parameters a
    command uses must be finite (NaN only where the command gives it a meaning: yaw, default
    acceptance radius, ...).
    """
    cmd = item.command
    if cmd not in MISSION_COMMANDS:
        return MissionResult.UNSUPPORTED
    if cmd in MISSION_DO_COMMANDS or cmd in (MavCmd.NAV_RETURN_TO_LAUNCH, MavCmd.NAV_DELAY):
        if cmd == MavCmd.DO_CHANGE_SPEED and not math.isfinite(item.param2):
            return MissionResult.INVALID_PARAM2
        if cmd == MavCmd.CONDITION_YAW and not math.isfinite(item.param1):
            return MissionResult.INVALID_PARAM1
        if cmd == MavCmd.NAV_DELAY and not (math.isfinite(item.param1) and item.param1 >= 0):
            return MissionResult.INVALID_PARAM1
        return None
    if item.frame not in GLOBAL_FRAMES:
        return MissionResult.UNSUPPORTED_FRAME
    lat, lon = item.x / 1e7, item.y / 1e7
    if not -90.0 <= lat <= 90.0:
        return MissionResult.INVALID_PARAM5_X
    if not -180.0 <= lon <= 180.0:
        return MissionResult.INVALID_PARAM6_Y
    if not math.isfinite(item.z):
        return MissionResult.INVALID_PARAM7
    if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME) and not (
        math.isfinite(item.param1) and item.param1 >= 0.0
    ):
        return MissionResult.INVALID_PARAM1
    if cmd == MavCmd.NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 < 0.0:
        return MissionResult.INVALID_PARAM2
    return None


# ----------------------------------------------------------------------------- replies


@dataclass(frozen=True, slots=True)
class SendRequest:
    """Send ``MISSION_REQUEST_INT(seq)`` to ``peer``."""

    peer: Peer
    seq: int
    mission_type: int


@dataclass(frozen=True, slots=True)
class SendAck:
    """Send ``MISSION_ACK(result)`` to ``peer``."""

    peer: Peer
    result: MissionResult
    mission_type: int


@dataclass(frozen=True, slots=True)
class SendCount:
    """Send ``MISSION_COUNT(count)`` to ``peer``."""

    peer: Peer
    count: int
    mission_type: int


@dataclass(frozen=True, slots=True)
class SendItem:
    """Send ``MISSION_ITEM_INT`` (``item``, its ``current`` flag set for the current one)."""

    peer: Peer
    item: MissionItem


@dataclass(frozen=True, slots=True)
class Committed:
    """The upload (or clear) succeeded: ``items`` is the vehicle's mission now."""

    items: tuple[MissionItem, ...]


Reply = SendRequest | SendAck | SendCount | SendItem | Committed


# ----------------------------------------------------------------------------- the server


@dataclass(frozen=True, slots=True)
class MissionProtocolConfig:
    """Timing of the vehicle's side of an upload.

    Attributes:
        retry_timeout_s: Wall time without the requested item before it is requested
            again, s (mavlink.io recommends 250 ms per item).
        max_retries: Re-requests of one item before the upload is given up.
    """

    retry_timeout_s: float = 0.25
    max_retries: int = 5

    def __post_init__(self) -> None:
        """Positive timeout, at least one retry."""
        if not (math.isfinite(self.retry_timeout_s) and self.retry_timeout_s > 0.0):
            raise ValueError("MissionProtocolConfig.retry_timeout_s must be finite and > 0")
        if self.max_retries < 1:
            raise ValueError("MissionProtocolConfig.max_retries must be >= 1")


@dataclass(slots=True)
class _Upload:
    peer: Peer
    count: int
    items: list[MissionItem]
    deadline_s: float
    retries: int = 0


class MissionServer:
    """The vehicle's mission store and transfer state machine (pure: no clock, no I/O).

    Args:
        config: Retry timing.
    """

    def __init__(self, config: MissionProtocolConfig | None = None) -> None:
        self.config = config if config is not None else MissionProtocolConfig()
        self.items: tuple[MissionItem, ...] = ()
        self.refused = 0
        self.retransmissions = 0
        self._upload: _Upload | None = None

    # ---------------------------------------------------------------- read-outs
    @property
    def uploading(self) -> bool:
        """True while an upload is in progress."""
        return self._upload is not None

    @property
    def deadline_s(self) -> float:
        """Wall time of the next re-request, Unix s (inf: none pending)."""
        return self._upload.deadline_s if self._upload is not None else math.inf

    # ---------------------------------------------------------------- upload
    def on_count(self, peer: Peer, count: int, mission_type: int, t_s: float, *,
                 busy: str | None = None) -> list[Reply]:
        """``MISSION_COUNT``: start an upload (``busy``: why the vehicle refuses one now)."""
        if mission_type != MissionType.MISSION:
            return [self._refuse(peer, MissionResult.UNSUPPORTED, mission_type,
                                 f"no plans of mission type {mission_type}")]
        up = self._upload
        if up is not None and up.peer != peer:
            return [self._refuse(peer, MissionResult.DENIED, mission_type,
                                 f"upload from {up.peer} in progress")]
        if busy is not None:
            self._upload = None
            return [self._refuse(peer, MissionResult.DENIED, mission_type, busy)]
        if count > MAX_ITEMS:
            self._upload = None
            return [self._refuse(peer, MissionResult.NO_SPACE, mission_type,
                                 f"{count} items > {MAX_ITEMS}")]
        if count <= 0:
            self._upload = None
            return self._commit(peer, (), mission_type)
        self._upload = _Upload(peer, count, [], t_s + self.config.retry_timeout_s)
        logger.info("mission upload of %d items from %s", count, peer)
        return [SendRequest(peer, 0, mission_type)]

    def on_item(self, peer: Peer, item: MissionItem | None, t_s: float, *,
                busy: str | None = None) -> list[Reply]:
        """``MISSION_ITEM_INT`` / ``MISSION_ITEM`` (None: an item whose x/y are not numbers).

        ``busy``: why the vehicle cannot take a new mission now (checked at the last item).
        """
        up = self._upload
        if up is None or up.peer != peer:
            logger.debug("mission item from %s with no upload of theirs in progress", peer)
            return []
        expected = len(up.items)
        if item is None:
            self._upload = None
            return [self._refuse(peer, MissionResult.INVALID_PARAM5_X, MissionType.MISSION,
                                 f"item {expected}: x/y not a number")]
        if item.seq < expected:
            return []  # a duplicate (our re-request crossed it): the next one is asked for
        if item.seq > expected:
            self.refused += 1
            logger.warning("mission item %d out of sequence (expected %d): re-requested",
                           item.seq, expected)
            up.deadline_s = t_s + self.config.retry_timeout_s
            return [SendRequest(peer, expected, item.mission_type)]
        refusal = item_refusal(item)
        if refusal is not None:
            self._upload = None
            return [self._refuse(peer, refusal, item.mission_type,
                                 f"item {item.seq} (command {item.command}) refused")]
        up.items.append(replace(item, current=0))
        up.retries = 0
        if len(up.items) < up.count:
            up.deadline_s = t_s + self.config.retry_timeout_s
            return [SendRequest(peer, len(up.items), item.mission_type)]
        self._upload = None
        if busy is not None:
            return [self._refuse(peer, MissionResult.DENIED, item.mission_type, busy)]
        return self._commit(peer, tuple(up.items), item.mission_type)

    def poll(self, t_s: float) -> list[Reply]:
        """Re-request the awaited item if it is overdue; give up after ``max_retries``."""
        up = self._upload
        if up is None or t_s < up.deadline_s:
            return []
        if up.retries >= self.config.max_retries:
            self._upload = None
            return [self._refuse(up.peer, MissionResult.OPERATION_CANCELLED,
                                 MissionType.MISSION,
                                 f"no item {len(up.items)} after {up.retries} re-requests")]
        up.retries += 1
        self.retransmissions += 1
        up.deadline_s = t_s + self.config.retry_timeout_s
        logger.info("mission item %d re-requested (%d/%d)", len(up.items), up.retries,
                    self.config.max_retries)
        return [SendRequest(up.peer, len(up.items), MissionType.MISSION)]

    # ---------------------------------------------------------------- download, clear
    def on_request_list(self, peer: Peer, mission_type: int) -> list[Reply]:
        """``MISSION_REQUEST_LIST``: the count (0 for fence and rally)."""
        count = len(self.items) if mission_type == MissionType.MISSION else 0
        return [SendCount(peer, count, mission_type)]

    def on_request(self, peer: Peer, seq: int, mission_type: int, current_seq: int = 0,
                   ) -> list[Reply]:
        """``MISSION_REQUEST_INT`` / ``MISSION_REQUEST``: one item of the download (its
        ``current`` flag set if it is ``current_seq``, the item being flown)."""
        if mission_type != MissionType.MISSION or not 0 <= seq < len(self.items):
            return [self._refuse(peer, MissionResult.INVALID_SEQUENCE, mission_type,
                                 f"no item {seq} to download")]
        item = self.items[seq]
        return [SendItem(peer, replace(item, current=int(seq == current_seq)))]

    def on_ack(self, peer: Peer, result: int) -> None:
        """A ground station's ``MISSION_ACK`` (the end of its download): noted only."""
        logger.debug("MISSION_ACK %d from %s", result, peer)

    def on_clear(self, peer: Peer, mission_type: int, *, busy: str | None = None) -> list[Reply]:
        """``MISSION_CLEAR_ALL``: no mission (fence and rally: nothing to clear)."""
        if mission_type not in (MissionType.MISSION, MissionType.ALL):
            return [SendAck(peer, MissionResult.ACCEPTED, mission_type)]
        if busy is not None:
            return [self._refuse(peer, MissionResult.DENIED, mission_type, busy)]
        self._upload = None
        return self._commit(peer, (), mission_type)

    # ---------------------------------------------------------------- helpers
    def _commit(self, peer: Peer, items: tuple[MissionItem, ...], mission_type: int) -> list[Reply]:
        self.items = items
        logger.info("mission of %d items accepted from %s", len(items), peer)
        return [SendAck(peer, MissionResult.ACCEPTED, mission_type), Committed(items)]

    def _refuse(self, peer: Peer, result: MissionResult, mission_type: int, why: str) -> SendAck:
        self.refused += 1
        logger.warning("mission transfer from %s refused (%s): %s", peer, result.name, why)
        return SendAck(peer, result, mission_type)


# ----------------------------------------------------------------------------- items → steps


def step_of(item: MissionItem, origin: GeodeticOrigin) -> MissionStep:
    """The world-ENU step an accepted item flies (PX4's reading of each command).

    Latitude/longitude become world east/north about the fixed geodetic ``origin`` (the
    one GLOBAL_POSITION_INT and HOME_POSITION use); a relative-altitude frame's z is above
    home, an AMSL one's is ``z − origin.alt_m`` of world z. Yaw params are degrees NED
    (clockwise from North; NaN: the default behaviour). TAKEOFF, LOITER_TIME and LAND at
    latitude = longitude = 0 mean "here" (PX4).

    Raises:
        ValueError: an item :func:`item_refusal` would refuse.
    """
    refusal = item_refusal(item)
    if refusal is not None:
        raise ValueError(f"mission item {item.seq}: {refusal.name}")
    cmd, seq = item.command, item.seq

    def yaw(deg: float) -> float | None:
        return float(frames.yaw_ned_to_enu_rad(math.radians(deg))) if math.isfinite(deg) \
            else None

    if cmd == MavCmd.DO_CHANGE_SPEED:
        speed = item.param2
        if speed == -1.0 or item.param1 in (2.0, 3.0):  # no change / climb or descent speed
            return MissionStep(seq, StepKind.SPEED, speed_m_s=math.nan)
        return MissionStep(seq, StepKind.SPEED, speed_m_s=speed if speed > 0.0 else None)
    if cmd == MavCmd.CONDITION_YAW:
        rate = math.radians(item.param2) if math.isfinite(item.param2) and item.param2 > 0 \
            else None
        if item.param4 == 1.0:  # relative: param3 −1 counter-clockwise, else clockwise (NED)
            turn = -math.radians(item.param1) * (-1.0 if item.param3 == -1.0 else 1.0)
            return MissionStep(seq, StepKind.YAW, yaw_enu_rad=turn, yaw_relative=True,
                               yaw_rate_rad_s=rate)
        return MissionStep(seq, StepKind.YAW, yaw_enu_rad=yaw(item.param1), yaw_rate_rad_s=rate)
    if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
        return MissionStep(seq, StepKind.RTL)
    if cmd == MavCmd.NAV_DELAY:
        return MissionStep(seq, StepKind.DELAY, hold_s=item.param1)
    here_allowed = cmd in (MavCmd.NAV_TAKEOFF, MavCmd.NAV_LOITER_TIME, MavCmd.NAV_LAND)
    xy = None if here_allowed and item.x == 0 and item.y == 0 else \
        local_of_geodetic(item.x, item.y, origin)
    relative = item.frame in GLOBAL_RELATIVE_FRAMES
    z = item.z if relative else item.z - origin.alt_m
    if cmd == MavCmd.NAV_TAKEOFF:
        return MissionStep(seq, StepKind.TAKEOFF, xy, z, relative, yaw(item.param4))
    if cmd == MavCmd.NAV_LAND:
        return MissionStep(seq, StepKind.LAND, xy, None, relative, yaw(item.param4))
    if cmd == MavCmd.NAV_LOITER_TIME:
        return MissionStep(seq, StepKind.LOITER, xy, z, relative, hold_s=item.param1)
    acceptance = item.param2 if math.isfinite(item.param2) and item.param2 > 0.0 else None
    return MissionStep(seq, StepKind.WAYPOINT, xy, z, relative, yaw(item.param4),
                       hold_s=item.param1, acceptance_m=acceptance)
