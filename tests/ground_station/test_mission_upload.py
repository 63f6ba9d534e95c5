"""A plan flown as a MAVLink mission: plan → items, the wire items as the vehicle reads them, and
the upload-and-follow state machine against a scripted vehicle whose mission protocol is the
onboard one (pure: frames in, frames out, fake clocks)."""

from __future__ import annotations

import math
import os
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from ground_station.mission import loads_mission
from ground_station.mission_upload import (
    MissionUploadExecutor,
    mission_refusal,
    plan_items,
    wire_items,
)
from ground_station.plan import Hold, Leg, MissionPlan, Turn
from ground_station.vehicle_client import VehicleClient
from onboard.mavlink.mission import (
    Committed,
    MissionServer,
    SendAck,
    SendRequest,
    item_of,
    step_of,
)
from onboard.mission import MissionStep, StepKind
from protocol.forest import Bounds, Forest, dump_forest
from protocol.geodetic import PX4_SITL_ORIGIN, GeodeticOrigin
from protocol.px4 import MavCmd, MissionState

TARGET = "task 0 inspect: target 1/1"
ORIGIN = GeodeticOrigin(47.3977421, 8.5455938, 500.0)  # not the default: it must be asked for


def _leg(label: str, points: list[tuple[float, float, float]], yaws: list[float],
         after: Hold | Turn | None) -> Leg:
    w = np.array(points, dtype=float)
    return Leg(task=0, label=label, waypoints_m=w, yaw_rad=np.array(yaws),
               length_m=float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1))),
               planning_s=0.0, planner="direct", after=after)


def _plan(*, land: bool = True, release: str = "hold") -> MissionPlan:
    """Take off at (1, 1, 1); a straight leg east with a collinear middle point, a corner, the
    view pose; a goto; back to the start."""
    legs = (
        _leg(TARGET, [(1, 1, 1), (2, 1, 1), (3, 1, 1), (3, 2, 1.2)], [0, 0, 0, math.pi / 2],
             Hold((3.0, 2.0, 1.2), math.pi / 2, 1.0)),
        _leg("task 1 goto", [(3, 2, 1.2), (2, 2, 1)], [math.pi, math.pi],
             Turn((2.0, 2.0, 1.0), -math.pi / 2)),
        _leg("return to start", [(2, 2, 1), (1, 1, 1)], [-2.0, -2.0], None),
    )
    return MissionPlan(mission="unit", inflation_m=0.2, cruise_speed_m_s=0.7, takeoff_alt_m=1.0,
                       start_m=(1.0, 1.0, 1.0), start_yaw_rad=0.3, tsp=None,
                       legs=legs if land else legs[:2], land=land, planning_s=0.0,
                       targets_total=1, target_labels=(TARGET,), release=release)


# ----------------------------------------------------------------------------- plan → items


def test_that_a_plan_becomes_takeoff_speed_waypoints_a_view_pose_hold_and_land() -> None:
    items = plan_items(_plan())
    assert [it.command for it in items] == [
        MavCmd.NAV_TAKEOFF, MavCmd.DO_CHANGE_SPEED, MavCmd.NAV_WAYPOINT, MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_WAYPOINT, MavCmd.NAV_WAYPOINT, MavCmd.NAV_LAND]
    takeoff, speed, corner, view, goto, back, land = items
    assert takeoff.pos_world_m == (1.0, 1.0, 1.0) and takeoff.yaw_enu_rad == 0.3
    assert speed.speed_m_s == 0.7
    # (2, 1, 1) lies on the straight run to (3, 1, 1) at the same heading: one item
    assert corner.pos_world_m == (3.0, 1.0, 1.0) and corner.yaw_enu_rad == 0.0
    assert corner.hold_s == 0.0 and corner.target == -1
    assert view.pos_world_m == (3.0, 2.0, 1.2) and view.yaw_enu_rad == math.pi / 2
    assert (view.hold_s, view.acceptance_m, view.target) == (1.0, 0.1, 0)
    assert goto.pos_world_m == (2.0, 2.0, 1.0) and goto.yaw_enu_rad == -math.pi / 2
    assert back.pos_world_m == (1.0, 1.0, 1.0)
    assert land.pos_world_m == (1.0, 1.0, 1.0) and land.label == "landing"
    assert plan_items(_plan(land=False))[-1].command == MavCmd.NAV_WAYPOINT
    paper = plan_items(_plan(release="paper"))[3]
    assert (paper.hold_s, paper.acceptance_m) == (0.0, 1.0)


def test_that_the_vehicle_reads_the_wire_items_back_as_the_planned_world_items() -> None:
    items = plan_items(_plan())
    client, vehicle = VehicleClient(), mavlink2.MAVLink(None)
    for planned, wire in zip(items, wire_items(items, ORIGIN), strict=True):
        msg = vehicle.decode(bytearray(client.mission_item_int(wire)))
        step: MissionStep = step_of(item_of(msg), ORIGIN)
        if planned.command == MavCmd.DO_CHANGE_SPEED:
            assert step.kind == StepKind.SPEED and step.speed_m_s == pytest.approx(0.7)
            continue
        assert planned.pos_world_m is not None and step.xy is not None
        # degE7 rounds by at most half a step (0.56 cm north, 0.38 cm east here)
        assert step.xy == pytest.approx(planned.pos_world_m[:2], abs=0.006)
        if step.kind != StepKind.LAND:
            assert not step.z_relative and step.z == pytest.approx(planned.pos_world_m[2],
                                                                   abs=1e-4)
        if planned.yaw_enu_rad is not None:
            assert step.yaw_enu_rad is not None
            assert math.remainder(step.yaw_enu_rad - planned.yaw_enu_rad, 2 * math.pi) == \
                pytest.approx(0.0, abs=1e-5)
        if step.kind == StepKind.WAYPOINT:
            assert step.hold_s == planned.hold_s
            assert (step.acceptance_m is None) == (planned.acceptance_m is None)
            if planned.acceptance_m is not None:
                assert step.acceptance_m == pytest.approx(planned.acceptance_m)  # float32
    kinds = [step_of(item_of(vehicle.decode(bytearray(client.mission_item_int(w)))), ORIGIN).kind
             for w in wire_items(items, ORIGIN)]
    assert kinds[0] == StepKind.TAKEOFF and kinds[-1] == StepKind.LAND


def test_that_orbits_and_scans_are_refused_naming_the_task(tmp_path: Path) -> None:
    forest = Forest(bounds_m=Bounds(x_m=(0.0, 10.0), y_m=(0.0, 10.0), z_m=(0.0, 3.0)),
                    trunks=())
    (tmp_path / "forest.toml").write_text(dump_forest(forest))
    head = 'name = "m"\nforest = "forest.toml"\n[start]\nposition_m = [1.0, 1.0]\n'
    goto = '[[task]]\nkind = "goto"\nposition_m = [2.0, 2.0, 1.0]\n'
    circle = '[[task]]\nkind = "circle"\ncenter_m = [5.0, 5.0]\naltitude_m = 1.0\n'
    scan = '[[task]]\nkind = "scan"\nposition_m = [3.0, 3.0, 1.0]\n'
    load = lambda text: loads_mission(text, source="m.toml", base_dir=tmp_path)  # noqa: E731
    assert mission_refusal(load(head + goto)) is None
    why = mission_refusal(load(head + goto + circle))
    assert why is not None and why.startswith("task 1 (circle)") and "--via offboard" in why
    why = mission_refusal(load(head + scan))
    assert why is not None and why.startswith("task 0 (scan)") and "--via offboard" in why


# ----------------------------------------------------------------------------- the machine


class FakeVehicle:
    """The onboard mission protocol (the real :class:`MissionServer` and :func:`step_of`)
    behind a scripted airframe: it flies one item per telemetry step in AUTO.MISSION."""

    def __init__(self, origin: GeodeticOrigin | None = ORIGIN) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.origin = origin
        self.server = MissionServer()
        self.steps: tuple[MissionStep, ...] = ()
        self.armed = False
        self.main, self.sub = 4, 3  # AUTO.LOITER (what STANDBY reports)
        self.pos = [1.0, 1.0, 0.0]
        self.t = 0.0
        self.seq = 0
        self.commands: list[int] = []
        self.counts = 0
        self.drop_counts = 0  # MISSION_COUNTs to ignore
        self.drop_items: set[int] = set()  # item seqs to ignore once
        self.swallow_items = False  # ignore every item (the vehicle gives the upload up)
        self.busy: str | None = None
        self.hold_at: int | None = None  # a failsafe hold when this item is reached
        self.land_at: int | None = None  # a failsafe LAND when this item is reached
        self.disarm_at: int | None = None
        self.crash_at: int | None = None
        self.reached: list[int] = []
        self.status = mavlink2.MAV_STATE_ACTIVE

    def _ack(self, command: int, result: int = 0) -> bytes:
        return self.mav.command_ack_encode(command, result).pack(self.mav)

    def _replies(self, replies: list, out: list[bytes]) -> None:
        for r in replies:
            if isinstance(r, SendRequest):
                out.append(self.mav.mission_request_int_encode(*r.peer, r.seq, r.mission_type)
                           .pack(self.mav))
            elif isinstance(r, SendAck):
                out.append(self.mav.mission_ack_encode(*r.peer, int(r.result), r.mission_type)
                           .pack(self.mav))
            elif isinstance(r, Committed):
                assert self.origin is not None
                self.steps = tuple(step_of(it, self.origin) for it in r.items)
                self.seq = 0
                out.append(self._current())

    def _current(self) -> bytes:
        n = len(self.steps)
        state = MissionState.COMPLETE if self.seq >= n else (
            MissionState.ACTIVE if (self.main, self.sub) == (4, 4) else MissionState.NOT_STARTED)
        return self.mav.mission_current_encode(self.seq, n, int(state), 1).pack(self.mav)

    def handle(self, frames: list[bytes], wall: float) -> list[bytes]:
        out: list[bytes] = []
        for frame in frames:
            for msg in self.parser.parse_buffer(frame) or []:
                kind, peer = msg.get_type(), (msg.get_srcSystem(), msg.get_srcComponent())
                if kind == "COMMAND_LONG":
                    self.commands.append(msg.command)
                    out += self._command(msg)
                elif kind == "MISSION_COUNT":
                    self.counts += 1
                    if self.drop_counts:
                        self.drop_counts -= 1
                        continue
                    self._replies(self.server.on_count(peer, msg.count, msg.mission_type, wall,
                                                       busy=self.busy), out)
                elif kind == "MISSION_ITEM_INT":
                    if self.swallow_items or msg.seq in self.drop_items:
                        self.drop_items.discard(msg.seq)
                        continue
                    self._replies(self.server.on_item(peer, item_of(msg), wall), out)
        return out

    def _command(self, msg: mavlink2.MAVLink_message) -> list[bytes]:
        c = msg.command
        if c == mavlink2.MAV_CMD_REQUEST_MESSAGE and msg.param1 == 49:
            if self.origin is None:
                return []  # an autopilot that never answers
            lat, lon, alt = self.origin.to_e7()
            return [self._ack(c), self.mav.gps_global_origin_encode(lat, lon, alt)
                    .pack(self.mav)]
        if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1
        elif c == mavlink2.MAV_CMD_MISSION_START:
            if not (self.steps and self.armed):
                return [self._ack(c, mavlink2.MAV_RESULT_DENIED)]
            self.seq = int(msg.param1)
            self.main, self.sub = 4, 4
        elif c == mavlink2.MAV_CMD_DO_SET_MODE:
            self.main, self.sub = int(msg.param2), int(msg.param3)
        elif c == mavlink2.MAV_CMD_NAV_LAND:
            self.main, self.sub = 4, 6
        return [self._ack(c)]

    def _fly(self) -> list[bytes]:
        """One item per step in AUTO.MISSION; LAND descends and disarms."""
        if not self.armed:
            return []
        if (self.main, self.sub) == (4, 6):
            self.pos[2] = 0.0
            self.armed, self.main, self.sub = False, 4, 3
            return []
        if (self.main, self.sub) != (4, 4) or self.seq >= len(self.steps):
            return []
        step = self.steps[self.seq]
        if step.xy is not None:
            self.pos[0], self.pos[1] = step.xy
        if step.z is not None:
            self.pos[2] = step.z
        out = [self.mav.mission_item_reached_encode(self.seq).pack(self.mav)]
        self.reached.append(self.seq)
        seq, self.seq = self.seq, self.seq + 1
        if step.kind == StepKind.LAND:
            self.main, self.sub = 4, 6
        if seq == self.hold_at:
            self.main, self.sub = 4, 3
        if seq == self.land_at:
            self.main, self.sub = 4, 6
        if seq == self.disarm_at:
            self.armed, self.main, self.sub = False, 4, 3
        if seq == self.crash_at:
            self.armed, self.status = False, mavlink2.MAV_STATE_EMERGENCY
        return [*out, self._current()]

    def telemetry(self, wall: float) -> list[bytes]:
        m = self.mav
        out: list[bytes] = []
        self._replies(self.server.poll(wall), out)
        out += self._fly()
        custom = (self.main << 16) | (self.sub << 24)
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        ms = int(self.t * 1000)
        return [*out, m.heartbeat_encode(2, 12, base, custom, self.status).pack(m),
                m.local_position_ned_encode(ms, self.pos[1], self.pos[0], -self.pos[2],
                                            0, 0, 0).pack(m),
                m.attitude_encode(ms, 0, 0, 0, 0, 0, 0).pack(m)]


def _run(sut: MissionUploadExecutor, vehicle: FakeVehicle, steps: int, *,
         wall0: float = 0.0, until: str | None = None) -> float:
    wall = wall0
    for _ in range(steps):
        vehicle.t += 0.05
        wall += 0.05
        for frame in vehicle.telemetry(wall):
            sut.on_frame(frame, wall)
        for frame in vehicle.handle(sut.tick(wall), wall):
            sut.on_frame(frame, wall)
        if until is not None and sut.progress.phase == until:
            break
    return wall


def test_that_a_plan_is_uploaded_flown_and_landed() -> None:
    sut, vehicle = MissionUploadExecutor(_plan()), FakeVehicle()
    _run(sut, vehicle, 400)
    prog = sut.progress
    assert prog.phase == "completed", prog.events
    assert prog.targets_inspected == prog.targets_total == 1
    assert prog.segments_total == len(vehicle.steps) == 7
    assert vehicle.counts == 1 and vehicle.server.retransmissions == 0
    assert vehicle.commands[0] == mavlink2.MAV_CMD_REQUEST_MESSAGE
    assert vehicle.commands[1:] == [mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                                    mavlink2.MAV_CMD_MISSION_START]
    assert vehicle.reached == list(range(7))
    assert [s.kind for s in vehicle.steps] == [
        StepKind.TAKEOFF, StepKind.SPEED, StepKind.WAYPOINT, StepKind.WAYPOINT,
        StepKind.WAYPOINT, StepKind.WAYPOINT, StepKind.LAND]
    assert vehicle.steps[3].hold_s == 1.0 and vehicle.pos[2] == 0.0
    assert sut.take_references() == []
    assert any("origin 47.3977421° 8.5455938° 500.00 m" in e for e in prog.events)


def test_that_without_a_landing_the_mission_completes_holding_at_its_end() -> None:
    sut, vehicle = MissionUploadExecutor(_plan(land=False)), FakeVehicle()
    _run(sut, vehicle, 400)
    assert sut.progress.phase == "completed", sut.progress.events
    assert vehicle.armed and sut.progress.targets_inspected == 1
    assert "mission complete; the vehicle holds at the last item" in sut.progress.events


def test_that_a_lost_count_is_sent_again_and_a_dropped_item_re_requested() -> None:
    sut, vehicle = MissionUploadExecutor(_plan()), FakeVehicle()
    vehicle.drop_counts, vehicle.drop_items = 2, {3}
    _run(sut, vehicle, 400)
    assert sut.progress.phase == "completed", sut.progress.events
    assert vehicle.counts == 3  # the first two were lost
    assert vehicle.server.retransmissions == 1  # item 3 asked for again by the vehicle


def test_that_an_upload_the_vehicle_cancels_is_tried_again() -> None:
    sut, vehicle = MissionUploadExecutor(_plan()), FakeVehicle()
    vehicle.swallow_items = True
    wall = _run(sut, vehicle, 200, until="uploading")
    cancelled = "upload cancelled by the vehicle (OPERATION_CANCELLED); uploading again"
    for _ in range(100):  # the vehicle re-requests item 0 five times, 250 ms apart, then cancels
        wall = _run(sut, vehicle, 1, wall0=wall)
        if cancelled in sut.progress.events:
            break
    assert cancelled in sut.progress.events, sut.progress.events
    assert vehicle.server.retransmissions == 5
    vehicle.swallow_items = False
    _run(sut, vehicle, 400, wall0=wall)
    assert sut.progress.phase == "completed", sut.progress.events
    assert vehicle.counts == 2


def test_that_a_refused_upload_fails_with_the_vehicles_result() -> None:
    sut, vehicle = MissionUploadExecutor(_plan()), FakeVehicle()
    vehicle.busy = "mission in progress"
    _run(sut, vehicle, 100)
    assert sut.progress.phase == "failed"
    assert sut.progress.failure is not None
    assert "refused the mission upload (MISSION_ACK DENIED" in sut.progress.failure
    assert not vehicle.armed


def test_that_a_vehicle_that_never_says_its_origin_fails_the_mission_on_the_ground() -> None:
    sut, vehicle = MissionUploadExecutor(_plan()), FakeVehicle(origin=None)
    _run(sut, vehicle, 200)
    assert sut.progress.phase == "failed"
    assert "GPS_GLOBAL_ORIGIN" in (sut.progress.failure or "")
    assert vehicle.commands.count(mavlink2.MAV_CMD_REQUEST_MESSAGE) == 10
    assert vehicle.counts == 0 and not vehicle.armed


def test_that_a_failsafe_hold_in_flight_is_sent_back_to_the_mission() -> None:
    sut, vehicle = MissionUploadExecutor(_plan()), FakeVehicle()
    vehicle.hold_at = 2
    _run(sut, vehicle, 400)
    assert sut.progress.phase == "completed", sut.progress.events
    assert any("left AUTO.MISSION (AUTO.LOITER); resuming" in e for e in sut.progress.events)
    assert vehicle.commands.count(mavlink2.MAV_CMD_DO_SET_MODE) == 1
    assert vehicle.reached == list(range(7))


def test_that_a_vehicle_leaving_for_land_before_the_end_fails_once_down() -> None:
    sut, vehicle = MissionUploadExecutor(_plan()), FakeVehicle()
    vehicle.land_at = 2
    _run(sut, vehicle, 400)
    assert sut.progress.phase == "failed"
    assert "left the mission for AUTO.LAND at item 3" in (sut.progress.failure or "")
    assert sut.progress.targets_inspected == 0 and not vehicle.armed


@pytest.mark.parametrize(("attribute", "fragment"), [
    ("disarm_at", "disarmed in flight at item 4"), ("crash_at", "reported a crash")])
def test_that_a_disarm_or_crash_in_flight_fails_the_mission(attribute: str,
                                                            fragment: str) -> None:
    sut, vehicle = MissionUploadExecutor(_plan()), FakeVehicle()
    setattr(vehicle, attribute, 3)
    _run(sut, vehicle, 400)
    assert sut.progress.phase == "failed"
    assert fragment in (sut.progress.failure or ""), sut.progress.failure


def test_that_abort_holds_then_lands() -> None:
    sut, vehicle = MissionUploadExecutor(_plan()), FakeVehicle()
    wall = _run(sut, vehicle, 400, until="following")
    sut.abort()
    _run(sut, vehicle, 100, wall0=wall)
    assert sut.progress.phase == "aborted", sut.progress.events
    assert vehicle.commands[-2:] == [mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_CMD_NAV_LAND]
    assert not vehicle.armed


def test_that_the_default_origin_is_px4_sitls() -> None:
    assert PX4_SITL_ORIGIN.to_e7() == (473977420, 85455940, 488000)
