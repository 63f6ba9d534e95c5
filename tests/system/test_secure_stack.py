"""``canopy up --secure``: the whole stack over mutual TLS with access control by certificate.

What the secure bus must guarantee, on the real processes: no session without a certificate of
the project CA, no plain TCP, an ``observer`` that receives the vehicle's state but whose motor
commands never reach the simulator, and an ``operator`` that can fly a mission. Each test uses
its own port, namespace and certificate folder (made on first use, as ``canopy up`` does).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from canopy.certs import issue_client
from canopy.cli import main
from canopy.mission_cli import MissionClientError, request
from canopy.recorder import read_flight_log
from canopy.supervisor import StackConfig, Supervisor
from ground_station.forest_gen import generate_forest
from protocol.airframe import CRAZYFLIE_21
from protocol.codec import decode_vehicle_state, encode
from protocol.forest import dump_forest
from protocol.keys import Keys
from protocol.messages import MotorCommand, VehicleState
from protocol.security import Security, TlsIdentity
from protocol.session import ZenohConfig, open_session

pytestmark = pytest.mark.system

FORGED_RPM = (CRAZYFLIE_21.hover_rpm * 1.3,) * 4


def _wait_for_certs(certs: Path, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (certs / "supervisor.pem").is_file():
        assert time.monotonic() < deadline, "canopy up made no certificates"
        time.sleep(0.05)


def _open(endpoint: str, security: Security | None) -> zenoh.Session | None:
    """A client session, or None when the stack refuses it."""
    config = ZenohConfig(mode="client", listen=(), connect=(endpoint,), connect_timeout_ms=1000)
    try:
        return open_session(config if security is None else config.secured(security))
    except zenoh.ZError:
        return None


def _drive(session: zenoh.Session, keys: Keys, duration_s: float) -> list[VehicleState]:
    """Answer every state seen for ``duration_s`` with a forged climb command; return them."""
    sub = session.declare_subscriber(keys.vehicle_state)
    pub = session.declare_publisher(keys.vehicle_motors)
    deadline = time.monotonic() + 5.0
    while not pub.matching_status.matching:  # the sim's subscriber is known: puts are sent
        assert time.monotonic() < deadline, "the sim's motor subscriber is not visible"
        time.sleep(0.02)
    seen: list[VehicleState] = []
    end = time.monotonic() + duration_s
    try:
        while time.monotonic() < end:
            sample = sub.recv()
            state = decode_vehicle_state(sample.payload.to_bytes())
            seen.append(state)
            pub.put(encode(MotorCommand(state.step_id, state.t_sim_s, FORGED_RPM)))
    finally:
        sub.undeclare()
        pub.undeclare()
    return seen


def _moved(before: VehicleState, after: VehicleState) -> bool:
    """Did a motor command other than the disarmed autopilot's reach the sim in between?

    Each one shows: accepted, it spins the motors and lifts the vehicle; arriving after the
    autopilot's answer, the sim counts it as a duplicate (``rejected_commands``).
    """
    return (after.rejected_commands != before.rejected_commands
            or any(r > 0.0 for r in after.motor_rpm)
            or abs(after.pos_world_m[2] - before.pos_world_m[2]) > 0.01)


def test_that_the_secure_stack_refuses_strangers_and_an_observer_cannot_move_the_vehicle(
        tmp_path: Path, zenoh_endpoint: str, namespace: str) -> None:
    certs = tmp_path / "certs"
    keys = Keys(namespace=namespace)
    tls_endpoint = zenoh_endpoint.replace("tcp/", "tls/")
    cmd = [sys.executable, "-m", "canopy", "up", "--secure", "--certs", str(certs),
           "--zenoh-endpoint", zenoh_endpoint, "--namespace", namespace, "--speed", "1",
           "--conditions", "ideal", "--log-dir", str(tmp_path / "logs"), "--status-period", "0",
           "--duration", "120"]
    stack = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT)
    sessions: list[zenoh.Session] = []
    try:
        _wait_for_certs(certs)
        issue_client("eve", "observer", certs, tmp_path / "eve")
        observer = Security(TlsIdentity.from_dir(tmp_path / "eve", "eve"), namespace, ("cf1",))
        autopilot = Security(TlsIdentity.from_dir(certs, "onboard.cf1"), namespace, ("cf1",))
        deadline = time.monotonic() + 30
        while (watcher := _open(tls_endpoint, observer)) is None:
            assert time.monotonic() < deadline, "the secure stack never accepted the observer"
        sessions.append(watcher)

        plain = _open(zenoh_endpoint, None)  # the same port over plain TCP
        anonymous = zenoh.Config.from_json5(json.dumps({  # TLS without a client certificate
            "mode": "client", "connect": {"endpoints": [tls_endpoint], "timeout_ms": 1000},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": {"root_ca_certificate": str(certs / "ca.pem")}}}}))
        try:
            anonymous_session: zenoh.Session | None = zenoh.open(anonymous)
        except zenoh.ZError:
            anonymous_session = None
        assert plain is None and anonymous_session is None

        first = _drive(watcher, keys, 0.5)  # the observer receives vehicle/state...
        forged = _drive(watcher, keys, 2.0)  # ...and answers every state with a climb
        assert first and len(forged) >= 50
        steps = [s.step_id for s in forged]
        assert steps[-1] - steps[0] >= 100  # the lockstep ran on, answered by the autopilot
        assert not _moved(first[-1], forged[-1]), forged[-1]
        assert forged[-1].pos_world_m[2] < 0.05 and forged[-1].stall_count == 0

        # The control: the same commands from the autopilot's certificate do reach the sim.
        insider = _open(tls_endpoint, autopilot)
        assert insider is not None
        sessions.append(insider)
        controlled = _drive(insider, keys, 2.0)
        assert _moved(forged[-1], controlled[-1]), controlled[-1]
    finally:
        for session in sessions:
            session.close()
        stack.send_signal(signal.SIGTERM)
        output, _ = stack.communicate(timeout=30)
    text = output.decode()
    assert stack.returncode == 0, text
    assert f"mutual TLS on {tls_endpoint}" in text


def _write_mission(folder: Path) -> Path:
    target = (2.5, 1.0, 0.8, 0.0)
    forest = generate_forest(5, 8, 6.0, (0.15, 0.2), 1.0, clear_xy_m=[(1.0, 1.0), target[:2]],
                             clear_radius_m=0.9)
    (folder / "forest.toml").write_text(dump_forest(forest))
    (folder / "mission.toml").write_text(f"""
name = "one-target"
forest = "forest.toml"
[start]
position_m = [1.0, 1.0]
[[task]]
kind = "inspect"
dwell_s = 0.5
targets = [{{ position_m = [{target[0]}, {target[1]}, {target[2]}], yaw_deg = {target[3]} }}]
""")
    return folder / "mission.toml"


def test_that_an_operator_flies_a_mission_on_the_secure_stack_and_an_observer_cannot(
        tmp_path: Path, zenoh_endpoint: str, namespace: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    mission = _write_mission(tmp_path)
    certs, clients = tmp_path / "certs", tmp_path / "clients"
    config = StackConfig(endpoint=zenoh_endpoint, namespace=namespace, speed=None,
                         forest=str(tmp_path / "forest.toml"), controller="pid",
                         spawn=(1.0, 1.0, 0.0), log_dir=tmp_path / "logs", log_level="info",
                         record_dir=tmp_path / "flight", secure=True, certs_dir=certs,
                         extra_args={"ground_station": ("--leg-budget", "0.3", "--no-gateway")})
    keys = Keys(namespace=namespace)
    with Supervisor(config) as supervisor:
        assert supervisor.wait_until_alive(30.0)  # every token passed the hub's rules
        issue_client("alice", "operator", certs, clients)
        issue_client("eve", "observer", certs, clients)
        eve = Security(TlsIdentity.from_dir(clients, "eve"), namespace, ("cf1",))
        with pytest.raises(MissionClientError, match="no ground station answered"):
            request(config.bus_endpoint, keys, "submit", timeout_s=1.0, security=eve,
                    path=str(mission))
        code = main(["mission", "send", str(mission), "--wait", "--timeout", "120",
                     "--zenoh-endpoint", zenoh_endpoint, "--namespace", namespace,
                     "--certs", str(clients), "--cert", "alice"])
        time.sleep(1.5)  # let the recorder flush its last chunk
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "accepted" in printed and "completed" in printed
    log = read_flight_log(tmp_path / "flight")  # the recorder received the flight
    assert max(log["truth"]["z_m"].to_pylist()) > 0.6
    assert log["truth"]["z_m"].to_pylist()[-1] < 0.05
    assert max(log["states"]["collision_count"].to_pylist()) == 0
    assert log["setpoints"].num_rows > 10
    onboard_log = (tmp_path / "logs" / "onboard.log").read_text()
    assert "geofence set from the world bounds" in onboard_log  # the world query was answered
