"""The mission executor against a scripted vehicle (pure: frames in, frames out, fake clocks)."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from ground_station.executor import ABORT_HOLD_SIM_S, SETPOINT_PREVIEW_S, MissionExecutor
from ground_station.plan import Hold, Leg, MissionPlan
from protocol.px4 import TYPE_MASK_FULL, TYPE_MASK_POSITION_YAW
from protocol.scurve import DEFAULT_ACCEL_LIMIT_M_S2 as ACCEL


def _plan() -> MissionPlan:
    leg = Leg(task=0, label="task 0 goto", waypoints_m=np.array([[0.0, 0.0, 1.0],
                                                                  [1.0, 0.0, 1.0]]),
              yaw_rad=np.array([0.0, 0.0]), length_m=1.0, planning_s=0.0, planner="direct",
              after=Hold((1.0, 0.0, 1.0), 0.0, 0.5))
    return MissionPlan(mission="unit", inflation_m=0.2, cruise_speed_m_s=0.5, takeoff_alt_m=1.0,
                       start_m=(0.0, 0.0, 1.0), start_yaw_rad=0.0, tsp=None, legs=(leg,),
                       land=True, planning_s=0.0, targets_total=1)


class FakeVehicle:
    """Answers like the onboard endpoint: follows setpoints at once, acks every command."""

    def __init__(self) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.armed = False
        self.main, self.sub = 4, 3
        self.pos = [0.0, 0.0, 0.0]
        self.yaw = 0.0
        self.t = 0.0
        self.setpoints = 0
        self.setpoint_msgs: list[mavlink2.MAVLink_message] = []
        self.setpoint_t: list[float] = []  # vehicle time of each setpoint's arrival, s
        self.commands: list[int] = []
        self.command_t: list[float] = []  # vehicle time of each command, s
        self.status = mavlink2.MAV_STATE_ACTIVE
        self.trust_radius_m: float | None = None  # OFB_TRUST_RAD answer (None: silent)
        self.texts: list[str] = []

    def handle(self, frames: list[bytes]) -> list[bytes]:
        out = []
        for frame in frames:
            for msg in self.parser.parse_buffer(frame) or []:
                kind = msg.get_type()
                if kind == "COMMAND_LONG":
                    self.commands.append(msg.command)
                    self.command_t.append(self.t)
                    if msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                        self.armed = msg.param1 == 1
                    elif msg.command == mavlink2.MAV_CMD_NAV_TAKEOFF:
                        self.pos[2] = 1.0  # an instant take-off
                    elif msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
                        self.main, self.sub = int(msg.param2), int(msg.param3)
                    elif msg.command == mavlink2.MAV_CMD_NAV_LAND:
                        self.pos[2], self.armed = 0.0, False
                    out.append(self.mav.command_ack_encode(msg.command, 0).pack(self.mav))
                elif kind == "PARAM_REQUEST_READ" and self.trust_radius_m is not None:
                    out.append(self.mav.param_value_encode(
                        b"OFB_TRUST_RAD", self.trust_radius_m,
                        mavlink2.MAV_PARAM_TYPE_REAL32, 1, 0).pack(self.mav))
                elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self.setpoints += 1
                    self.setpoint_msgs.append(msg)
                    self.setpoint_t.append(self.t)
                    if self.main == 6:
                        self.pos = [msg.y, msg.x, -msg.z]
                        self.yaw = math.pi / 2 - msg.yaw
        return out

    def telemetry(self) -> list[bytes]:
        m = self.mav
        custom = (self.main << 16) | (self.sub << 24)
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        ms = int(self.t * 1000)
        texts = [m.statustext_encode(4, t.encode()).pack(m) for t in self.texts]
        self.texts.clear()
        return [*texts, m.heartbeat_encode(2, 12, base, custom, self.status).pack(m),
                m.local_position_ned_encode(ms, self.pos[1], self.pos[0], -self.pos[2],
                                            0, 0, 0).pack(m),
                m.attitude_encode(ms, 0, 0, math.pi / 2 - self.yaw, 0, 0, 0).pack(m)]


def _run(sut: MissionExecutor, vehicle: FakeVehicle, steps: int, *, wall0: float = 0.0,
         link: bool = True) -> float:
    wall = wall0
    for _ in range(steps):
        vehicle.t += 0.05
        wall += 0.05
        if link:
            for frame in vehicle.telemetry():
                sut.on_frame(frame, wall)
        replies = vehicle.handle(sut.tick(wall))
        for frame in replies:
            sut.on_frame(frame, wall)
    return wall


def test_that_a_plan_is_flown_from_arming_to_landing() -> None:
    sut, vehicle = MissionExecutor(_plan()), FakeVehicle()
    _run(sut, vehicle, 400)
    assert sut.progress.phase == "completed", sut.progress.events
    assert sut.progress.targets_inspected == 1
    assert vehicle.commands[:2] == [mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                                    mavlink2.MAV_CMD_NAV_TAKEOFF]
    assert mavlink2.MAV_CMD_DO_SET_MODE in vehicle.commands
    assert vehicle.commands[-1] == mavlink2.MAV_CMD_NAV_LAND
    assert vehicle.setpoints > 20


def test_that_telemetry_loss_pauses_and_its_return_resumes() -> None:
    sut, vehicle = MissionExecutor(_plan()), FakeVehicle()
    wall = _run(sut, vehicle, 40)
    assert sut.progress.phase in ("starting_offboard", "following")
    before = vehicle.setpoints
    wall = _run(sut, vehicle, 40, wall0=wall, link=False)  # 2 s without telemetry
    assert sut.progress.paused
    assert vehicle.setpoints > before  # the last setpoint keeps streaming: the vehicle holds
    assert "telemetry lost: pausing (vehicle holds)" in sut.progress.events
    _run(sut, vehicle, 400, wall0=wall)
    assert not sut.progress.paused
    assert sut.progress.phase == "completed"
    assert "telemetry back: resuming" in sut.progress.events


def test_that_abort_holds_then_lands() -> None:
    sut, vehicle = MissionExecutor(_plan()), FakeVehicle()
    wall = _run(sut, vehicle, 45)
    sut.abort()
    _run(sut, vehicle, 40, wall0=wall)
    assert sut.progress.phase == "aborted"
    assert vehicle.commands[-2:] == [mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_CMD_NAV_LAND]
    assert (vehicle.main, vehicle.sub) == (4, 3)  # the hold came first
    assert vehicle.command_t[-1] - vehicle.command_t[-2] >= ABORT_HOLD_SIM_S  # and held
    assert not vehicle.armed


def test_that_a_vehicle_away_from_the_start_is_refused() -> None:
    sut, vehicle = MissionExecutor(_plan()), FakeVehicle()
    vehicle.pos = [3.0, 0.0, 0.0]
    _run(sut, vehicle, 5)
    assert sut.progress.phase == "failed"
    assert "not at the mission start" in (sut.progress.failure or "")
    assert vehicle.commands == []


def test_that_a_crash_signal_in_the_heartbeat_fails_the_mission() -> None:
    sut, vehicle = MissionExecutor(_plan()), FakeVehicle()
    wall = _run(sut, vehicle, 60)
    assert sut.progress.phase == "following"
    vehicle.status = mavlink2.MAV_STATE_EMERGENCY
    _run(sut, vehicle, 2, wall0=wall)
    assert sut.progress.phase == "failed"
    assert sut.progress.failure == "the vehicle reported a crash"


def test_that_a_statustext_mentioning_a_crash_does_not_fail_the_mission() -> None:
    sut, vehicle = MissionExecutor(_plan()), FakeVehicle()
    wall = _run(sut, vehicle, 60)
    vehicle.texts.append("crash: collision, motors stopped")
    _run(sut, vehicle, 400, wall0=wall)
    assert sut.progress.phase == "completed", sut.progress.events


def test_that_the_follower_stays_a_margin_inside_the_vehicles_trust_radius() -> None:
    sut, vehicle = MissionExecutor(_plan()), FakeVehicle()
    vehicle.trust_radius_m = 3.0
    _run(sut, vehicle, 60)
    assert sut.progress.phase == "following"
    assert sut.follower.trust_radius_m == 2.5
    assert any("OFB_TRUST_RAD 3.00 m" in e for e in sut.progress.events)


def test_that_a_silent_vehicle_leaves_the_default_trust_radius() -> None:
    sut, vehicle = MissionExecutor(_plan()), FakeVehicle()
    _run(sut, vehicle, 60)
    assert sut.progress.phase == "following"
    assert sut.follower.trust_radius_m == 2.0
    assert any("no OFB_TRUST_RAD" in e for e in sut.progress.events)


def _feed_forward(msg: mavlink2.MAVLink_message) -> tuple[float, ...]:
    return (msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw_rate)


def test_that_without_feedforward_the_setpoints_are_position_and_yaw_as_before() -> None:
    sut, vehicle = MissionExecutor(_plan(), feedforward=False), FakeVehicle()
    _run(sut, vehicle, 400)
    assert sut.progress.phase == "completed"
    assert {m.type_mask for m in vehicle.setpoint_msgs} == {TYPE_MASK_POSITION_YAW}
    assert all(_feed_forward(m) == (0.0,) * 7 for m in vehicle.setpoint_msgs)


def test_that_with_feedforward_every_setpoint_carries_the_references_derivatives() -> None:
    sut, vehicle = MissionExecutor(_plan(), feedforward=True), FakeVehicle()
    _run(sut, vehicle, 400)
    assert sut.progress.phase == "completed", sut.progress.events
    msgs = vehicle.setpoint_msgs
    assert {m.type_mask for m in msgs} == {TYPE_MASK_FULL}
    assert all(m.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED for m in msgs)
    # The leg runs east (ENU +x = NED +y): north and down stay 0, east rises to the cruise.
    east = np.array([m.vy for m in msgs])
    assert east.max() == pytest.approx(0.5, abs=1e-6) and east.min() >= 0.0
    assert max(abs(m.vx) + abs(m.vz) for m in msgs) == 0.0
    accel = np.array([m.afy for m in msgs])
    # ramps up to the acceleration limit and down again
    assert 0.9 * ACCEL < accel.max() <= ACCEL + 1e-6 and accel.min() < -0.9 * ACCEL
    # Each frame is stamped with the sim time of the sample it carries (no lead, no clamp here:
    # the planned reference of that time).
    planned = {round(r.t_sim_s * 1000): r for r in sut.take_references()}
    moving = [m for m in msgs if m.vy > 0]
    assert moving and all(m.time_boot_ms in planned for m in moving)
    for m in moving:
        r = planned[m.time_boot_ms]
        assert (m.y, m.vy, m.afy, -m.yaw_rate) == pytest.approx(
            (r.pos_world_m[0], r.vel_world_m_s[0], r.acc_world_m_s2[0], r.yaw_rate_enu_rad_s),
            abs=1e-6)


@pytest.mark.parametrize("preview_s", [SETPOINT_PREVIEW_S, 0.0])
def test_that_each_setpoint_is_the_reference_of_its_telemetry_time_plus_the_preview(
        preview_s: float) -> None:
    sut, vehicle = MissionExecutor(_plan(), preview_s=preview_s), FakeVehicle()
    _run(sut, vehicle, 400)
    assert sut.progress.phase == "completed", sut.progress.events
    assert SETPOINT_PREVIEW_S == 0.4
    # Every setpoint (the pre-stream's too) is stamped the preview after the telemetry it
    # answers (the fake vehicle's clock: the same tick), and the logged reference is that of
    # the stamp.
    ahead_ms = [m.time_boot_ms - int(t * 1000) for m, t in
                zip(vehicle.setpoint_msgs, vehicle.setpoint_t, strict=True)]
    assert set(ahead_ms) == {round(preview_s * 1000)}
    planned = {round(r.t_sim_s * 1000): r for r in sut.take_references()}
    following = [m for m in vehicle.setpoint_msgs if m.time_boot_ms in planned]
    assert len(following) > 50
    for m in following:
        assert m.y == pytest.approx(planned[m.time_boot_ms].pos_world_m[0], abs=1e-6)


def test_that_a_restarted_simulator_aborts_the_mission_with_that_reason() -> None:
    sut, vehicle = MissionExecutor(_plan()), FakeVehicle()
    wall = _run(sut, vehicle, 45)
    assert sut.progress.phase == "following"
    vehicle.t, vehicle.armed, vehicle.pos = 0.0, False, [0.0, 0.0, 0.0]  # a new sim, at spawn
    _run(sut, vehicle, 5, wall0=wall)
    assert sut.progress.phase == "aborted"
    assert "simulator restarted" in (sut.progress.failure or "")
    assert sut.client.telemetry.sim_restarts == 1


class _StuckInHold(FakeVehicle):
    """Refuses offboard while ``stuck`` (a restarted autopilot with no setpoint stream yet)."""

    stuck = False

    def handle(self, frames: list[bytes]) -> list[bytes]:
        if self.stuck:
            frames = [f for f in frames
                      if not any(m.get_type() == "COMMAND_LONG"
                                 and m.command == mavlink2.MAV_CMD_DO_SET_MODE
                                 for m in self.parser.parse_buffer(f) or [])]
        return super().handle(frames)


def test_that_the_reference_waits_while_the_vehicle_is_out_of_offboard() -> None:
    sut, vehicle = MissionExecutor(_plan()), _StuckInHold()
    wall = 0.0
    while sut.progress.phase != "following" or vehicle.pos[0] < 0.2:  # moving along the leg
        wall = _run(sut, vehicle, 1, wall0=wall)
        assert wall < 60.0, sut.progress.events
    sut.take_references()
    vehicle.main, vehicle.sub, vehicle.stuck = 4, 3, True  # a failsafe's hold (LOITER)
    wall = _run(sut, vehicle, 40, wall0=wall)  # 2 s of sim out of offboard
    held = [r.pos_world_m[0] for r in sut.take_references()]
    assert len(held) > 30 and max(held) - min(held) < 1e-9  # the reference did not move
    vehicle.stuck = False
    wall = _run(sut, vehicle, 10, wall0=wall)
    assert vehicle.main == 6  # back in offboard
    resumed = [r.pos_world_m[0] for r in sut.take_references()]
    assert resumed[0] == pytest.approx(held[-1], abs=1e-9) and resumed[-1] > held[-1]
    _run(sut, vehicle, 400, wall0=wall)
    assert sut.progress.phase == "completed", sut.progress.events
