"""Stock MAVLink tools against the whole stack on loopback: pymavlink, MAVSDK, MAVProxy.

Each test starts the three processes with the :class:`Supervisor` on a private Zenoh endpoint
and namespace, with the ground station's UDP gateway on free loopback ports, and talks to the
vehicle exactly as an outside tool would: over UDP through the gateway. Every wait is bounded;
the supervisor stops every child on exit.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"  # before mavutil picks its dialect

from pymavlink import mavutil

from canopy.fuzz import INVALID_FRAME_KINDS, MESSAGE_TYPES, FrameFuzzer, FuzzConfig, run_fuzz
from canopy.supervisor import StackConfig, Supervisor
from onboard.mavlink import signing_key_from_passphrase
from protocol.codec import decode_vehicle_state
from protocol.frames import enu_to_ned
from protocol.keys import Keys
from protocol.session import ZenohConfig, free_loopback_port, open_session
from protocol.state_dir import VehicleStateDir, default_state_dir

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

pytestmark = pytest.mark.system

LOITER = (4 << 16) | (3 << 24)
OFFBOARD = 6 << 16
HERE = Path(__file__).parent


@contextmanager
def _stack(endpoint: str, namespace: str, log_dir: Path, *, speed: float | None,
           onboard_args: tuple[str, ...] = (),
           controller: str = "pid") -> Iterator[tuple[Supervisor, int, int]]:
    api_port, gcs_port = (free_loopback_port(socket.SOCK_DGRAM) for _ in range(2))
    config = StackConfig(
        endpoint=endpoint, namespace=namespace, speed=speed, log_dir=log_dir,
        log_level="info", restart=False, controller=controller,
        extra_args={"ground_station": ("--api-port", str(api_port), "--gcs-port", str(gcs_port)),
                    "onboard": onboard_args})
    with Supervisor(config) as supervisor:
        assert supervisor.wait_until_alive(30.0), "stack did not come up"
        yield supervisor, api_port, gcs_port


class Client:
    """A pymavlink GCS on ``udpin`` that drains its socket every call (mavlink.md §3.3)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                               source_component=191)
        self.latest: dict[str, object] = {}
        self.texts: list[str] = []
        self.acks: list[tuple[int, int]] = []
        self.history: dict[str, list] = {}
        self.record: set[str] = set()

    def close(self) -> None:
        self.conn.close()

    def pump(self) -> None:
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            kind = msg.get_type()
            self.latest[kind] = msg
            if kind == "STATUSTEXT":
                self.texts.append(msg.text)
            elif kind == "COMMAND_ACK":
                self.acks.append((msg.command, msg.result))
            if kind in self.record:
                self.history.setdefault(kind, []).append(msg)

    def wait(self, predicate: Callable[[], bool], timeout_s: float, what: str,
             every: Callable[[], None] | None = None) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.pump()
            if predicate():
                return
            if every is not None:
                every()
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")

    def heartbeat(self):
        return self.latest.get("HEARTBEAT")

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, command, 0, *p)

    def ack_for(self, command: int, timeout_s: float = 5.0) -> int:
        self.acks.clear()
        found: list[int] = []

        def got() -> bool:
            found.extend(r for c, r in self.acks if c == command)
            self.acks.clear()
            return bool(found)

        self.wait(got, timeout_s, f"COMMAND_ACK {command}")
        return found[0]

    def setpoint(self, n: float, e: float, d: float, yaw_rad: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 2552, n, e, d, 0, 0, 0, 0, 0, 0, yaw_rad, 0)

    def position(self) -> tuple[float, float, float]:
        lp = self.latest["LOCAL_POSITION_NED"]
        return (lp.x, lp.y, lp.z)

    def hover_error_m(self) -> float:
        t = self.latest["POSITION_TARGET_LOCAL_NED"]
        return math.dist(self.position(), (t.x, t.y, t.z))

    def arm_and_take_off(self, altitude_m: float = 1.0) -> None:
        self.wait(lambda: self.heartbeat() is not None and "SYS_STATUS" in self.latest, 15,
                  "telemetry")
        self.wait(lambda: self.latest["SYS_STATUS"].onboard_control_sensors_health
                  & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 10, "pre-arm checks")
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert self.ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 0
        nan = float("nan")
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, altitude_m)
        assert self.ack_for(mavlink.MAV_CMD_NAV_TAKEOFF) == 0
        self.wait(lambda: self.heartbeat().custom_mode == LOITER
                  and self.latest["EXTENDED_SYS_STATE"].landed_state == 2
                  and "POSITION_TARGET_LOCAL_NED" in self.latest, 30, "take-off to finish")


# ----------------------------------------------------------------------------- pymavlink


def test_that_a_pymavlink_client_flies_offboard_and_the_loss_failsafe_holds(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    speed = 2.0
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=speed) as (_sup, api_port, _gcs):
        client = Client(api_port)
        try:
            client.wait(lambda: client.heartbeat() is not None, 15, "a heartbeat")
            hb = client.heartbeat()
            assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (2, 12, LOITER, 3)
            client.arm_and_take_off(1.0)
            n, e, d = client.position()
            assert d == pytest.approx(-1.0, abs=0.06)  # 1 m above home (home z ≈ 0.0125)
            # Offboard is refused before any setpoint ...
            client.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
            assert client.ack_for(mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_DENIED
            # ... and accepted once they stream (20 Hz of wall time).
            target = (n + 0.5, e, d)
            last = [0.0]

            def stream() -> None:
                if time.monotonic() - last[0] >= 0.05:
                    last[0] = time.monotonic()
                    client.setpoint(*target, math.pi / 2)

            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                stream()
                time.sleep(0.01)
            client.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
            client.acks.clear()
            client.wait(lambda: (176, 0) in client.acks, 5, "offboard ACK", every=stream)
            client.wait(lambda: client.heartbeat().custom_mode == OFFBOARD, 5, "OFFBOARD",
                        every=stream)
            client.wait(lambda: math.dist(client.position(), target) < 0.05, 20,
                        "the offboard target", every=stream)
            # Stop streaming: after COM_OF_LOSS_T (1 s of sim time) the vehicle holds.
            stopped = time.monotonic()
            client.wait(lambda: client.heartbeat().custom_mode == LOITER, 5, "failsafe HOLD")
            lost_after_s = time.monotonic() - stopped
            assert 0.8 / speed <= lost_after_s <= 3.0
            assert any("offboard lost" in t for t in client.texts)
            time.sleep(1.0)
            client.pump()
            assert math.dist(client.position(), target) < 0.1  # held where it was
            client.command(mavlink.MAV_CMD_NAV_LAND)
            assert client.ack_for(mavlink.MAV_CMD_NAV_LAND) == 0
            client.wait(lambda: not client.heartbeat().base_mode & 128, 30, "landed, disarmed")
        finally:
            client.close()


def test_that_ten_thousand_garbled_frames_leave_onboard_alive_and_hovering(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=2.0) as (sup, api_port, _gcs):
        client = Client(api_port)
        session = None
        try:
            client.arm_and_take_off(1.0)
            onboard_pid = sup.children["onboard"].pid
            time.sleep(1.0)
            client.pump()
            before = client.latest["SYS_STATUS"].errors_comm
            # The generator of `canopy.fuzz` (`make fuzz` sends 10^5 through the UDP gateway):
            # random bytes, truncated and bit-flipped frames, and valid frames of every
            # common.xml message type with random fields and target ids.
            fuzzer = FrameFuzzer(42, targeted=0.0)
            session = open_session(ZenohConfig.for_client(zenoh_endpoint))
            pub = session.declare_publisher(Keys(namespace=namespace).mavlink_up)
            client.record = {"LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED"}
            for _kind, frame in fuzzer.frames(10_000):
                pub.put(frame)
            pub.undeclare()
            errors: list[float] = []
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                client.pump()
                errors.append(client.hover_error_m())
                time.sleep(0.02)
            client.pump()
            status = client.latest["SYS_STATUS"]
            assert sup.children["onboard"].pid == onboard_pid  # never restarted
            assert sup.children["onboard"].restarts == 0
            assert client.heartbeat().custom_mode == LOITER and client.heartbeat().base_mode & 128
            assert max(errors) < 0.05, f"hover error {max(errors):.3f} m"
            invalid = sum(n for kind, n in fuzzer.counts.items() if kind in INVALID_FRAME_KINDS)
            assert len(fuzzer.types_sent) == len(MESSAGE_TYPES)  # every common.xml message
            assert status.errors_comm - before >= invalid  # each invalid frame counted
            print(f"hover error under the fuzz burst: max {max(errors) * 100:.2f} cm, "
                  f"{len(errors)} samples; {fuzzer.counts}; SYS_STATUS errors_comm "
                  f"{status.errors_comm - before} more")
        finally:
            client.close()
            if session is not None:
                session.close()


def test_that_with_signing_ten_thousand_fuzzed_frames_at_the_gateway_are_all_refused(
        tmp_path: Path) -> None:
    """`make fuzz` at 10^4 frames (10^5 there): through the UDP gateway, with invalid
    payloads on every Zenoh key the stack subscribes to, while hovering with signing on."""
    result = run_fuzz(FuzzConfig(frames=10_000, signing=True, zenoh_payloads=300, seed=3,
                                 out=tmp_path / "fuzz"), progress=lambda _line: None)
    print(f"signed fuzz: {result.frames_sent}, {result.message_types_sent} message types, "
          f"hover error max {result.hover_error_max_m} m over {result.hover_samples} states, "
          f"onboard {result.onboard}, gateway {result.gateway}")
    assert result.failures == []
    assert result.message_types_sent == len(MESSAGE_TYPES)
    assert result.onboard["handled"] == result.client_frames  # no fuzzed frame obeyed
    assert result.hover_error_max_m is not None and result.hover_error_max_m < 0.05


def test_that_with_signing_only_correctly_signed_commands_are_obeyed(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_text("canopy test passphrase\n")
    key = signing_key_from_passphrase("canopy test passphrase")
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=1.0,
                onboard_args=("--signing-key-file", str(key_file))) as (_sup, api_port, _gcs):
        client = Client(api_port)
        try:
            # Telemetry flows (signed) to a client without the key.
            client.wait(lambda: client.heartbeat() is not None and "SYS_STATUS" in client.latest,
                        15, "telemetry")
            client.wait(lambda: client.latest["SYS_STATUS"].onboard_control_sensors_health
                        & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 10, "pre-arm checks")
            arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM

            def refused() -> None:
                client.acks.clear()
                client.command(arm, 1)
                time.sleep(2.0)
                client.pump()
                assert not [a for a in client.acks if a[0] == arm]
                assert not client.heartbeat().base_mode & 128

            refused()  # unsigned
            client.conn.setup_signing(signing_key_from_passphrase("wrong"), sign_outgoing=True,
                                      allow_unsigned_callback=lambda _mav, _msg_id: True)
            refused()  # wrongly signed
            client.conn.setup_signing(key, sign_outgoing=True)
            client.command(arm, 1)
            assert client.ack_for(arm) == 0
            client.wait(lambda: client.heartbeat().base_mode & 128, 5, "armed")
            assert client.heartbeat()._signed  # verified with the key
            client.command(arm, 0)
            assert client.ack_for(arm) == 0
            # A new key by SETUP_SIGNING (signed with the current one) over the gateway's
            # loopback link: taken, and kept in the state directory for the next start.
            new_key = signing_key_from_passphrase("rotated passphrase")
            client.texts.clear()
            client.conn.mav.setup_signing_send(1, 1, list(new_key), 0)
            client.conn.setup_signing(new_key, sign_outgoing=True)  # verify with the new key
            client.wait(lambda: "signing on" in client.texts, 5, "signing on")
            old = mavlink.MAVLink(None, srcSystem=245, srcComponent=191)
            old.signing.secret_key, old.signing.sign_outgoing = key, True
            old.signing.link_id, old.signing.timestamp = 3, client.conn.mav.signing.timestamp
            client.acks.clear()
            client.conn.write(old.command_long_encode(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0)
                              .pack(old))
            time.sleep(2.0)
            client.pump()
            assert not [a for a in client.acks if a[0] == arm]  # the old key no longer commands
            assert not client.heartbeat().base_mode & 128
            client.command(arm, 1)
            assert client.ack_for(arm) == 0
            client.command(arm, 0)
            assert client.ack_for(arm) == 0
            kept = VehicleStateDir(default_state_dir(), namespace, "cf1").load_signing()
            assert kept is not None and kept[0] == new_key
        finally:
            client.close()


# ----------------------------------------------------------------------------- MAVSDK


def _mavsdk_scenario(api_port: int, *args: str, timeout_s: float) -> dict:
    """Run ``_mavsdk_scenario.py`` against the stack; its JSON result (printed too)."""
    proc = subprocess.run(
        [sys.executable, str(HERE / "_mavsdk_scenario.py"), str(api_port), *args],
        capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no result from the MAVSDK scenario: {proc.stdout[-2000:]}"
    result = json.loads(lines[-1])
    print(f"MAVSDK scenario {' '.join(args)}: {result}")
    return result


@pytest.mark.parametrize("controller", ["pid", "rl"])
def test_that_mavsdk_arms_takes_off_holds_an_offboard_target_and_lands(
        zenoh_endpoint: str, namespace: str, tmp_path: Path, controller: str) -> None:
    pytest.importorskip("mavsdk")
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=2.0, controller=controller) as (
            sup, api_port, _gcs):
        result = _mavsdk_scenario(api_port, timeout_s=180)
        assert result["ok"], result
        assert result["hold_max_pos_err_m"] < 0.05
        assert result["hold_max_yaw_err_deg"] < 3.0
        assert sup.children["onboard"].restarts == 0
        onboard_log = (tmp_path / "onboard.log").read_text()
        assert "takes over" not in onboard_log  # no runtime-assurance switch to the backup


# ----------------------------------------------------------------------------- MAVProxy


def _mavproxy() -> str:
    exe = Path(sys.executable).with_name("mavproxy.py")
    if exe.exists():
        return str(exe)
    found = shutil.which("mavproxy.py")
    if found is None:
        pytest.skip("MAVProxy not installed (pip install --no-deps mavproxy)")
    return found


def test_that_mavproxy_connects_shows_the_mode_and_downloads_the_parameters(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    mavproxy = _mavproxy()
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=1.0) as (_sup, _api, gcs_port):
        home = tmp_path / "mp-home"
        home.mkdir()
        env = dict(os.environ, HOME=str(home))
        proc = subprocess.run(
            ["timeout", "15", sys.executable, mavproxy, f"--master=udpin:127.0.0.1:{gcs_port}",
             "--non-interactive", "--no-state"],
            capture_output=True, text=True, env=env, cwd=home, timeout=30,
            stdin=subprocess.DEVNULL, check=False)
        out = proc.stdout + proc.stderr
        assert proc.returncode == 124, out[-3000:]  # ran until the timeout
        assert "online system 1" in out, out[-3000:]
        assert "Mode " in out or "LOITER" in out, out[-3000:]
        import re

        match = re.search(r"Received (\d+) parameters", out)
        assert match is not None, out[-3000:]
        assert int(match.group(1)) >= 20


def test_that_mavproxy_arms_and_takes_off_under_pexpect(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    pexpect = pytest.importorskip("pexpect")
    mavproxy = _mavproxy()
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=1.0) as (_sup, api_port, gcs_port):
        home = tmp_path / "mp-home"
        home.mkdir()
        env = dict(os.environ, HOME=str(home))
        child = pexpect.spawn(
            sys.executable, [mavproxy, f"--master=udpin:127.0.0.1:{gcs_port}", "--no-state"],
            env=env, cwd=str(home), encoding="utf-8", timeout=20)
        client = Client(api_port)
        try:
            child.expect("online system 1")
            child.expect(r"Received \d+ parameters")
            client.wait(lambda: client.heartbeat() is not None and "SYS_STATUS" in client.latest
                        and client.latest["SYS_STATUS"].onboard_control_sensors_health
                        & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 10, "pre-arm checks")
            child.sendline("arm throttle")
            child.expect("COMPONENT_ARM_DISARM: ACCEPTED")
            child.sendline("takeoff 1.0")
            child.expect("NAV_TAKEOFF: ACCEPTED")
            client.wait(lambda: client.heartbeat().custom_mode == LOITER
                        and client.latest["EXTENDED_SYS_STATE"].landed_state == 2, 30,
                        "take-off to finish")
            assert client.position()[2] == pytest.approx(-1.0, abs=0.06)
            child.sendline("param show COM_OF_LOSS_T")
            child.expect(r"COM_OF_LOSS_T\s+1\.0")
        finally:
            client.close()
            child.sendline("exit")
            child.close(force=True)


def test_that_mavsdk_flies_position_velocity_and_feed_forward_setpoints_with_the_pid(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    pytest.importorskip("mavsdk")
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=1.0, controller="pid") as (
            sup, api_port, _gcs):
        result = _mavsdk_scenario(api_port, "feed-forward", timeout_s=90)
        assert result["ok"], result
        # set_velocity_ned 0.4 m/s east for 2 s: it went east, at about that speed
        moved_n, moved_e, moved_d = result["velocity_moved_ned_m"]
        assert moved_e > 0.5 and abs(moved_n) < 0.1 and abs(moved_d) < 0.1
        assert result["velocity_ned_m_s"][1] == pytest.approx(0.4, abs=0.08)
        # set_position_velocity_ned along a line, ..._acceleration_ned around a circle
        assert result["line_rms_m"] < 0.05
        assert math.dist(result["line_end"][:3], result["line_end_target"]) < 0.1
        assert result["circle_rms_m"] < 0.05
        assert sup.children["onboard"].restarts == 0


def _circle_on_stack(endpoint: str, namespace: str, log_dir: Path, controller: str,
                     ) -> tuple[dict, list[tuple[float, np.ndarray]]]:
    """Fly the MAVSDK circle on a stack of its own; the script's result and the truth as
    (wall-clock stamp s, position NED m) pairs."""
    keys = Keys(namespace=namespace)
    truth: list[tuple[float, np.ndarray]] = []
    with _stack(endpoint, namespace, log_dir, speed=1.0, controller=controller) as (
            sup, api_port, _gcs):
        session = open_session(ZenohConfig.for_client(endpoint))
        try:
            def on_truth(sample: object) -> None:
                state = decode_vehicle_state(sample.payload.to_bytes())  # type: ignore[attr-defined]
                truth.append((time.monotonic(), enu_to_ned(state.pos_world_m)))

            sub = session.declare_subscriber(keys.vehicle_truth, on_truth)
            result = _mavsdk_scenario(api_port, "circle", *os.environ.get(
                "CANOPY_TEST_CIRCLE", "").split(), timeout_s=150)
            sub.undeclare()
        finally:
            session.close()
        assert sup.children["onboard"].restarts == 0, controller
    return result, truth


def _circle_truth_rmse_m(result: dict, truth: list[tuple[float, np.ndarray]],
                         ) -> tuple[float, int]:
    """RMS distance of the truth to the commanded circle over the laps after the first, m,
    and the number of states it averages."""
    t0, lap_s, r, w = (result[k] for k in ("circle_t0_monotonic_s", "circle_lap_s",
                                           "circle_radius_m", "circle_rate_rad_s"))
    centre = np.asarray(result["circle_centre_ned_m"])
    errors = []
    for stamp, pos_ned in truth:
        t = stamp - t0
        if lap_s <= t <= result["circle_laps"] * lap_s:
            target = centre + np.array([r * math.cos(w * t), r * math.sin(w * t), 0.0])
            errors.append(float(np.linalg.norm(pos_ned - target)))
    return math.sqrt(sum(e * e for e in errors) / len(errors)), len(errors)


def test_that_mavsdk_flies_a_set_position_velocity_circle_within_5_cm_with_either_controller(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    """Issue 11's stock-SDK check: a 0.75 m circle at 0.3 m/s (the scenario's default),
    set_position_velocity_ned at 20 Hz of wall time, --speed 1, paper conditions; the RMS error
    over the second lap from MAVSDK's telemetry and, beside it, from the truth on the bus
    (``CANOPY_TEST_CIRCLE="R V"`` flies another radius, m, and speed, m/s).

    The PID and the RL stack fly side by side, each on its own endpoint, namespace and ports:
    at --speed 1 a stack needs ~20 % of one core here, and the laps take their wall-clock time
    whatever the load, so one after the other would only double the wait."""
    pytest.importorskip("mavsdk")
    stacks = {"pid": (zenoh_endpoint, namespace),
              "rl": (f"tcp/127.0.0.1:{free_loopback_port()}", f"{namespace}rl")}
    with ThreadPoolExecutor(max_workers=len(stacks)) as pool:
        futures = {c: pool.submit(_circle_on_stack, endpoint, ns, tmp_path / c, c)
                   for c, (endpoint, ns) in stacks.items()}
        flown = {c: future.result() for c, future in futures.items()}
    measured = {}
    for controller, (result, truth) in flown.items():
        assert result["ok"], (controller, result)
        truth_rmse_m, states = _circle_truth_rmse_m(result, truth)
        print(f"{controller}: telemetry RMSE {result['telemetry_rmse_m']:.4f} m over "
              f"{result['telemetry_samples']} samples, truth RMSE {truth_rmse_m:.4f} m over "
              f"{states} states")
        if states < 0.95 * result["circle_lap_s"] * 100:
            # The script streams by the wall clock; a stack that fell behind real time (a
            # loaded machine) flies a different experiment, so the bar does not apply to it.
            pytest.skip(f"the {controller} stack kept only "
                        f"{states / (result['circle_lap_s'] * 100):.0%} of real time over the "
                        "lap: the 20 Hz wall-clock circle is not measurable on this load")
        measured[controller] = (result["telemetry_rmse_m"], truth_rmse_m)
    for controller, (telemetry_rmse_m, truth_rmse_m) in measured.items():
        assert telemetry_rmse_m <= 0.05, controller
        assert truth_rmse_m <= 0.05, controller
