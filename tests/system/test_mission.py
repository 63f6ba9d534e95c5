"""A whole inspection mission through the real stack: CLI request -> plan -> MAVLink -> land.

`canopy up` (the Supervisor, in this process) with the PID controller, a 50-trunk forest and
the flight recorder; the mission goes in through the ground station's queryable exactly as
`canopy mission send` sends it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest

from canopy.mission_cli import request, wait_for_mission
from canopy.recorder import read_flight_log
from canopy.supervisor import StackConfig, Supervisor
from protocol.keys import Keys

pytestmark = pytest.mark.system


def test_that_a_four_target_inspection_completes_without_collision(
        tmp_path: Path, forest_mission: Path, mission_stack: Callable[..., StackConfig],
        zenoh_endpoint: str, namespace: str) -> None:
    mission = forest_mission
    keys = Keys(namespace=namespace)
    with Supervisor(mission_stack()) as supervisor:
        assert supervisor.wait_until_alive(30.0)
        reply = request(zenoh_endpoint, keys, "submit", path=str(mission))
        assert reply["ok"], reply
        status = wait_for_mission(zenoh_endpoint, keys, timeout_s=240, show=False)
        time.sleep(1.5)  # let the recorder flush its last chunk
    assert status["phase"] == "completed", status
    assert status["targets_inspected"] == status["targets_total"] == 4
    log = read_flight_log(tmp_path / "flight")
    states = log["states"]
    assert states.num_rows > 1000
    assert max(states["collision_count"].to_pylist()) == 0
    assert max(states["z_m"].to_pylist()) > 0.7  # it flew
    assert states["z_m"].to_pylist()[-1] < 0.05  # and landed
    kinds = {e["text"] for e in log["events"].to_pylist() if e["kind"] == "armed"}
    assert kinds == {"armed", "disarmed"}
    assert log["setpoints"].num_rows > 100


def test_that_a_bad_mission_file_is_refused_and_nothing_flies(
        tmp_path: Path, forest_mission: Path, mission_stack: Callable[..., StackConfig],
        zenoh_endpoint: str, namespace: str) -> None:
    mission = forest_mission
    bad = tmp_path / "bad.toml"
    bad.write_text(mission.read_text().replace('kind = "inspect"', 'kind = "inspekt"'))
    keys = Keys(namespace=namespace)
    config = mission_stack()
    with Supervisor(config) as supervisor:
        assert supervisor.wait_until_alive(30.0)
        reply = request(zenoh_endpoint, keys, "submit", path=str(bad))
        assert not reply["ok"]
        assert "bad.toml" in reply["error"] and "task[0]" in reply["error"]
        assert "task kind must be one of" in reply["error"]
        status = request(zenoh_endpoint, keys, "status")["status"]
        assert status["phase"] == "idle"
        state = supervisor.latest_state()
        assert state is not None and state.pos_world_m[2] < 0.05


def test_that_an_aborted_mission_holds_then_lands(
        forest_mission: Path, mission_stack: Callable[..., StackConfig],
        zenoh_endpoint: str, namespace: str) -> None:
    mission = forest_mission
    keys = Keys(namespace=namespace)
    with Supervisor(mission_stack()) as supervisor:
        assert supervisor.wait_until_alive(30.0)
        assert request(zenoh_endpoint, keys, "submit", path=str(mission))["ok"]
        deadline = time.monotonic() + 120
        while request(zenoh_endpoint, keys, "status")["status"]["phase"] != "following":
            assert time.monotonic() < deadline, "never reached offboard"
            time.sleep(0.1)
        assert request(zenoh_endpoint, keys, "abort")["ok"]
        status = wait_for_mission(zenoh_endpoint, keys, timeout_s=120, show=False)
        state = supervisor.latest_state()
    assert status["phase"] == "aborted", status
    assert status["targets_inspected"] < 4
    assert state is not None and state.pos_world_m[2] < 0.05 and state.collision_count == 0


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        out |= {int(c) for c in (task / "children").read_text().split()}
    return out


def test_that_a_killed_ground_station_leaves_no_planning_worker_behind(
        forest_mission: Path, mission_stack: Callable[..., StackConfig],
        zenoh_endpoint: str, namespace: str) -> None:
    """kill -9 of the ground station after it planned: its planning pool's processes die with it
    (PR_SET_PDEATHSIG) instead of outliving the stack."""
    import os
    import signal

    mission = forest_mission
    keys = Keys(namespace=namespace)
    config = mission_stack(restart=False)
    with Supervisor(config) as supervisor:
        assert supervisor.wait_until_alive(30.0)
        assert request(zenoh_endpoint, keys, "submit", path=str(mission))["ok"]
        deadline = time.monotonic() + 60
        while request(zenoh_endpoint, keys, "status")["status"]["phase"] == "planning":
            assert time.monotonic() < deadline
            time.sleep(0.2)
        gs = supervisor.children["ground_station"].process
        assert gs is not None
        helpers = _children(gs.pid)
        assert helpers, "the planning worker should still be there"
        os.kill(gs.pid, signal.SIGKILL)
        deadline = time.monotonic() + 5
        while any(Path(f"/proc/{p}").exists() and "zombie" not in
                  Path(f"/proc/{p}/status").read_text().lower() for p in helpers):
            assert time.monotonic() < deadline, f"orphaned: {helpers}"
            time.sleep(0.1)


def test_that_an_idle_ground_station_sends_gcs_heartbeats(zenoh_endpoint: str,
                                                           namespace: str) -> None:
    """Without a mission (e.g. restarted after a kill) the ground station still says it is
    there, at 1 Hz, so the vehicle's GCS-loss failsafe judges the link, not the mission."""
    import subprocess
    import sys

    from pymavlink.dialects.v20 import common as mavlink2

    from protocol.session import ZenohConfig, open_session

    keys = Keys(namespace=namespace)
    hub = open_session(ZenohConfig(mode="router", listen=(zenoh_endpoint,), connect=()))
    try:
        sub = hub.declare_subscriber(keys.mavlink_up)
        gs = subprocess.Popen([sys.executable, "-m", "ground_station", "--zenoh-endpoint",
                               zenoh_endpoint, "--namespace", namespace, "--no-gateway",
                               "--listen", "none", "--log-level", "warning"],
                              stdin=subprocess.DEVNULL)
        try:
            parser = mavlink2.MAVLink(None)
            parser.robust_parsing = True
            beats: list[float] = []
            deadline = time.monotonic() + 30
            while len(beats) < 3:
                assert time.monotonic() < deadline, "no GCS heartbeat from an idle ground station"
                sample = sub.recv()
                for msg in parser.parse_buffer(sample.payload.to_bytes()) or []:
                    if msg.get_type() == "HEARTBEAT" and msg.type == mavlink2.MAV_TYPE_GCS:
                        beats.append(time.monotonic())
            assert gs.poll() is None
        finally:
            gs.terminate()
            gs.wait(timeout=20)
    finally:
        hub.close()
    assert 0.3 < (beats[-1] - beats[0]) / 2 < 3.0  # about 1 Hz (loose: a loaded machine)
