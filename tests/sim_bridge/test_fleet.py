"""N vehicles in one world: the physics (in process) and the fleet's lockstep over Zenoh."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from protocol.airframe import CRAZYFLIE_21
from protocol.codec import decode_vehicle_state, encode
from protocol.fleet import check_starts, default_row, fleet_vehicle_ids
from protocol.keys import Keys
from protocol.messages import MotorCommand, VehicleState
from protocol.session import ZenohConfig, open_session
from sim_bridge.fleet_node import FleetNode
from sim_bridge.node import SimNodeConfig
from sim_bridge.physics import FleetSim, VehicleSim

HOVER = (CRAZYFLIE_21.hover_rpm,) * 4


# --------------------------------------------------------------------------- physics
def test_that_vehicles_that_meet_in_the_air_both_count_a_collision() -> None:
    fleet = FleetSim(["cf1", "cf2", "cf3"])
    try:
        fleet.reset([(0.0, 0.0, 0.0), (0.4, 0.0, 0.0), (5.0, 5.0, 0.0)])
        a, b, _c = fleet.vehicles
        # cf1 flies at cf2 (0.4 m apart, 2 m/s), both hovering 1 m up; cf3 far away.
        a.reset((0.0, 0.0, 1.0), vel_world_m_s=(2.0, 0.0, 0.0), motor_rpm=HOVER)
        b.reset((0.4, 0.0, 1.0), motor_rpm=HOVER)
        states: list[list[VehicleState]] = [fleet.step([HOVER] * 3) for _ in range(30)]
        counts = [s.collision_count for s in states[-1]]
        assert counts == [1, 1, 0]
        first = next(i for i, tick in enumerate(states) if tick[0].collision)
        assert states[first][1].collision  # both at the same tick
        assert 0.0 < first * 0.01 < 0.4 / 2.0  # before they would pass through each other
        assert not any(tick[2].collision for tick in states)  # cf3 rests on the ground
    finally:
        fleet.close()


def test_that_a_vehicle_of_a_fleet_flies_as_a_lone_vehicle_when_nothing_is_near() -> None:
    fleet = FleetSim(["cf1", "cf2"])
    lone = VehicleSim()
    try:
        fleet.reset([(0.0, 0.0, 0.0), (3.0, 0.0, 0.0)])
        for sim in (fleet.vehicles[0], lone):
            sim.reset((0.0, 0.0, 1.0), motor_rpm=HOVER)
        fleet.vehicles[1].reset((3.0, 0.0, 1.0), motor_rpm=HOVER)
        tilt = (HOVER[0] * 1.05, HOVER[1], HOVER[2] * 1.05, HOVER[3])
        for k in range(50):
            command = tilt if k < 10 else HOVER
            ours = fleet.step([command, HOVER])[0]
            theirs = lone.step(command)
        assert ours.pos_world_m == pytest.approx(theirs.pos_world_m, abs=1e-9)
        assert ours.quat_world_xyzw == pytest.approx(theirs.quat_world_xyzw, abs=1e-9)
        assert ours.pos_world_m != pytest.approx((0.0, 0.0, 1.0), abs=1e-3)  # it did move
    finally:
        fleet.close()
        lone.close()


def test_that_one_vehicle_of_a_fleet_cannot_be_stepped_alone_and_bad_commands_move_nothing(
) -> None:
    fleet = FleetSim(["cf1", "cf2"])
    try:
        fleet.reset([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
        with pytest.raises(RuntimeError, match="shares its world"):
            fleet.vehicles[0].step(HOVER)
        with pytest.raises(ValueError, match="finite"):
            fleet.step([HOVER, (float("nan"),) * 4])
        with pytest.raises(ValueError, match="2 vehicles"):
            fleet.step([HOVER])
        assert [v.step_id for v in fleet.vehicles] == [0, 0]
    finally:
        fleet.close()


def test_fleet_numbering_and_start_rows() -> None:
    assert fleet_vehicle_ids(3) == ("cf1", "cf2", "cf3")
    row = default_row(3, (1.0, 2.0, 0.0))
    assert [p[:2] for p in row] == [pytest.approx((1.0, 2.0 - i)) for i in range(3)]
    with pytest.raises(ValueError, match=r"1\.\.64"):
        fleet_vehicle_ids(0)
    with pytest.raises(ValueError, match="2 start poses given for 3"):
        check_starts([(0, 0, 0), (1, 0, 0)], 3)
    with pytest.raises(ValueError, match=r"cf1 and cf2 are 0\.050 m apart"):
        check_starts([(0, 0, 0), (0.05, 0, 0)], 2)


# --------------------------------------------------------------------------- lockstep
@contextmanager
def running_fleet(endpoint: str, namespace: str, config: SimNodeConfig,
                  n: int = 2) -> Iterator[FleetNode]:
    session = open_session(ZenohConfig(listen=(endpoint,), connect=()))
    ids = fleet_vehicle_ids(n)
    fleet = FleetSim(ids)
    fleet.reset([(float(i), 0.0, 0.0) for i in range(n)])
    node = FleetNode(fleet, session, [Keys(namespace, v) for v in ids], config)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
        yield node
    finally:
        node.stop()
        thread.join(timeout=10)
        node.close()
        session.close()
        fleet.close()
    assert not thread.is_alive()


class Autopilots:
    """One controller per vehicle in the test process, on one session."""

    def __init__(self, endpoint: str, namespace: str, n: int) -> None:
        self.session = open_session(ZenohConfig(listen=(), connect=(endpoint,)))
        keys = [Keys(namespace, v) for v in fleet_vehicle_ids(n)]
        self.states = [self.session.declare_subscriber(k.vehicle_state) for k in keys]
        self.motors = [self.session.declare_publisher(k.vehicle_motors) for k in keys]
        deadline = time.monotonic() + 10
        while not all(m.matching_status.matching for m in self.motors) \
                and time.monotonic() < deadline:
            time.sleep(0.01)

    def next_state(self, i: int) -> VehicleState:
        return decode_vehicle_state(self.states[i].recv().payload.to_bytes())

    def newest_new(self, i: int, after: int) -> VehicleState:
        state = self.next_state(i)
        while state.step_id <= after:
            state = self.next_state(i)
        return state

    def answer(self, i: int, state: VehicleState) -> None:
        self.motors[i].put(encode(MotorCommand(state.step_id, state.t_sim_s, HOVER)))

    def close(self) -> None:
        for entity in (*self.states, *self.motors):
            entity.undeclare()
        self.session.close()


def test_that_the_fleet_steps_when_every_vehicle_answered_and_names_the_one_that_stalls(
        zenoh_endpoint: str, namespace: str, caplog: pytest.LogCaptureFixture) -> None:
    config = SimNodeConfig(speed=None, free_wheel=False, stall_timeout_s=0.3,
                           republish_period_s=0.05)
    caplog.set_level(logging.WARNING, logger="sim_bridge.fleet_node")
    with running_fleet(zenoh_endpoint, namespace, config) as node:
        pilots = Autopilots(zenoh_endpoint, namespace, 2)
        try:
            last = -1
            for _ in range(20):  # both answer each step: the world advances tick by tick
                states = [pilots.newest_new(i, last) for i in range(2)]
                assert states[0].step_id == states[1].step_id == last + 1 or last == -1
                assert states[0].pos_world_m[0] == pytest.approx(0.0, abs=0.05)
                assert states[1].pos_world_m[0] == pytest.approx(1.0, abs=0.05)  # its own
                last = states[0].step_id
                for i in range(2):
                    pilots.answer(i, states[i])
            held = [pilots.newest_new(i, last) for i in range(2)]
            pilots.answer(0, held[0])  # cf1 answers, cf2 does not: nobody moves
            time.sleep(0.8)
            assert node.step_id == held[0].step_id
            assert node.missing() == ["cf2"]
            stalled = pilots.next_state(1)
            while stalled.stall_count == 0:
                stalled = pilots.next_state(1)
            assert stalled.step_id == held[1].step_id
            assert node.fleet.vehicles[0].link_stats.stall_count == 0
            assert node.fleet.vehicles[1].link_stats.stall_count == 1
            assert any("no motor command from cf2" in r.getMessage() for r in caplog.records)
            assert not any("from cf1" in r.getMessage() for r in caplog.records)
            pilots.answer(1, held[1])  # cf2 answers late: the world resumes
            deadline = time.monotonic() + 10
            while node.step_id == held[0].step_id and time.monotonic() < deadline:
                time.sleep(0.005)
            assert node.step_id == held[0].step_id + 1
        finally:
            pilots.close()
