"""Flying a plan as a MAVLink mission: the plan's items, and the upload-and-follow state machine.

The other way of flying a :class:`~ground_station.plan.MissionPlan` than
:mod:`ground_station.executor`'s offboard streaming (``canopy mission send --via mission``):
the plan becomes a list of mission items, uploaded with the MAVLink mission protocol, and the
vehicle flies it by itself in AUTO.MISSION (:mod:`onboard.mission`: straight S-curve legs from
item to item, stopping at each).

**Plan → items** (:func:`plan_items`, pure, in world ENU):

============================ =================================================================
item                         from
============================ =================================================================
``NAV_TAKEOFF``              the start, at ``takeoff_alt_m``, facing the start yaw
``DO_CHANGE_SPEED``          the plan's cruise speed (ground speed, m/s)
``NAV_WAYPOINT``             every waypoint of every RRT* leg after its first (the previous
                             leg's end), with the leg's heading there; a run of collinear
                             waypoints at one heading is one item (the same straight line, as
                             the offboard reference flies it in one run)
``NAV_WAYPOINT`` + hold      a view pose (inspection target): hold ``dwell_s`` (param1) at its
                             yaw (param4), acceptance radius 0.1 m (the offboard hold gate's);
                             with the ``paper`` release rule no hold and 1 m
``NAV_WAYPOINT`` + yaw       a ``goto``'s end (its yaw)
``NAV_WAYPOINT`` + hold      a leg's ``wait_s`` (a fleet's deconfliction delay): held
                             (param1) where the leg starts, before it is flown
``NAV_LAND``                 at the end when the plan lands (above the start)
============================ =================================================================

Orbits (``circle``, ``helix``) and ``scan`` tasks are not straight legs: a mission of them is
refused at submit (:func:`mission_refusal`) rather than approximated.

**On the wire** (:func:`wire_items`): nav items in ``MAV_FRAME_GLOBAL_INT`` (latitude/
longitude degE7 about the vehicle's own geodetic origin, which it reports in
GPS_GLOBAL_ORIGIN; altitude AMSL = origin altitude + world z, so the world height is exact),
the conversion of :mod:`protocol.geodetic` (degE7 rounds a position by at most ~0.6 cm);
yaw in degrees NED; ``DO_CHANGE_SPEED`` in ``MAV_FRAME_MISSION``.

**The state machine** (:class:`MissionUploadExecutor`, pure, driven like
:class:`~ground_station.executor.MissionExecutor`: frames in with :meth:`on_frame`, frames out
of :meth:`tick`, wall time passed in; the same :class:`~ground_station.executor.Progress`):
``waiting`` (telemetry, then the vehicle's GPS_GLOBAL_ORIGIN, asked with REQUEST_MESSAGE) →
``uploading`` (MISSION_COUNT; each MISSION_REQUEST_INT answered with its MISSION_ITEM_INT;
MISSION_COUNT re-sent while no request comes, the whole upload retried when the vehicle
cancels it, any other MISSION_ACK result a failure naming it) → ``arming`` →
``starting_mission`` (MAV_CMD_MISSION_START until the vehicle reports AUTO.MISSION) →
``following`` (MISSION_CURRENT and MISSION_ITEM_REACHED: a view-pose item reached is a target
inspected; a vehicle put in hold, e.g. by its GCS-loss failsafe once the link is back, is sent
back to AUTO.MISSION) → ``landing`` (the NAV_LAND item) → ``completed`` once landed and
disarmed (without a landing: once the mission is complete). ``abort`` → hold, then land →
``aborted``. A vehicle that leaves the mission for LAND or RTL before its end, disarms or
crashes in flight ends it ``failed`` with the reason. No planned reference is published
(:meth:`take_references` is empty): the vehicle generates its own, which the flight log holds
in its ``motors`` table.

Frames and units: world ENU, m, s, rad inside; MAVLink's NED degrees only in
:func:`wire_items`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

from ground_station.executor import FINAL_PHASES, ExecutorBase
from ground_station.mission import CircleTask, HelixTask, Mission, ScanTask
from ground_station.plan import WAIT_SUFFIX, Hold, MissionPlan, Orbit, Scan, Turn
from ground_station.reference import HOLD_POS_TOL_M, PAPER_RELEASE_M
from ground_station.vehicle_client import MissionItemInt, VehicleClient
from protocol.frames import wrap_angle_deg, yaw_enu_to_ned_rad
from protocol.geodetic import GeodeticOrigin, geodetic
from protocol.px4 import (
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_MISSION,
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    PX4_AUTO_RTL,
    MavCmd,
    MavResult,
    MissionResult,
    MissionState,
    MissionType,
    Px4Mode,
)

logger = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]

VIEW_POSE_ACCEPTANCE_M = HOLD_POS_TOL_M
"""Acceptance radius of a view-pose item, m: the offboard hold gate's position tolerance."""
COLLINEAR_TOL_M = 1e-6
"""A waypoint this close to the line through its neighbours (m), at their heading (within
1e-9 rad), is merged into one straight item."""
ORIGIN_REQUESTS = 10
"""GPS_GLOBAL_ORIGIN requests (one per :data:`~ground_station.executor.COMMAND_RETRY_S` of
wall time) before the mission fails for want of the vehicle's origin."""
COUNT_RETRY_S = 0.5
"""MISSION_COUNT is sent again after this long without a MISSION_REQUEST_INT, s (wall)."""
COUNT_SENDS = 5
"""MISSION_COUNTs of one upload attempt before it is given up."""
UPLOAD_STALL_S = 3.0
"""An upload that hears nothing from the vehicle for this long mid-transfer is retried, s
(wall; the vehicle itself cancels after 5 × 250 ms without an item)."""
UPLOAD_ATTEMPTS = 3
"""Whole uploads tried (a vehicle that cancels one, or goes quiet, gets another)."""

_MODE_NAMES = {PX4_AUTO_LOITER: "AUTO.LOITER", PX4_AUTO_MISSION: "AUTO.MISSION",
               PX4_AUTO_LAND: "AUTO.LAND", PX4_AUTO_RTL: "AUTO.RTL"}


def _mode_name(mode: Px4Mode) -> str:
    return _MODE_NAMES.get(mode, f"PX4 mode {mode.main}/{mode.sub}")


def _enum_name(kind: type[IntEnum], value: int) -> str:
    try:
        return kind(value).name
    except ValueError:
        return str(value)


# ----------------------------------------------------------------------------- plan → items


@dataclass(frozen=True, slots=True)
class PlannedItem:
    """One mission item as planned, in world terms.

    Attributes:
        command: ``MAV_CMD`` (one of the mission commands of :mod:`protocol.px4`).
        label: Progress text (the plan leg's label).
        pos_world_m: Position, world ENU, m (None for a DO_ item).
        yaw_enu_rad: Yaw to hold there, ENU rad (None: the vehicle's default).
        hold_s: Time held once reached, s.
        acceptance_m: Acceptance radius, m (None: the vehicle's default).
        speed_m_s: DO_CHANGE_SPEED only: the cruise speed, m/s.
        target: Index of the inspection target this item holds (−1: none).
    """

    command: int
    label: str
    pos_world_m: Vec3 | None = None
    yaw_enu_rad: float | None = None
    hold_s: float = 0.0
    acceptance_m: float | None = None
    speed_m_s: float | None = None
    target: int = -1


def mission_refusal(mission: Mission) -> str | None:
    """Why ``mission`` cannot be flown as a MAVLink mission (None: it can).

    A mission's legs are straight lines between items; an orbit (``circle``, ``helix``) or a
    ``scan`` is not, and approximating it would fly something other than the task asks.
    """
    for i, task in enumerate(mission.tasks):
        if isinstance(task, CircleTask | HelixTask | ScanTask):
            return (f"task {i} ({task.kind}): orbits and scans cannot be flown as straight "
                    f"mission legs; they need --via offboard")
    return None


def _vec3(p: Any) -> Vec3:
    return (float(p[0]), float(p[1]), float(p[2]))


def _corners(waypoints: np.ndarray, yaw: np.ndarray) -> list[int]:
    """Indices 1..N−1 of the waypoints to upload: every one but those in the middle of a
    straight run at one heading (collinear with their neighbours, same yaw)."""
    keep: list[int] = []
    prev = 0
    for i in range(1, len(waypoints) - 1):
        a, b, c = waypoints[prev], waypoints[i], waypoints[i + 1]
        ac = c - a
        length = float(np.linalg.norm(ac))
        off_line = float(np.linalg.norm(np.cross(ac, b - a))) / length if length > 0 else 0.0
        between = float(np.dot(b - a, ac)) >= 0.0 and float(np.dot(c - b, ac)) >= 0.0
        same_yaw = abs(yaw[i] - yaw[prev]) <= 1e-9 and abs(yaw[i + 1] - yaw[i]) <= 1e-9
        if off_line <= COLLINEAR_TOL_M and between and same_yaw:
            continue
        keep.append(i)
        prev = i
    keep.append(len(waypoints) - 1)
    return keep


def plan_items(plan: MissionPlan) -> tuple[PlannedItem, ...]:
    """The mission items of ``plan``, in flight order (see the module's table).

    Raises:
        ValueError: the plan has an orbit or a scan (see :func:`mission_refusal`).
    """
    x0, y0, z0 = plan.start_m
    items = [PlannedItem(MavCmd.NAV_TAKEOFF, "take-off", (x0, y0, z0), plan.start_yaw_rad),
             PlannedItem(MavCmd.DO_CHANGE_SPEED, "cruise speed",
                         speed_m_s=plan.cruise_speed_m_s)]
    labels = list(plan.target_labels)
    for leg in plan.legs:
        after = leg.after
        if isinstance(after, Orbit | Scan):
            raise ValueError(f"{leg.label}: a {after.kind} is not a straight mission leg")
        waypoints = np.asarray(leg.waypoints_m, dtype=float).reshape(-1, 3)
        yaw = np.unwrap(np.asarray(leg.yaw_rad, dtype=float).reshape(-1))
        if leg.wait_s > 0.0:  # a fleet's delay: hold where the leg starts
            items.append(PlannedItem(MavCmd.NAV_WAYPOINT, leg.label + WAIT_SUFFIX,
                                     _vec3(waypoints[0]), float(yaw[0]), hold_s=leg.wait_s))
        corners = _corners(waypoints, yaw) if len(waypoints) >= 2 else []
        for i in corners[:-1]:
            items.append(PlannedItem(MavCmd.NAV_WAYPOINT, leg.label, _vec3(waypoints[i]),
                                     float(yaw[i])))
        if isinstance(after, Hold):
            paper = plan.release == "paper"
            items.append(PlannedItem(
                MavCmd.NAV_WAYPOINT, leg.label, after.pos_world_m, after.yaw_enu_rad,
                hold_s=0.0 if paper else after.dwell_s,
                acceptance_m=PAPER_RELEASE_M if paper else VIEW_POSE_ACCEPTANCE_M,
                target=labels.index(leg.label) if leg.label in labels else -1))
        elif isinstance(after, Turn):
            items.append(PlannedItem(MavCmd.NAV_WAYPOINT, leg.label, after.pos_world_m,
                                     after.yaw_enu_rad))
        elif corners:
            items.append(PlannedItem(MavCmd.NAV_WAYPOINT, leg.label, _vec3(waypoints[-1]),
                                     float(yaw[-1])))
    if plan.land:
        last = next((it.pos_world_m for it in reversed(items) if it.pos_world_m is not None),
                    plan.start_m)
        items.append(PlannedItem(MavCmd.NAV_LAND, "landing", (x0, y0, last[2])))
    return tuple(items)


def _yaw_param_deg(yaw_enu_rad: float | None) -> float:
    """A yaw param: degrees NED in (−180, 180], NaN for the vehicle's default."""
    if yaw_enu_rad is None:
        return math.nan
    return float(wrap_angle_deg(math.degrees(float(yaw_enu_to_ned_rad(yaw_enu_rad)))))


def wire_items(items: tuple[PlannedItem, ...],
               origin: GeodeticOrigin) -> tuple[MissionItemInt, ...]:
    """The MISSION_ITEM_INT fields of ``items`` about the vehicle's geodetic ``origin``."""
    out = []
    for seq, it in enumerate(items):
        if it.command == MavCmd.DO_CHANGE_SPEED:
            speed = it.speed_m_s if it.speed_m_s is not None else -1.0
            out.append(MissionItemInt(seq, MAV_FRAME_MISSION, it.command, 1.0, speed, -1.0, 0.0,
                                      0, 0, 0.0))
            continue
        assert it.pos_world_m is not None
        lat, lon, _alt_mm = geodetic(it.pos_world_m, origin)
        z = origin.alt_m + it.pos_world_m[2]
        yaw = _yaw_param_deg(it.yaw_enu_rad)
        if it.command == MavCmd.NAV_WAYPOINT:
            params = (it.hold_s, it.acceptance_m or 0.0, 0.0, yaw)
        else:  # NAV_TAKEOFF (param1 pitch), NAV_LAND (param1 abort altitude): yaw in param4
            params = (0.0, 0.0, 0.0, yaw)
        out.append(MissionItemInt(seq, MAV_FRAME_GLOBAL_INT, it.command, *params, lat, lon, z))
    return tuple(out)


def items_to_json(items: tuple[PlannedItem, ...]) -> list[dict[str, Any]]:
    """The items as ``plan.json``'s ``mission_items`` (world ENU m, yaw ENU degrees)."""
    return [{"seq": seq, "command": _enum_name(MavCmd, it.command), "label": it.label,
             "pos_world_m": None if it.pos_world_m is None else [round(v, 4)
                                                                 for v in it.pos_world_m],
             "yaw_deg": None if it.yaw_enu_rad is None else round(math.degrees(it.yaw_enu_rad),
                                                                  4),
             "hold_s": it.hold_s, "acceptance_m": it.acceptance_m, "speed_m_s": it.speed_m_s,
             "target": it.target} for seq, it in enumerate(items)]


# ----------------------------------------------------------------------------- the machine


class MissionUploadExecutor(ExecutorBase):
    """Uploads one plan as a mission and follows the vehicle flying it. Not thread-safe.

    Args:
        plan: The plan (no orbits or scans).
        client: The MAVLink client (a new one by default).
        telemetry_timeout_s: Wall time without a frame after which the link counts as lost
            (progress pauses; the vehicle flies on), s.
    """

    PAUSE_EVENT = "telemetry lost: pausing (the vehicle flies on)"
    CRASH_IGNORED_PHASES = ("waiting", "uploading", "arming")

    def __init__(self, plan: MissionPlan, client: VehicleClient | None = None, *,
                 telemetry_timeout_s: float = 1.0) -> None:
        items = plan_items(plan)
        super().__init__(plan, client, telemetry_timeout_s=telemetry_timeout_s,
                         segments_total=len(items))
        self.items = items
        self.wire: tuple[MissionItemInt, ...] = ()
        self._holds = {seq: it.target for seq, it in enumerate(self.items) if it.target >= 0}
        self.reached: set[int] = set()
        self._outbox: list[bytes] = []
        self._origin_requests = 0
        # the upload
        self._attempt = 0
        self._count_sends = 0
        self._count_sent_wall = 0.0
        self._upload_heard_wall = 0.0
        self._requested: set[int] = set()
        self._last_requested: int | None = None
        self._ack: int | None = None
        # the flight
        self._aborted = False
        self._left_mission: str | None = None

    # ------------------------------------------------------------------ inputs
    def on_frame(self, frame: bytes, wall_s: float) -> None:
        """One MAVLink frame from the vehicle (answers to it go out with the next tick)."""
        for msg in self.client.feed(frame, wall_s):
            kind = msg.get_type()
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                self._on_request(msg, wall_s)
            elif kind == "MISSION_ACK":
                if self.progress.phase == "uploading" and self.client.addressed_to_us(msg) \
                        and msg.mission_type == MissionType.MISSION:
                    self._ack = int(msg.type)
                    self._upload_heard_wall = wall_s
            elif kind == "MISSION_ITEM_REACHED" and self.progress.phase in (
                    "starting_mission", "following", "landing", "aborting"):
                self.reached.add(int(msg.seq))

    def _on_request(self, msg: Any, wall_s: float) -> None:
        if self.progress.phase != "uploading" or not self.client.addressed_to_us(msg) \
                or msg.mission_type != MissionType.MISSION:
            return
        seq = int(msg.seq)
        if not 0 <= seq < len(self.wire):
            logger.warning("mission %s: the vehicle asked for item %d of %d", self.plan.mission,
                           seq, len(self.wire))
            return
        self._upload_heard_wall = wall_s
        self._requested.add(seq)
        self._last_requested = seq
        self._outbox.append(self.client.mission_item_int(self.wire[seq]))

    def abort(self, reason: str = "operator abort") -> None:
        """Hold, then land; the mission ends ``aborted``."""
        if self.progress.phase not in FINAL_PHASES:
            self._aborted = True
        super().abort(reason)

    def take_references(self) -> list[Any]:
        """Nothing: a mission has no planned time-indexed reference (the vehicle makes its own)."""
        return []

    # ------------------------------------------------------------------ helpers
    def _on_link_change(self, wall_s: float) -> None:
        """The wall-clock upload timers restart with the link."""
        self._count_sent_wall = self._upload_heard_wall = wall_s

    def _texts(self) -> str:
        texts = "; ".join(self.client.telemetry.status_texts[-2:])
        return f": {texts}" if texts else ""

    def _item_name(self, seq: int) -> str:
        if not 0 <= seq < len(self.items):
            return f"item {seq}"
        name = _enum_name(MavCmd, self.items[seq].command)
        return f"item {seq} ({name}, {self.items[seq].label})"

    def _mission_done(self) -> bool:
        """Every item flown: the last one reached, or MISSION_CURRENT says COMPLETE."""
        tel = self.client.telemetry
        return len(self.items) - 1 in self.reached or (
            tel.mission_total == len(self.items) and tel.mission_state == MissionState.COMPLETE)

    def _update_progress(self) -> None:
        tel = self.client.telemetry
        prog = self.progress
        current = tel.mission_seq if tel.mission_total == len(self.items) else None
        if current is not None:
            prog.segment = min(current, len(self.items) - 1)
            prog.label = self.items[prog.segment].label
        passed = {s for s in self._holds if s in self.reached or
                  (current is not None and s < current)}
        prog.targets_inspected = len(passed)

    # ------------------------------------------------------------------ the machine
    def tick(self, wall_s: float, *, setpoint: bool = True) -> list[bytes]:
        """Advance the mission; return the frames to send to the vehicle (``setpoint``: as
        :meth:`~ground_station.executor.MissionExecutor.tick`'s; an uploaded mission streams
        no setpoints, so it changes nothing)."""
        del setpoint
        out, stop = self._tick_prelude(wall_s)
        # the answers to the vehicle's requests, right after the heartbeat
        out += self._outbox
        self._outbox = []
        if stop or self.progress.paused:
            return out
        out += self._run_phase(wall_s)
        return out

    def _phase_waiting(self, wall_s: float) -> list[bytes]:
        if not self._at_start():
            return []
        tel = self.client.telemetry
        origin = tel.origin
        if origin is None:
            ack = self.client.acks.get(MavCmd.REQUEST_MESSAGE)
            refused = ack is not None and ack != MavResult.ACCEPTED
            if not refused and not self._retry_due(wall_s):
                return []
            if refused or self._origin_requests >= ORIGIN_REQUESTS:
                self._fail("the vehicle did not report its geodetic origin (GPS_GLOBAL_ORIGIN"
                           f"{f', MAV_RESULT {ack}' if refused else ''}): the mission items "
                           "cannot be placed")
                return []
            self._origin_requests += 1
            return [self.client.request_origin()]
        self.wire = wire_items(self.items, origin)
        self._event(f"vehicle linked, origin {origin.lat_deg:.7f}° {origin.lon_deg:.7f}° "
                    f"{origin.alt_m:.2f} m; uploading {len(self.wire)} items")
        self.progress.phase = "uploading"
        return self._start_upload(wall_s)

    def _start_upload(self, wall_s: float) -> list[bytes]:
        self._attempt += 1
        self._count_sends = 1
        self._count_sent_wall = self._upload_heard_wall = wall_s
        self._requested = set()
        self._last_requested = None
        self._ack = None
        return [self.client.mission_count(len(self.wire))]

    def _phase_uploading(self, wall_s: float) -> list[bytes]:
        n = len(self.wire)
        if self._ack is not None:
            result, self._ack = self._ack, None
            if result == MissionResult.ACCEPTED and len(self._requested) == n:
                self._event(f"mission of {n} items accepted; arming")
                tel = self.client.telemetry
                tel.mission_seq = tel.mission_total = tel.mission_state = None  # a new mission
                self.progress.phase = "arming"
                self._last_command_wall = None
                return []
            name = _enum_name(MissionResult, result)
            retry = result == MissionResult.OPERATION_CANCELLED
            if retry and self._attempt < UPLOAD_ATTEMPTS:
                self._event(f"upload cancelled by the vehicle ({name}); uploading again")
                return self._start_upload(wall_s)
            where = "" if self._last_requested is None or result == MissionResult.ACCEPTED \
                else f" at {self._item_name(self._last_requested)}"
            missing = sorted(set(range(n)) - self._requested)
            why = f"; items {missing} never requested" if result == MissionResult.ACCEPTED \
                else ""
            self._fail(f"the vehicle refused the mission upload (MISSION_ACK {name}{where}"
                       f"{why}){self._texts()}")
            return []
        if not self._requested and wall_s - self._count_sent_wall >= COUNT_RETRY_S:
            if self._count_sends >= COUNT_SENDS:
                return self._upload_stalled(wall_s, f"no MISSION_REQUEST_INT after "
                                                    f"{self._count_sends} MISSION_COUNTs")
            self._count_sends += 1
            self._count_sent_wall = wall_s
            return [self.client.mission_count(n)]
        if self._requested and wall_s - self._upload_heard_wall >= UPLOAD_STALL_S:
            return self._upload_stalled(wall_s, f"the vehicle went quiet after "
                                                f"{self._item_name(self._last_requested or 0)}")
        return []

    def _upload_stalled(self, wall_s: float, why: str) -> list[bytes]:
        if self._attempt < UPLOAD_ATTEMPTS:
            self._event(f"upload attempt {self._attempt}: {why}; uploading again")
            return self._start_upload(wall_s)
        self._fail(f"the mission upload failed after {self._attempt} attempts: {why}")
        return []

    def _phase_arming(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        if tel.armed:
            self._event("armed; starting the mission")
            self.progress.phase = "starting_mission"
            self._last_command_wall = wall_s
            return [self.client.mission_start(0, len(self.items) - 1)]
        ack = self.client.acks.get(MavCmd.COMPONENT_ARM_DISARM)
        if ack is not None and ack != MavResult.ACCEPTED:
            self._fail(f"arming refused (MAV_RESULT {ack}){self._texts()}")
            return []
        return [self.client.arm()] if self._retry_due(wall_s) else []

    def _phase_starting_mission(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        if tel.mode == PX4_AUTO_MISSION:
            self._event("AUTO.MISSION: the vehicle flies the uploaded mission")
            self.progress.phase = "following"
            return []
        if not tel.armed:
            self._fail("the vehicle disarmed before the mission started")
            return []
        ack = self.client.acks.get(MavCmd.MISSION_START)
        if ack is not None and ack != MavResult.ACCEPTED:
            self._fail(f"MISSION_START refused (MAV_RESULT {ack}){self._texts()}")
            return []
        if ack is None and self._retry_due(wall_s):
            return [self.client.mission_start(0, len(self.items) - 1)]
        return []

    def _phase_following(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        prog = self.progress
        self._update_progress()
        done = self._mission_done()
        if not tel.armed:
            if done:
                self._event("landed and disarmed")
                prog.phase = "completed"
            else:
                self._fail(f"the vehicle disarmed in flight at {self._item_name(prog.segment)}")
            return []
        if done:
            if self.plan.land:
                self._event("mission complete; the vehicle lands")
                prog.phase = "landing"
                self._last_command_wall = wall_s  # its AUTO.LAND is announced at once
            else:
                self._event("mission complete; the vehicle holds at the last item")
                prog.phase = "completed"
            return []
        mode = tel.mode
        if mode == PX4_AUTO_MISSION:
            return []
        if mode in (PX4_AUTO_LAND, PX4_AUTO_RTL):
            self._left_mission = (f"the vehicle left the mission for {_mode_name(mode)} at "
                                  f"{self._item_name(prog.segment)}{self._texts()}")
            self._event(self._left_mission)
            prog.phase = "landing"
            self._last_command_wall = wall_s
            return []
        if self._retry_due(wall_s):
            # e.g. the GCS-loss failsafe's hold, now the link is back
            self._event(f"the vehicle left AUTO.MISSION ({_mode_name(mode)}); resuming")
            return [self.client.set_mode_mission()]
        return []

    def _phase_landing(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        self._update_progress()
        if not tel.armed:
            self._event("landed and disarmed")
            if self._left_mission is not None:
                self._fail(self._left_mission)
            else:
                self.progress.phase = "aborted" if self._aborted else "completed"
            return []
        if tel.mode not in (PX4_AUTO_LAND, PX4_AUTO_RTL) and self._retry_due(wall_s):
            return [self.client.land()]
        return []
