"""The secure bus: endpoint rules, the access-control table, and the rules holding on real links.

The live tests build the stack's topology in this process: the hub (a router with the
``supervisor`` certificate), the simulator as a peer with its own TLS listener linked to the
hub, and clients or peers holding other roles' certificates. Every negative check is paired
with a positive control that travels the same path, so a check cannot pass merely because
nothing had time to arrive.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from canopy.certs import init_certs, issue_client
from protocol.keys import Keys
from protocol.security import (
    Security,
    TlsIdentity,
    access_control,
    endpoint_host,
    grants,
    is_loopback,
    needs_security,
    secure_endpoint,
)
from protocol.session import ZenohConfig, free_loopback_port, open_session


@pytest.mark.parametrize(("endpoint", "host", "loopback"), [
    ("tcp/127.0.0.1:7447", "127.0.0.1", True),
    ("tcp/localhost:7447", "localhost", True),
    ("tcp/[::1]:7447", "::1", True),
    ("tcp/127.0.0.2:7447#iface=lo", "127.0.0.2", True),
    ("tcp/10.0.0.5:7447", "10.0.0.5", False),
    ("tcp/[::]:7447", "::", False),
    ("tcp/0.0.0.0:7447", "0.0.0.0", False),
    ("tcp/drone.example:7447", "drone.example", False),
])
def test_that_loopback_is_told_from_the_rest(endpoint: str, host: str, loopback: bool) -> None:
    assert endpoint_host(endpoint) == host
    assert is_loopback(endpoint) is loopback
    assert needs_security([endpoint]) is not loopback


def test_that_tls_endpoints_and_non_loopback_ones_turn_security_on() -> None:
    assert needs_security(["tcp/127.0.0.1:7447", "tls/127.0.0.1:7447"])
    assert not needs_security(["tcp/127.0.0.1:7447", "none"])
    assert secure_endpoint("tcp/127.0.0.1:7447") == "tls/127.0.0.1:7447"
    assert secure_endpoint("tls/127.0.0.1:7447") == "tls/127.0.0.1:7447"
    with pytest.raises(ValueError, match="TLS"):
        secure_endpoint("udp/127.0.0.1:7447")


def test_that_each_vehicles_motors_are_granted_to_its_own_autopilot_only() -> None:
    sut = grants("ns", ["cf1", "cf2"])

    def writers(key: str) -> set[str]:
        return {cn for g in sut if "put" in g.messages and key in g.key_exprs
                for cn in g.common_names}

    assert writers("ns/cf1/vehicle/motors") == {"onboard.cf1"}
    assert writers("ns/cf2/vehicle/motors") == {"onboard.cf2"}
    assert writers("ns/cf1/vehicle/state") == writers("ns/cf1/vehicle/truth") == {"sim"}
    assert writers("ns/cf1/mavlink/down") == {"onboard.cf1"}
    assert writers("ns/cf1/mavlink/up") == {"ground", "supervisor", "operator"}
    assert writers("ns/cf1/gs/reference") == {"ground"}
    everything_observers_may = {m for g in sut if "observer" in g.common_names
                                for m in g.messages}
    assert everything_observers_may == {"declare_subscriber", "declare_liveliness_subscriber",
                                        "liveliness_query"}


def test_that_the_acl_denies_by_default_and_names_every_subject_by_certificate() -> None:
    sut = access_control("ns", ["cf1"], relays=("supervisor",))

    assert sut["enabled"] is True and sut["default_permission"] == "deny"
    assert all(s["cert_common_names"] for s in sut["subjects"])  # no wildcard subject
    ingress = [r for r in sut["rules"] if r["flows"] == ["ingress"]]
    assert all(r["permission"] == "allow" for r in sut["rules"])
    assert {r["id"] for r in ingress} >= {"relay"}
    relay = next(p for p in sut["policies"] if p["id"] == "relay")
    assert relay["subjects"] == ["cn:supervisor"]
    assert "relay" not in {r["id"] for r in access_control("ns", ["cf1"])["rules"]}


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("certs")
    init_certs(folder, ["cf1", "cf2", "cf3"])
    for role in ("observer", "operator"):
        issue_client(role, role, folder, folder)
    return folder


def test_that_a_secure_config_needs_tls_and_carries_the_acl_only_where_it_listens(
        certs: Path) -> None:
    security = Security(TlsIdentity.from_dir(certs, "sim"), "ns", ("cf1",))
    with pytest.raises(ValueError, match="tls/"):
        ZenohConfig(listen=("tcp/127.0.0.1:0",), security=security)

    peer = json.loads(str(ZenohConfig.for_stack().secured(security).to_zenoh()))
    hub = json.loads(str(ZenohConfig.for_hub().secured(security).to_zenoh()))
    client = json.loads(str(ZenohConfig.for_client().secured(security).to_zenoh()))

    assert peer["listen"]["endpoints"] == ["tls/127.0.0.1:0"]
    assert hub["listen"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert client["connect"]["endpoints"] == ["tls/127.0.0.1:7447"]
    for cfg in (peer, hub, client):
        assert cfg["transport"]["link"]["protocols"] == ["tls"]
        assert cfg["transport"]["link"]["tls"]["enable_mtls"] is True
    assert peer["access_control"]["enabled"] and hub["access_control"]["enabled"]
    assert "relay" in {r["id"] for r in peer["access_control"]["rules"]}
    assert "relay" not in {r["id"] for r in hub["access_control"]["rules"]}
    assert client["access_control"]["enabled"] is False


def test_that_a_missing_certificate_file_is_named(certs: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"nobody\.pem"):
        TlsIdentity.from_dir(certs, "nobody")


# ------------------------------------------------------------------------ live links

def _wait_for(predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


class Bus:
    """The hub and a simulator peer on private TLS ports, and helpers to join them.

    The stack has two vehicles, ``cf1`` and ``cf2`` (so ``onboard.cf2`` is a role of it);
    ``onboard.cf3``'s certificate is signed by the same CA but names no vehicle of this stack.
    """

    def __init__(self, certs: Path, namespace: str) -> None:
        self.certs = certs
        self.keys = Keys(namespace=namespace)
        self.hub_endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
        self.sim_endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
        self.sessions: list[zenoh.Session] = []
        self.hub = self._open(ZenohConfig.for_hub(self.hub_endpoint), "supervisor")
        self.sim = self._open(ZenohConfig(listen=(self.sim_endpoint,),
                                          connect=(self.hub_endpoint,)), "sim")
        self.motors: list[bytes] = []
        self.sim.declare_subscriber(self.keys.vehicle_motors,
                                    lambda s: self.motors.append(s.payload.to_bytes()))

    def security(self, name: str) -> Security:
        return Security(TlsIdentity.from_dir(self.certs, name), self.keys.namespace,
                        ("cf1", "cf2"))

    def _open(self, config: ZenohConfig, name: str) -> zenoh.Session:
        session = open_session(config.secured(self.security(name)))
        self.sessions.append(session)
        return session

    def client(self, name: str) -> zenoh.Session:
        """A client of the hub with certificate ``name``."""
        return self._open(ZenohConfig.for_client(self.hub_endpoint), name)

    def direct_peer(self, name: str) -> zenoh.Session:
        """A peer linked straight to the simulator's listener, bypassing the hub."""
        session = self._open(ZenohConfig(listen=(), connect=(self.sim_endpoint,),
                                         gossip_scouting=False), name)
        assert _wait_for(lambda: any(link.auth_identifier == "sim"
                                     for link in session.info.links()))
        return session

    def close(self) -> None:
        for session in reversed(self.sessions):
            session.close()


@pytest.fixture
def bus(certs: Path, namespace: str) -> Iterator[Bus]:
    sut = Bus(certs, namespace)
    try:
        yield sut
    finally:
        sut.close()


def _refused(config: ZenohConfig) -> bool:
    try:
        session = open_session(config)
    except zenoh.ZError:
        return True
    session.close()
    return False


def test_that_a_plain_tcp_client_and_a_client_without_certificate_are_refused(
        bus: Bus, certs: Path) -> None:
    host_port = bus.hub_endpoint.removeprefix("tls/")
    plain = ZenohConfig(mode="client", listen=(), connect=(f"tcp/{host_port}",),
                        connect_timeout_ms=1000)
    tls_config = zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": [bus.hub_endpoint], "timeout_ms": 1000},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": {"root_ca_certificate": str(certs / "ca.pem")}}}}))

    assert _refused(plain)
    try:
        no_cert = zenoh.open(tls_config)
    except zenoh.ZError:
        no_cert = None
    else:
        no_cert.close()
    assert no_cert is None
    assert not _refused(ZenohConfig.for_client(bus.hub_endpoint).secured(bus.security("observer")))


def test_that_a_hub_on_another_address_needs_that_name_in_its_certificate(
        tmp_path: Path, namespace: str) -> None:
    endpoint = f"tls/127.0.0.2:{free_loopback_port()}"  # loopback, but not 127.0.0.1
    init_certs(tmp_path)

    def joins() -> bool:
        hub = open_session(ZenohConfig.for_hub(endpoint).secured(
            Security(TlsIdentity.from_dir(tmp_path, "supervisor"), namespace)))
        try:
            client = ZenohConfig(mode="client", listen=(), connect=(endpoint,),
                                 connect_timeout_ms=1000)
            return not _refused(client.secured(
                Security(TlsIdentity.from_dir(tmp_path, "recorder"), namespace)))
        finally:
            hub.close()

    without = joins()
    init_certs(tmp_path, hosts=["127.0.0.2"])
    assert (without, joins()) == (False, True)


def test_that_only_the_vehicles_autopilot_reaches_the_sims_motor_subscriber(bus: Bus) -> None:
    key = bus.keys.vehicle_motors
    denied = {"observer via hub": bus.client("observer"),
              "operator via hub": bus.client("operator"),
              "cf2's autopilot via hub": bus.client("onboard.cf2"),
              "observer linked to the sim": bus.direct_peer("observer"),
              "cf2's autopilot linked to the sim": bus.direct_peer("onboard.cf2")}
    allowed = {"cf1's autopilot via hub": bus.client("onboard.cf1"),
               "cf1's autopilot linked to the sim": bus.direct_peer("onboard.cf1")}
    publishers = {label: session.declare_publisher(key)
                  for label, session in {**denied, **allowed}.items()}
    stranger = bus.direct_peer("onboard.cf3").declare_publisher(key)
    # Every sender sees the sim's subscriber, so each one really sends its commands.
    assert _wait_for(lambda: all(p.matching_status.matching for p in publishers.values()))

    for label, publisher in publishers.items():
        for _ in range(5):
            publisher.put(label.encode())
    arrived = _wait_for(lambda: len(bus.motors) >= 10)
    time.sleep(0.3)

    got = {m.decode() for m in bus.motors}
    assert arrived, got
    assert got == set(allowed), got
    assert len(bus.motors) == 10
    assert not stranger.matching_status.matching  # a role the stack does not know learns nothing


def test_that_an_observer_receives_state_and_can_do_nothing_else(bus: Bus) -> None:
    keys = bus.keys
    observer = bus.client("observer")
    states: list[bytes] = []
    observer.declare_subscriber(keys.vehicle_state, lambda s: states.append(s.payload.to_bytes()))
    recorder = bus.client("recorder")
    recorded: list[bytes] = []
    recorder.declare_subscriber(keys.vehicle_state,
                                lambda s: recorded.append(s.payload.to_bytes()))
    bus.sim.declare_queryable(keys.world, lambda q: q.reply(keys.world, b"map"))
    operator = bus.client("operator")
    time.sleep(0.3)

    bus.client("observer").put(keys.vehicle_state, b"forged")  # only the sim may put state
    time.sleep(0.2)
    for _ in range(5):
        bus.sim.put(keys.vehicle_state, b"state")
    observer_world = [r for r in observer.get(keys.world, timeout=1.0) if r.ok is not None]
    operator_world = [r for r in operator.get(keys.world, timeout=1.0) if r.ok is not None]

    assert _wait_for(lambda: len(states) >= 5 and len(recorded) >= 5)
    assert states == recorded == [b"state"] * 5
    assert observer_world == []
    assert [r.ok.payload.to_bytes() for r in operator_world if r.ok is not None] == [b"map"]


def test_that_only_the_ground_station_answers_mission_requests(bus: Bus) -> None:
    keys = bus.keys
    ground = bus.client("ground")
    ground.declare_queryable(keys.mission, lambda q: q.reply(keys.mission, b"ground"))
    spoofers = [bus.client("observer"), bus.direct_peer("observer")]  # via hub, straight to sim
    for spoofer in spoofers:
        spoofer.declare_queryable(keys.mission, lambda q: q.reply(keys.mission, b"forged"))
    observer = bus.client("observer")
    operator = bus.client("operator")
    time.sleep(0.3)

    answers = [r.ok.payload.to_bytes() for r in operator.get(keys.mission, timeout=2.0)
               if r.ok is not None]
    observer_answers = [r for r in observer.get(keys.mission, timeout=1.0) if r.ok is not None]

    assert answers == [b"ground"]
    assert observer_answers == []


def _watch_liveliness(session: zenoh.Session, keys: Keys) -> list[str]:
    seen: list[str] = []
    session.liveliness().declare_subscriber(
        keys.alive_all, lambda s: seen.append(Keys.process_of_alive_key(str(s.key_expr))),
        history=True)
    return seen


def test_that_the_hub_takes_liveliness_tokens_only_under_their_owners_key(bus: Bus) -> None:
    keys = bus.keys
    seen = _watch_liveliness(bus.hub, keys)  # what the supervisor watches
    tokens = [bus.client("observer").liveliness().declare_token(keys.alive("ground_station")),
              bus.client("onboard.cf2").liveliness().declare_token(keys.alive("onboard")),
              bus.client("sim").liveliness().declare_token(keys.alive("recorder"))]
    time.sleep(0.5)
    tokens.append(bus.sim.liveliness().declare_token(keys.alive("sim_bridge")))  # the control

    assert _wait_for(lambda: "sim_bridge" in seen)
    time.sleep(0.3)
    assert seen == ["sim_bridge"]
    assert len(tokens) == 4


def test_that_a_peer_takes_liveliness_tokens_only_under_their_owners_key(bus: Bus) -> None:
    keys = bus.keys
    seen = _watch_liveliness(bus.sim, keys)  # over the sim's own direct links
    tokens = [bus.direct_peer("observer").liveliness().declare_token(keys.alive("onboard")),
              bus.direct_peer("onboard.cf2").liveliness().declare_token(keys.alive("recorder"))]
    time.sleep(0.5)
    tokens.append(bus.direct_peer("ground").liveliness().declare_token(
        keys.alive("ground_station")))  # the control

    assert _wait_for(lambda: "ground_station" in seen)
    time.sleep(0.3)
    assert seen == ["ground_station"]
    assert len(tokens) == 3
