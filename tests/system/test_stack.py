"""The three-process stack on loopback: lockstep across processes, restarts, clean shutdown.

Each test uses its own endpoint and key namespace, with multicast scouting off.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from canopy.recorder import read_flight_log
from canopy.supervisor import StackConfig, Supervisor
from protocol.airframe import CRAZYFLIE_21
from protocol.codec import decode_vehicle_state, encode
from protocol.keys import Keys
from protocol.messages import MotorCommand, VehicleState
from protocol.session import ZenohConfig, open_session

pytestmark = pytest.mark.system

HOVER = CRAZYFLIE_21.hover_rpm


def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        text = (task / "children").read_text().split()
        found.update(int(p) for p in text)
    return found


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except FileNotFoundError:
        return ""


def _wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_that_at_max_speed_the_sim_never_outruns_a_slow_controller(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    delay_s = 0.02
    config = StackConfig(endpoint=zenoh_endpoint, namespace=namespace, speed=None,
                         log_dir=tmp_path, log_level="warning",
                         extra_args={"onboard": ("--answer-delay", str(delay_s))})
    with Supervisor(config) as supervisor:
        assert supervisor.wait_until_alive(30.0)
        watcher = open_session(ZenohConfig.for_client(zenoh_endpoint))
        try:
            sub = watcher.declare_subscriber(Keys(namespace=namespace).vehicle_state)
            first = decode_vehicle_state(sub.recv().payload.to_bytes())
            window_s = 2.0
            time.sleep(window_s)
            seen: list[VehicleState] = []
            while (sample := sub.try_recv()) is not None:
                seen.append(decode_vehicle_state(sample.payload.to_bytes()))
            sub.undeclare()
        finally:
            watcher.close()
    steps = sorted({s.step_id for s in seen if s.step_id > first.step_id})
    assert steps, "no states seen"
    assert steps == list(range(steps[0], steps[-1] + 1)), "the stream skipped a step"
    # With a 20 ms controller the sim can make at most ~one step per 20 ms of wall time,
    # whereas at --speed max it runs thousands of steps per second when answered at once.
    advanced = steps[-1] - first.step_id
    assert advanced <= window_s / delay_s * 1.1 + 5
    assert advanced >= 10
    assert seen[-1].rejected_commands == 0
    assert seen[-1].stall_count == 0


def test_that_a_killed_child_is_restarted_and_sigterm_leaves_no_child(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "canopy", "up", "--zenoh-endpoint", zenoh_endpoint,
           "--namespace", namespace, "--speed", "5", "--log-dir", str(tmp_path),
           "--status-period", "0", "--log-level", "info"]
    supervisor = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT)
    keys = Keys(namespace=namespace)
    all_children: set[int] = set()
    watcher = None
    try:
        _wait_for(lambda: len(_children(supervisor.pid)) == 3, 20, "three children")
        all_children |= _children(supervisor.pid)
        watcher = open_session(ZenohConfig.for_client(zenoh_endpoint))
        sub = watcher.declare_subscriber(keys.vehicle_state)

        def latest_step() -> int:
            last = -1
            while (sample := sub.try_recv()) is not None:
                last = decode_vehicle_state(sample.payload.to_bytes()).step_id
            return last

        _wait_for(lambda: latest_step() > 50, 30, "the loop to run")
        onboard = next(p for p in _children(supervisor.pid) if "-m onboard" in _cmdline(p))
        os.kill(onboard, signal.SIGKILL)
        _wait_for(lambda: not _alive(onboard), 5, "onboard to die")
        killed_at = max(latest_step(), 0)

        def restarted() -> bool:
            kids = _children(supervisor.pid)
            all_children.update(kids)
            return any("-m onboard" in _cmdline(p) and p != onboard for p in kids)

        _wait_for(restarted, 20, "onboard to be restarted")
        _wait_for(lambda: latest_step() > killed_at + 100, 30, "the loop to resume")
        sub.undeclare()
        watcher.close()
        watcher = None
        all_children |= _children(supervisor.pid)
        supervisor.send_signal(signal.SIGTERM)
        output, _ = supervisor.communicate(timeout=30)
    finally:
        if watcher is not None:
            watcher.close()
        if supervisor.poll() is None:
            supervisor.kill()
            supervisor.wait()
    text = output.decode()
    assert supervisor.returncode == 0, text
    assert "restarting" in text
    assert "onboard" in text and "restarts 1" in text
    assert len(all_children) >= 4
    leftovers = [p for p in all_children if _alive(p)]
    assert leftovers == [], f"children still alive after SIGTERM: {leftovers}"


def test_that_two_sim_processes_with_the_same_seed_and_commands_stream_identical_states(
        zenoh_endpoint: str, namespace: str) -> None:
    streams = []
    for run in range(2):
        keys = Keys(namespace=f"{namespace}r{run}")
        session = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
        sub = session.declare_subscriber(keys.vehicle_state)
        pub = session.declare_publisher(keys.vehicle_motors)
        sim = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge", "--zenoh-endpoint", zenoh_endpoint,
             "--listen", "none", "--namespace", keys.namespace, "--speed", "max",
             "--no-free-wheel", "--seed", "11", "--conditions", "breeze",
             "--log-level", "warning"],
            stdin=subprocess.DEVNULL)
        try:
            seen: dict[int, VehicleState] = {}
            while len(seen) < 300:
                state = decode_vehicle_state(sub.recv().payload.to_bytes())
                if state.step_id in seen:
                    continue
                seen[state.step_id] = state
                k = state.step_id
                rpm = HOVER * (1.05 if k < 100 else 0.97)
                rpm4 = (rpm, rpm * 1.001, rpm, rpm * 1.001)  # a little yaw, no roll/pitch
                pub.put(encode(MotorCommand(k, state.t_sim_s, rpm4)))
            streams.append([seen[k] for k in sorted(seen)])
        finally:
            sim.terminate()
            sim.wait(timeout=10)
            sub.undeclare()
            pub.undeclare()
            session.close()
    assert max(s.pos_world_m[2] for s in streams[0]) > 0.2  # it flew
    assert streams[0] == streams[1]


def test_that_kill_9_of_the_supervisor_leaves_no_child_and_frees_the_port(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    flight = tmp_path / "flight"
    cmd = [sys.executable, "-m", "canopy", "up", "--zenoh-endpoint", zenoh_endpoint,
           "--namespace", namespace, "--speed", "5", "--log-dir", str(tmp_path),
           "--status-period", "0", "--log-level", "warning", "--record", str(flight)]
    supervisor = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: len(_children(supervisor.pid)) == 4, 20, "four children")
        _wait_for(lambda: len(list(flight.glob("states-*.parquet"))) >= 2, 30, "a logged flight")
        kids = _children(supervisor.pid)
        os.kill(supervisor.pid, signal.SIGKILL)
        supervisor.wait(timeout=5)
        _wait_for(lambda: not any(_alive(p) for p in kids), 2.0, "every child to exit")
    finally:
        if supervisor.poll() is None:
            supervisor.kill()
            supervisor.wait()
    # the endpoint is free again: a new router can listen on it
    hub = open_session(ZenohConfig(mode="router", listen=(zenoh_endpoint,), connect=()))
    hub.close()
    # and the log is intact: every file on disk whole (written under a temporary name)
    steps = np.asarray(read_flight_log(flight)["states"]["step_id"].to_pylist())
    assert len(steps) > 100 and np.all(np.diff(steps) == 1)
