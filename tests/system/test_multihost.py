"""The stack across two hosts: the vehicle side and the ground side in two network namespaces.

Each test makes two namespaces joined by a link of its own (:func:`two_hosts`: a random
``10.231.<n>.0/24`` subnet, namespaces ``cnp<random>-veh`` and ``-gnd``, removed afterwards
even on failure), runs ``canopy up --processes sim_bridge,onboard`` in one and ``canopy up
--processes ground_station --zenoh-listen …`` (a router per host, linked over the secure bus)
and the operator's ``canopy mission send`` in the other, and flies the one-target forest
mission of ``test_secure_stack`` across them at ``--speed 2`` (the failsafes' timeouts are
sim time). Skipped, saying why, where namespaces cannot be made (not root, no ``ip``).

The impaired link (20 ms each way, 1 % loss each way): ``tc qdisc … netem`` on both ends
where the kernel has netem; where it has not (this project's CI kernel has no ``sch_netem``,
no ``matchall`` classifier, no iptables/nft), the veth pair is cut in two through a third
namespace ``…-wire`` in which ``_netwire.py`` (a user-space wire on raw packet sockets)
forwards every frame after the delay and drops the given fraction.
"""

from __future__ import annotations

import contextlib
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from canopy.certs import init_certs, issue_client
from ground_station.forest_gen import generate_forest
from protocol.forest import dump_forest

pytestmark = pytest.mark.system

PORT = 7447  # each namespace has its own ports: the documented one is free in both
SPEED = "2"  # the failsafes' timeouts are sim time: 1 s offboard loss is 0.5 s of wall time


# ---------------------------------------------------------------- the two hosts

WIRE = Path(__file__).with_name("_netwire.py")  # netem in user space, see two_hosts


class NamespacesUnavailableError(Exception):
    """Network namespaces cannot be made here (not root, no ``ip``, no veth)."""


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=20)


def _try(*argv: str) -> bool:
    return subprocess.run(list(argv), capture_output=True, timeout=20, check=False).returncode == 0


@dataclass
class Hosts:
    """The two namespaces and their addresses; ``cut``/``mend`` the link from the vehicle end."""

    vehicle_ns: str
    ground_ns: str
    vehicle_ip: str
    ground_ip: str
    vehicle_dev: str
    link: str  # "veth", "netem" or "user-space wire"
    wire_log: Path | None = None
    _owned: list[str] = field(default_factory=list)

    def exec_argv(self, ns: str, argv: list[str]) -> list[str]:
        """``argv`` run inside namespace ``ns``."""
        return ["ip", "netns", "exec", ns, *argv]

    def cut(self) -> None:
        """Take the vehicle end of the link down (no frame passes either way)."""
        _ip("-n", self.vehicle_ns, "link", "set", self.vehicle_dev, "down")

    def mend(self) -> None:
        """Bring it up again."""
        _ip("-n", self.vehicle_ns, "link", "set", self.vehicle_dev, "up")


def _check_root_and_ip() -> None:
    if shutil.which("ip") is None:
        raise NamespacesUnavailableError("the `ip` command (iproute2) is not installed")
    if os.geteuid() != 0:
        raise NamespacesUnavailableError("network namespaces need root (run the test as root)")


def _has_netem(tag: str) -> bool:
    probe = f"{tag}-probe"
    try:
        _ip("netns", "add", probe)
        return _try("ip", "netns", "exec", probe, "tc", "qdisc", "add", "dev", "lo", "root",
                    "netem", "delay", "1ms")
    finally:
        _try("ip", "netns", "del", probe)


@contextlib.contextmanager
def two_hosts(tmp_path: Path, delay_ms: float = 0.0, loss: float = 0.0) -> Iterator[Hosts]:
    """The two namespaces, linked; ``delay_ms`` and ``loss`` (a fraction) each way.

    Raises:
        NamespacesUnavailableError: when they cannot be made (the caller skips).
    """
    _check_root_and_ip()
    tag = f"cnp{uuid.uuid4().hex[:8]}"
    subnet = random.Random().randrange(0, 256)
    hosts = Hosts(vehicle_ns=f"{tag}-veh", ground_ns=f"{tag}-gnd",
                  vehicle_ip=f"10.231.{subnet}.1", ground_ip=f"10.231.{subnet}.2",
                  vehicle_dev=f"{tag[:7]}v", link="veth")
    ground_dev = f"{tag[:7]}g"
    wire: subprocess.Popen[bytes] | None = None
    impaired = delay_ms > 0 or loss > 0
    try:
        for ns in (hosts.vehicle_ns, hosts.ground_ns):
            try:
                _ip("netns", "add", ns)
            except (subprocess.CalledProcessError, OSError) as exc:
                raise NamespacesUnavailableError(f"`ip netns add` failed: {exc}") from None
            hosts._owned.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        netem = impaired and _has_netem(tag)
        if not impaired or netem:
            try:
                _ip("link", "add", hosts.vehicle_dev, "netns", hosts.vehicle_ns, "type", "veth",
                    "peer", "name", ground_dev, "netns", hosts.ground_ns)
            except subprocess.CalledProcessError as exc:
                raise NamespacesUnavailableError(f"no veth pair: {exc.stderr.decode()}") from None
        else:
            wire_ns = f"{tag}-wire"
            _ip("netns", "add", wire_ns)
            hosts._owned.append(wire_ns)
            for ns, dev, twin in ((hosts.vehicle_ns, hosts.vehicle_dev, "wv"),
                                  (hosts.ground_ns, ground_dev, "wg")):
                _ip("link", "add", dev, "netns", ns, "type", "veth", "peer", "name", twin,
                    "netns", wire_ns)
                _ip("-n", wire_ns, "link", "set", twin, "up", "promisc", "on")
                # Raw sockets see frames as sent: checksums not yet filled in, segments not
                # yet cut. Have the kernel do both before the frame leaves the namespace.
                subprocess.run(hosts.exec_argv(ns, [sys.executable, str(WIRE), "--no-offload",
                                                    dev]), check=True, timeout=20)
        for ns, dev, ip in ((hosts.vehicle_ns, hosts.vehicle_dev, hosts.vehicle_ip),
                            (hosts.ground_ns, ground_dev, hosts.ground_ip)):
            _ip("-n", ns, "addr", "add", f"{ip}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            if netem:
                subprocess.run(hosts.exec_argv(ns, [
                    "tc", "qdisc", "add", "dev", dev, "root", "netem", "delay",
                    f"{delay_ms}ms", "loss", f"{loss * 100}%"]), check=True, timeout=20)
        if impaired and netem:
            hosts.link = "netem"
        elif impaired:
            hosts.link = "user-space wire"
            hosts.wire_log = tmp_path / "wire.log"
            with open(hosts.wire_log, "wb") as log:
                wire = subprocess.Popen(hosts.exec_argv(f"{tag}-wire", [
                    sys.executable, str(WIRE), "wv", "wg", "--delay-ms", str(delay_ms),
                    "--loss", str(loss)]), stdout=log, stderr=subprocess.STDOUT)
            deadline = time.monotonic() + 20
            while b"forwarding" not in hosts.wire_log.read_bytes():
                if wire.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the wire did not start: {hosts.wire_log.read_text()}")
                time.sleep(0.05)
        yield hosts
    finally:
        if wire is not None:
            wire.terminate()
            try:
                wire.wait(timeout=5)
            except subprocess.TimeoutExpired:
                wire.kill()
                wire.wait(timeout=5)
        for ns in reversed(hosts._owned):  # deleting a namespace deletes its links too
            _try("ip", "netns", "del", ns)


# ---------------------------------------------------------------- the stack on them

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

    def up(self, side: str, extra: tuple[str, ...] = ()) -> None:
        """Start one side's ``canopy up`` in its namespace (``extra`` options last, winning)."""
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
        argv = [sys.executable, "-m", "canopy", "up", *args, *common, *extra]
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
            except NamespacesUnavailableError as exc:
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
