"""The fleet executor against scripted vehicles (pure), and the daemon's fleet refusals."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from canopy.scenarios import scenario_path
from ground_station.daemon import MissionDaemon
from ground_station.fleet import FleetPlan, Split, VehiclePlan, reference_time_s
from ground_station.fleet_executor import RELEASE_DELAY_SIM_S, FleetExecutor
from ground_station.plan import Hold, Leg, MissionPlan
from protocol.keys import Keys
from protocol.separation import DEFAULT_RULE
from protocol.session import ZenohConfig, open_session
from tests.ground_station.test_executor import FakeVehicle


def _plan(y_m: float) -> MissionPlan:
    """One 1 m leg east from (0, y) at 1 m, then a 0.5 s dwell."""
    leg = Leg(task=0, label="task 0 inspect: target 1/1", waypoints_m=np.array(
        [[0.0, y_m, 1.0], [1.0, y_m, 1.0]]), yaw_rad=np.array([0.0, 0.0]), length_m=1.0,
        planning_s=0.0, planner="direct", after=Hold((1.0, y_m, 1.0), 0.0, 0.5))
    return MissionPlan(mission="unit-fleet", inflation_m=0.2, cruise_speed_m_s=0.5,
                       takeoff_alt_m=1.0, start_m=(0.0, y_m, 1.0), start_yaw_rad=0.0, tsp=None,
                       legs=(leg,), land=True, planning_s=0.0, targets_total=1,
                       target_labels=("task 0 inspect: target 1/1",))


def _fleet() -> FleetPlan:
    plans = [_plan(0.0), _plan(2.0)]
    vehicles = tuple(VehiclePlan(k + 1, p, (k,), reference_time_s(p), 0.0)
                     for k, p in enumerate(plans))
    return FleetPlan(mission="unit-fleet", vehicles=vehicles,
                     makespan_s=max(v.duration_s for v in vehicles), min_separation_m=2.0,
                     split=Split(((0,), (1,)), (1.0, 1.0), 1.0, "exact", True),
                     baseline_makespan_s=None, baseline=None, resolutions=(), rule=DEFAULT_RULE,
                     time_margin_s=1.0, planned_legs=2, planning_s=0.0)


def _vehicles() -> list[FakeVehicle]:
    out = []
    for k, y in ((1, 0.0), (2, 2.0)):
        vehicle = FakeVehicle()
        vehicle.mav = mavlink2.MAVLink(None, srcSystem=k, srcComponent=1)
        vehicle.pos = [0.0, y, 0.0]
        out.append(vehicle)
    return out


def _run(sut: FleetExecutor, vehicles: list[FakeVehicle], steps: int, *, wall0: float = 0.0,
         silent: frozenset[int] = frozenset()) -> tuple[float, dict[int, list[float]]]:
    """Step every vehicle 0.05 s (one lockstep clock); ``silent``: indices sending nothing.
    Returns the wall time and each vehicle's reference sample times."""
    wall = wall0
    refs: dict[int, list[float]] = {0: [], 1: []}
    for _ in range(steps):
        wall += 0.05
        for i, vehicle in enumerate(vehicles):
            vehicle.t += 0.05
            if i not in silent:
                for frame in vehicle.telemetry():
                    sut.on_frame(i, frame, wall)
        out = sut.tick(wall)
        for i, vehicle in enumerate(vehicles):
            for frame in vehicle.handle([f for j, f in out if j == i]):
                sut.on_frame(i, frame, wall)
        for i, ref in sut.take_references():
            refs[i].append(ref.t_sim_s)
    return wall, refs


def test_that_every_reference_starts_at_one_common_sim_time() -> None:
    sut, vehicles = FleetExecutor(_fleet()), _vehicles()
    # cf2's link comes 3 s late: cf1 is airborne in offboard long before it, and must hold.
    wall, early = _run(sut, vehicles, 60, silent=frozenset({1}))
    assert sut.executors[0].holding_start, sut.executors[0].progress.events
    assert sut.release_sim_s is None and early == {0: [], 1: []}  # nobody's clock ran
    assert vehicles[0].pos[:2] == pytest.approx([0.0, 0.0])  # holding its first pose
    _, refs = _run(sut, vehicles, 300, wall0=wall)
    assert sut.progress.phase == "completed", sut.to_map()
    release = sut.release_sim_s
    assert release is not None and release > 3.0
    # Each reference begins right at the release: no sample before it, the first within a tick.
    for times in refs.values():
        assert times and min(times) >= release
        assert min(times) - release <= 0.05 + 1e-9
    assert sut.progress.targets_inspected == 2 and sut.progress.targets_total == 2
    status = sut.to_map()
    assert [v["vehicle"] for v in status["vehicles"]] == ["cf1", "cf2"]
    assert status["release_sim_s"] == release
    assert all(f"reference released at t_sim {release:.3f} s" in e.progress.events
               for e in sut.executors)
    assert release >= 3.0 + RELEASE_DELAY_SIM_S  # after cf2 came, with the delay


def test_that_one_vehicles_failure_lands_the_others_and_is_named() -> None:
    sut, vehicles = FleetExecutor(_fleet()), _vehicles()
    wall, _ = _run(sut, vehicles, 60)
    assert sut.release_sim_s is not None  # both released: flying
    vehicles[1].status = mavlink2.MAV_STATE_EMERGENCY  # cf2 reports a crash
    _run(sut, vehicles, 200, wall0=wall)
    assert sut.executors[1].progress.phase == "failed"
    assert sut.executors[0].progress.phase == "aborted", sut.executors[0].progress.events
    assert not vehicles[0].armed and vehicles[0].pos[2] == 0.0  # cf1 was landed
    assert sut.progress.phase == "failed"
    assert sut.progress.failure == "cf2: the vehicle reported a crash"


def test_that_a_fleet_mission_is_refused_by_a_ground_station_of_another_size(
        zenoh_endpoint: str, namespace: str) -> None:
    session = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    path = str(scenario_path("fleet-gap"))
    try:
        single = MissionDaemon(session, Keys(namespace, "cf1"))
        ok, error = single._submit(path)
        assert not ok and single.phase == "idle"
        assert "a fleet mission of 2 vehicles" in str(error)
        assert "one vehicle" in str(error) and "canopy fly" in str(error)
        single.close()
        three = MissionDaemon(session, Keys(namespace, "cf1"),
                              fleet=tuple(Keys(namespace, f"cf{k}") for k in (1, 2, 3)))
        ok, error = three._submit(path)
        assert not ok and "a fleet of 3" in str(error)
        three.close()
        two = MissionDaemon(session, Keys(namespace, "cf1"),
                            fleet=(Keys(namespace, "cf1"), Keys(namespace, "cf2")))
        ok, error = two._submit(path, via="mission")
        assert not ok and "offboard only" in str(error)
        two.close()
    finally:
        session.close()


def test_that_the_fleet_must_begin_with_the_daemons_own_vehicle(zenoh_endpoint: str,
                                                               namespace: str) -> None:
    session = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    try:
        with pytest.raises(ValueError, match="first vehicle"):
            MissionDaemon(session, Keys(namespace, "cf1"),
                          fleet=(Keys(namespace, "cf2"), Keys(namespace, "cf1")))
    finally:
        session.close()



def test_that_the_idle_heartbeat_keeps_pace_with_a_vehicle_that_runs_faster_than_real_time(
        zenoh_endpoint: str, namespace: str) -> None:
    """The GCS-loss failsafe counts sim time: at --speed max a heartbeat paced by the wall clock
    alone (1 s) leaves many sim seconds between heartbeats; the idle daemon paces it by the
    vehicle's sim time too (every 0.5 s of it)."""
    import threading
    import time

    keys = Keys(namespace, "cf1")
    hub = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    vehicle = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
    daemon = MissionDaemon(hub, keys)
    thread = threading.Thread(target=daemon.run, daemon=True)
    sent_sim = [0.0]
    heartbeats: list[float] = []  # the vehicle's sim time when each GCS heartbeat came

    def on_up(sample: object) -> None:
        msg = mavlink2.MAVLink(None).parse_char(sample.payload.to_bytes())  # type: ignore[attr-defined]
        if msg is not None and msg.get_type() == "HEARTBEAT":
            heartbeats.append(sent_sim[0])

    sub = vehicle.declare_subscriber(keys.mavlink_up, on_up)
    down = vehicle.declare_publisher(keys.mavlink_down)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    thread.start()
    try:
        start = time.monotonic()
        while time.monotonic() - start < 1.5:  # 1.5 s of wall, the sim at ~50× real time
            t_ms = round(sent_sim[0] * 1000)
            down.put(bytes(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav)))
            down.put(bytes(mav.local_position_ned_encode(t_ms, 0, 0, 0, 0, 0, 0).pack(mav)))
            time.sleep(0.01)
            sent_sim[0] += 0.5
    finally:
        daemon.stop()
        thread.join(timeout=10)
        sub.undeclare()
        daemon.close()
        vehicle.close()
        hub.close()
    gaps = np.diff(heartbeats)
    assert len(heartbeats) >= 10, heartbeats
    assert float(np.max(gaps)) <= 2.0, heartbeats  # well inside the 5 s failsafe timeout
