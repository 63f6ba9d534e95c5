"""The stack across two hosts: the vehicle side and the ground side in two network namespaces.

Each test makes two namespaces joined by a link of its own (a random ``10.231.<n>.0/24``,
removed afterwards; see :mod:`_netns`), runs ``canopy up --processes sim_bridge,onboard`` in
one and ``canopy up --processes ground_station`` (a router per host, linked over the secure
bus) and the operator's ``canopy mission send`` in the other, and flies the one-target
forest mission of ``test_secure_stack`` across them at ``--speed 1`` (a real deployment's
pace is 1; the failsafes' timeouts are in sim time). Skipped where namespaces cannot be made.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from _netns import Hosts, NamespacesUnavailable, two_hosts
from canopy.certs import init_certs, issue_client
from ground_station.forest_gen import generate_forest
from protocol.forest import dump_forest

pytestmark = pytest.mark.system

PORT = 7447  # each namespace has its own ports: the documented one is free in both
SPEED = "2"  # the failsafes' timeouts are sim time: 1 s offboard loss is 0.5 s of wall time


def _write_mission(folder: Path) -> Path:
    """test_secure_stack's one-target mission in a sparse forest."""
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


class TwoHostStack:
    """Both sides' ``canopy up``, their logs, and the operator's commands on the ground side."""

    def __init__(self, hosts: Hosts, tmp_path: Path, namespace: str) -> None:
        self.hosts, self.tmp, self.namespace = hosts, tmp_path, namespace
        self.certs, self.clients = tmp_path / "certs", tmp_path / "clients"
        init_certs(self.certs, ["cf1"], hosts=[hosts.vehicle_ip, hosts.ground_ip])
        issue_client("alice", "operator", self.certs, self.clients)
        self.mission_path = _write_mission(tmp_path)
        self.vehicle_ep = f"tcp/{hosts.vehicle_ip}:{PORT}"
        self.ground_ep = f"tcp/{hosts.ground_ip}:{PORT}"
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def _env(self, side: str) -> dict[str, str]:
        # Each "host" keeps its own state folder, as two machines would.
        return {**os.environ, "XDG_STATE_HOME": str(self.tmp / f"state-{side}"),
                "PYTHONUNBUFFERED": "1"}

    def up(self, side: str) -> None:
        """Start one side's ``canopy up`` in its namespace."""
        common = ["--namespace", self.namespace, "--certs", str(self.certs), "--speed", SPEED,
                  "--conditions", "ideal", "--status-period", "0", "--duration", "300",
                  "--log-dir", str(self.tmp / f"logs-{side}")]
        if side == "vehicle":
            ns = self.hosts.vehicle_ns
            args = ["--processes", "sim_bridge,onboard", "--zenoh-endpoint", self.vehicle_ep,
                    "--forest", str(self.tmp / "forest.toml"), "--spawn", "1", "1", "0",
                    "--controller", "pid"]
        else:
            ns = self.hosts.ground_ns
            args = ["--processes", "ground_station", "--zenoh-endpoint", self.vehicle_ep,
                    "--zenoh-listen", self.ground_ep]
        argv = [sys.executable, "-m", "canopy", "up", *args, *common]
        with open(self.tmp / f"up-{side}.log", "wb") as log:
            self.procs[side] = subprocess.Popen(self.hosts.exec_argv(ns, argv), env=self._env(side),
                                                stdout=log, stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL)

    def log(self, side: str, name: str | None = None) -> str:
        """``canopy up``'s own output (``name`` None) or one child's log, of one side."""
        path = self.tmp / (f"up-{side}.log" if name is None else f"logs-{side}/{name}.log")
        return path.read_text(errors="replace") if path.is_file() else ""

    def wait_for(self, side: str, pattern: str, timeout_s: float, name: str | None = None,
                 since: int = 0) -> str:
        """Block until ``pattern`` (a regex) shows in a log after offset ``since``; the match."""
        deadline = time.monotonic() + timeout_s
        while True:
            found = re.search(pattern, self.log(side, name)[since:])
            if found:
                return found.group(0)
            proc = self.procs.get(side)
            if proc is not None and proc.poll() is not None:
                pytest.fail(f"{side} side exited ({proc.returncode}) before {pattern!r}:\n"
                            f"{self.log(side)[-3000:]}")
            if time.monotonic() > deadline:
                pytest.fail(f"no {pattern!r} in the {side} side's {name or 'canopy up'} log "
                            f"within {timeout_s:.0f} s:\n{self.log(side, name)[-3000:]}")
            time.sleep(0.2)

    def mission(self, op: str, *extra: str, timeout_s: float = 180.0) -> subprocess.Popen[str]:
        """``canopy mission OP`` from the ground side, as the operator ``alice``."""
        argv = [sys.executable, "-m", "canopy", "mission", op, *extra,
                "--zenoh-endpoint", self.ground_ep, "--namespace", self.namespace,
                "--certs", str(self.clients), "--cert", "alice"]
        return subprocess.Popen(self.hosts.exec_argv(self.hosts.ground_ns, argv),
                                env=self._env("ground"), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)

    def send_and_wait(self, timeout_s: float = 180.0) -> tuple[int, str]:
        """Send the mission, wait for its end; (exit code, output)."""
        proc = self.mission("send", str(self.mission_path), "--wait", "--timeout",
                            str(timeout_s))
        out, _ = proc.communicate(timeout=timeout_s + 60)
        return proc.returncode, out

    def stop(self) -> dict[str, int | None]:
        """SIGTERM both sides (ground first); their exit codes."""
        codes: dict[str, int | None] = {}
        for side in ("ground", "vehicle"):
            proc = self.procs.get(side)
            if proc is None:
                continue
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            try:
                codes[side] = proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[side] = proc.wait(timeout=10)
        return codes


Make = Callable[..., TwoHostStack]


@pytest.fixture
def two_host_stack(tmp_path: Path, namespace: str) -> Iterator[Make]:
    """``make(delay_ms=0, loss=0)``: two linked namespaces, both sides up and seeing each other.

    Afterwards both sides are stopped and the namespaces removed, whatever happened.
    """
    with contextlib.ExitStack() as cleanup:
        def make(delay_ms: float = 0.0, loss: float = 0.0) -> TwoHostStack:
            try:
                hosts = cleanup.enter_context(two_hosts(tmp_path, delay_ms=delay_ms, loss=loss))
            except NamespacesUnavailable as exc:
                pytest.skip(f"cannot make network namespaces here: {exc}")
            stack = TwoHostStack(hosts, tmp_path, namespace)
            cleanup.callback(stack.stop)
            stack.up("vehicle")
            stack.up("ground")  # its router keeps trying until the vehicle's listens
            # Each side's supervisor sees the other side's liveliness tokens across the link.
            stack.wait_for("vehicle", r"ground_station \(another host\) is up", 90)
            stack.wait_for("ground", r"onboard \(another host\) is up", 90)
            return stack

        yield make


def test_that_a_mission_flies_with_the_vehicle_and_the_ground_station_on_two_hosts(
        two_host_stack: Make) -> None:
    stack = two_host_stack()
    t0 = time.monotonic()
    code, out = stack.send_and_wait()
    print(f"mission across the link: {time.monotonic() - t0:.1f} s wall")
    assert code == 0 and "completed" in out, out
    onboard = stack.log("vehicle", "onboard")
    assert "offboard loss" not in onboard, onboard[-3000:]
    print(f"link: {stack.hosts.link}")
    codes = stack.stop()
    assert codes == {"ground": 0, "vehicle": 0}, (stack.log("ground"), stack.log("vehicle"))
    # Both routers ran the secure bus: mutual TLS on the link between the hosts.
    assert f"mutual TLS on tls/{stack.hosts.vehicle_ip}:{PORT}" in stack.log("vehicle")
    assert f"mutual TLS on tls/{stack.hosts.ground_ip}:{PORT}" in stack.log("ground")


def test_that_a_mission_flies_over_a_link_with_delay_and_loss_and_a_cut_trips_the_failsafes(
        two_host_stack: Make) -> None:
    stack = two_host_stack(delay_ms=20.0, loss=0.01)
    t0 = time.monotonic()
    code, out = stack.send_and_wait()
    print(f"mission across the impaired link ({stack.hosts.link}): "
          f"{time.monotonic() - t0:.1f} s wall")
    assert code == 0 and "completed" in out, out
    onboard = stack.log("vehicle", "onboard")
    assert "offboard loss" not in onboard, onboard[-3000:]  # the stream survived the loss

    # The link cut mid-leg: the vehicle, alone, does what README "Failure behaviour" says of
    # a lost ground station (offboard loss -> hold, GCS loss -> land), on its own host.
    since = len(onboard)
    waiting = stack.mission("send", str(stack.mission_path), "--wait", "--timeout", "120")
    stack.wait_for("vehicle", r"-> OFFBOARD", 120, name="onboard", since=since)
    stack.hosts.cut()
    hold = stack.wait_for("vehicle", r"mode OFFBOARD -> \w+ \(offboard loss\)", 60,
                          name="onboard", since=since)
    land = stack.wait_for("vehicle", r"mode \w+ -> LAND \([^)]*\)", 60, name="onboard",
                          since=since)
    print("after the cut:", hold, "|", land)
    stack.wait_for("vehicle", r"mode LAND -> STANDBY", 60, name="onboard", since=since)
    stack.hosts.mend()
    # Link back: the routers meet again and the operator hears the mission's end.
    out, _ = waiting.communicate(timeout=180)
    print("the operator's mission send after the cut:", out.strip().splitlines()[-1])
    if stack.hosts.wire_log is not None:
        print("wire:", stack.hosts.wire_log.read_text().splitlines()[-1])
    assert "LOITER" in hold and "GCS link loss" in land, (hold, land)
    assert waiting.returncode == 1 and "mission failed" in out, out
    stack.wait_for("ground", r"onboard \(another host\) is up", 60,
                   since=stack.log("ground").index("onboard (another host) went away"))
