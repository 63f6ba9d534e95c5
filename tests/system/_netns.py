"""Two network namespaces joined by a link, for the two-host tests (needs root and ``ip``).

:func:`two_hosts` makes namespaces ``<tag>-veh`` and ``<tag>-gnd`` on a random
``10.231.<n>.0/24`` subnet and removes them afterwards, even on failure. Plain: one veth
pair. Impaired (delay and loss): ``tc qdisc … netem`` on both ends where the kernel has
netem; where it has not (this project's CI kernel has no ``sch_netem``, no ``matchall``
classifier, no iptables/nft), the pair is cut in two through a third namespace ``<tag>-wire``
in which :mod:`_netwire` (a user-space wire on raw packet sockets) forwards every frame after
the delay and drops the given fraction, each way.
"""

from __future__ import annotations

import contextlib
import random
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

WIRE = Path(__file__).with_name("_netwire.py")


class NamespacesUnavailable(Exception):
    """Network namespaces cannot be made here (not root, no ``ip``, no veth)."""


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=20)


def _try(*argv: str) -> bool:
    return subprocess.run(list(argv), capture_output=True, timeout=20).returncode == 0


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
        raise NamespacesUnavailable("the `ip` command (iproute2) is not installed")
    import os

    if os.geteuid() != 0:
        raise NamespacesUnavailable("network namespaces need root (run the test as root)")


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
        NamespacesUnavailable: when they cannot be made (the caller skips).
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
                raise NamespacesUnavailable(f"`ip netns add` failed: {exc}") from None
            hosts._owned.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        netem = impaired and _has_netem(tag)
        if not impaired or netem:
            try:
                _ip("link", "add", hosts.vehicle_dev, "netns", hosts.vehicle_ns, "type", "veth",
                    "peer", "name", ground_dev, "netns", hosts.ground_ns)
            except subprocess.CalledProcessError as exc:
                raise NamespacesUnavailable(f"no veth pair: {exc.stderr.decode()}") from None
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
