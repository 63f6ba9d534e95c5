"""A fleet stack (``canopy up --vehicles N``) on loopback: N autopilots, one world, one lockstep.

The supervisor starts one simulator, an autopilot per vehicle and the ground station on a
private Zenoh endpoint and namespace, with the fleet's MAVLink API links on a free block of
UDP ports (vehicle k on ``base + k − 1``, as PX4 multi-vehicle SITL) and the shared GCS link on
another free port. Each vehicle is flown with pymavlink on its own port, as an outside tool
would. Every wait is bounded; no assertion is on a duration.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"  # before mavutil picks its dialect

from pymavlink import mavutil

from canopy.supervisor import StackConfig, Supervisor
from protocol.codec import decode_vehicle_state
from protocol.frames import yaw_rad_from_quat_xyzw_scalar
from protocol.keys import Keys
from protocol.messages import VehicleState
from protocol.session import (
    ZenohConfig,
    free_loopback_port,
    free_loopback_port_block,
    open_session,
)

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

pytestmark = pytest.mark.system

LOITER = (4 << 16) | (3 << 24)


class Pilot:
    """A pymavlink client (system 245) on ``udpin`` at one vehicle's API port."""

    def __init__(self, port: int, target: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                               source_component=191)
        self.target = target
        self.latest: dict[str, object] = {}
        self.systems: set[int] = set()
        self.acks: list[tuple[int, int]] = []

    def pump(self) -> None:
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            if msg.get_type() == "BAD_DATA":
                continue
            self.systems.add(msg.get_srcSystem())
            self.latest[msg.get_type()] = msg
            if msg.get_type() == "COMMAND_ACK" and msg.get_srcSystem() == self.target:
                self.acks.append((msg.command, msg.result))

    def command(self, command: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.clear()
        self.conn.mav.command_long_send(self.target, 1, command, 0, *p)
        wait_for(lambda: any(c == command for c, _r in self.acks), 10,
                 f"COMMAND_ACK {command} from system {self.target}", self.pump)
        return next(r for c, r in self.acks if c == command)

    def close(self) -> None:
        self.conn.close()


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str,
             every: Callable[[], None] | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if every is not None:
            every()
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def take_off(pilot: Pilot, altitude_m: float = 1.0) -> None:
    """Arm vehicle ``pilot.target`` and climb to ``altitude_m``; wait for the hold there."""
    def ready() -> bool:
        status = pilot.latest.get("SYS_STATUS")
        return status is not None and bool(
            status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)

    wait_for(ready, 30, f"vehicle {pilot.target}'s pre-arm checks", pilot.pump)
    assert pilot.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    nan = float("nan")
    assert pilot.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan,
                         altitude_m) == 0


def hovering(pilot: Pilot) -> bool:
    hb = pilot.latest.get("HEARTBEAT")
    ext = pilot.latest.get("EXTENDED_SYS_STATE")
    lp = pilot.latest.get("LOCAL_POSITION_NED")
    return (hb is not None and hb.custom_mode == LOITER and ext is not None
            and ext.landed_state == 2 and lp is not None and abs(lp.z + 1.0) < 0.1)


class States:
    """The newest ``vehicle/state`` of each vehicle, from a Zenoh client of the stack."""

    def __init__(self, endpoint: str, namespace: str, ids: list[str]) -> None:
        self.session = open_session(ZenohConfig.for_client(endpoint))
        import zenoh

        self.subs = {vid: self.session.declare_subscriber(Keys(namespace, vid).vehicle_state,
                                                          zenoh.handlers.RingChannel(1))
                     for vid in ids}
        self.last: dict[str, VehicleState] = {}

    def newest(self) -> dict[str, VehicleState]:
        for vid, sub in self.subs.items():
            sample = sub.try_recv()
            if sample is not None:
                self.last[vid] = decode_vehicle_state(sample.payload.to_bytes())
        return self.last

    def close(self) -> None:
        for sub in self.subs.values():
            sub.undeclare()
        self.session.close()


@contextmanager
def fleet_stack(endpoint: str, namespace: str, log_dir: Path, n: int,
                **changes: object) -> Iterator[tuple[Supervisor, int, int]]:
    api_base = free_loopback_port_block(n)
    gcs_port = free_loopback_port(socket.SOCK_DGRAM)
    config = dataclasses.replace(StackConfig(
        endpoint=endpoint, namespace=namespace, speed=None, log_dir=log_dir, log_level="info",
        restart=False, controller="pid", vehicles=n,
        extra_args={"ground_station": ("--api-port", str(api_base), "--gcs-port",
                                       str(gcs_port))}), **changes)
    with Supervisor(config) as supervisor:
        assert supervisor.wait_until_alive(60.0), f"fleet did not come up: " \
            f"{supervisor.summary_lines()}"
        yield supervisor, api_base, gcs_port


def test_that_a_fleet_hovers_each_vehicle_on_its_own_port_and_a_stalled_one_is_named(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    starts = ((0.0, 0.0, 0.0), (1.5, 0.0, 90.0))
    with fleet_stack(zenoh_endpoint, namespace, tmp_path / "logs", 2,
                     starts=starts) as (sup, api_base, gcs_port):
        assert set(sup.children) == {"sim_bridge", "onboard@cf1", "onboard@cf2",
                                     "ground_station"}
        pilots = [Pilot(api_base + k, k + 1) for k in range(2)]
        gcs = Pilot(gcs_port, 0)
        states = States(zenoh_endpoint, namespace, ["cf1", "cf2"])
        try:
            for pilot in pilots:
                take_off(pilot)

            def pump_all() -> None:
                for p in (*pilots, gcs):
                    p.pump()

            wait_for(lambda: all(hovering(p) for p in pilots), 60, "both vehicles hovering",
                     pump_all)
            # Each API port carries its own vehicle only; the GCS port carries both.
            assert [p.systems for p in pilots] == [{1}, {2}]
            wait_for(lambda: gcs.systems >= {1, 2}, 10, "both vehicles on the GCS port", gcs.pump)
            # One peer on the GCS port carries both (as behind a MAVLink router), and what the
            # GCS sends back reaches the vehicle it targets, whichever that is.
            assert len(gcs.conn.clients) == 1, gcs.conn.clients  # udpin's senders
            for target in (2, 1):
                gcs.target = target
                assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                   mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
            # Each state stream is its own vehicle's: both 1 m up, at their own start poses.
            wait_for(lambda: len(states.newest()) == 2, 10, "both state streams")
            now = states.newest()
            for vid, (x, y, yaw_deg) in zip(("cf1", "cf2"), starts, strict=True):
                px, py, pz = now[vid].pos_world_m
                assert math.dist((px, py), (x, y)) < 0.15, vid
                assert pz == pytest.approx(1.0, abs=0.15), vid
                yaw = math.degrees(yaw_rad_from_quat_xyzw_scalar(now[vid].quat_world_xyzw))
                assert yaw == pytest.approx(yaw_deg, abs=5.0), vid
                assert now[vid].collision_count == 0

            # Lockstep across the fleet: stop cf2's autopilot and nobody moves on.
            onboard2 = sup.children["onboard@cf2"].process
            assert onboard2 is not None
            os.kill(onboard2.pid, signal.SIGSTOP)
            try:
                def stalled() -> bool:
                    s = states.newest()
                    return s["cf2"].stall_count >= 1

                wait_for(stalled, 20, "cf2's stall to be reported")
                frozen = states.newest()
                time.sleep(0.5)
                later = states.newest()
                assert later["cf1"].step_id == frozen["cf1"].step_id  # cf1 waits for cf2
                assert later["cf1"].stall_count == 0  # the stall is cf2's, not cf1's
                assert later["cf1"].step_id == later["cf2"].step_id
                assert any("cf2" in line and "stalls 1" in line
                           for line in sup.summary_lines())
            finally:
                os.kill(onboard2.pid, signal.SIGCONT)
            resumed_from = states.newest()["cf1"].step_id
            wait_for(lambda: states.newest()["cf1"].step_id > resumed_from + 200, 30,
                     "the fleet to resume")
            pump_all()
            assert all(hovering(p) for p in pilots)
            log = (tmp_path / "logs" / "sim_bridge.log").read_text()
            assert "no motor command from cf2" in log
            assert "no motor command from cf1" not in log
            assert sup.children["onboard@cf2"].restarts == 0
        finally:
            states.close()
            for p in (*pilots, gcs):
                p.close()


def test_that_mavsdk_flies_vehicle_3_of_4_offboard_on_its_port_while_the_others_hover(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    pytest.importorskip("mavsdk")
    import json
    import subprocess
    import sys

    # A row along +x, so that cf3's 1.5 m north leg passes no other vehicle.
    starts = tuple((float(k), 0.0, 0.0) for k in range(4))
    with fleet_stack(zenoh_endpoint, namespace, tmp_path / "logs", 4, starts=starts,
                     speed=1.0) as (sup, api_base, _gcs):
        others = [Pilot(api_base + k, k + 1) for k in (0, 1, 3)]
        states = States(zenoh_endpoint, namespace, ["cf1", "cf2", "cf3", "cf4"])
        try:
            for pilot in others:
                take_off(pilot)

            def pump_others() -> None:
                for p in others:
                    p.pump()

            wait_for(lambda: all(hovering(p) for p in others), 90, "cf1, cf2, cf4 hovering",
                     pump_others)
            proc = subprocess.run(
                [sys.executable, str(Path(__file__).parent / "_mavsdk_scenario.py"),
                 str(api_base + 2)], capture_output=True, text=True, timeout=240,
                stdin=subprocess.DEVNULL, check=False)
            lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
            assert lines, f"no result from the MAVSDK scenario: {proc.stdout[-2000:]}"
            result = json.loads(lines[-1])
            assert result["ok"], result
            assert result["hold_max_pos_err_m"] < 0.05
            pump_others()
            assert all(hovering(p) for p in others)  # the others held all along
            assert [p.systems for p in others] == [{1}, {2}, {4}]
            wait_for(lambda: len(states.newest()) == 4, 10, "every state stream")
            now = states.newest()
            for vid, (x, y, _yaw) in zip(("cf1", "cf2", "cf4"), (starts[0], starts[1],
                                                                  starts[3]), strict=True):
                assert math.dist(now[vid].pos_world_m[:2], (x, y)) < 0.15, vid
            assert all(s.collision_count == 0 for s in now.values())
            assert all(c.restarts == 0 for c in sup.children.values())
        finally:
            states.close()
            for p in others:
                p.close()
