"""Opening Zenoh sessions from one typed configuration.

The stack's processes meet at one documented endpoint, :data:`DEFAULT_ENDPOINT`
(``tcp/127.0.0.1:7447``). The supervisor (``canopy up``) holds a Zenoh *router* session
listening there; every stack process is a *peer* that connects to it and listens on a
loopback port of its own, so peers learn of each other by gossip and exchange the
lockstep traffic directly (no slower than two peers linked by hand). An outside
tool opens a ``client`` session on the same endpoint to watch ``canopy/cf1/vehicle/state``.

With a :class:`~protocol.security.Security` (``canopy up --secure``) every link is mutual TLS
(``tls/…`` endpoints only, plain TCP refused) and a router or peer session enforces the stack's
access control on what comes in over its links (see :mod:`protocol.security`).

**The lockstep link.** On one host, on the open bus, the simulator and its autopilot also
share a private Zenoh link of their own (:meth:`ZenohConfig.for_lockstep_link`): a Unix socket
with Zenoh's ``lowlatency`` transport (no transmission thread: a put writes to the socket),
which carries only the lockstep's two messages — the state the simulator steps to, the motor
command that answers it. Both are put on the bus as well (every other subscriber sees them as
before); only the lockstep pair reads them from the link. The bus keeps Zenoh's default
transport, the one stock tools use, with its QoS priorities (``lowlatency`` needs QoS off on
every link of its session), so the link is a second session in each of the two processes.
Measured in the README (Performance).

Multicast scouting is off by default (it would let unrelated runs on one host find each
other); tests use their own loopback ports. The link lease is shortened to 1 s so a hung
process is noticed within about a second (the Zenoh default is 10 s).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import socket
import tempfile
from dataclasses import dataclass, field
from typing import Literal

import zenoh

from protocol.security import RELAY_COMMON_NAME, Security, access_control, secure_endpoint

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
LOCKSTEPS = ("link", "bus")
"""Where a stack runs its lockstep (``--lockstep``): ``link``, the private lockstep link
(:meth:`ZenohConfig.for_lockstep_link`, the default), or ``bus``, over the Zenoh bus."""
UNIX_SOCKET_PATH_MAX = 107
"""Longest Unix socket path Linux accepts (``sun_path`` is 108 bytes with its NUL)."""

logger = logging.getLogger(__name__)

Mode = Literal["peer", "client", "router"]


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """Everything needed to open a session.

    Attributes:
        mode: ``peer`` (stack processes), ``router`` (the supervisor's hub) or ``client``
            (outside tools, CLI requests).
        listen: Endpoints to listen on, e.g. ``["tcp/127.0.0.1:7447"]``; ``[]`` for none.
        connect: Endpoints to connect to.
        multicast_scouting: Multicast discovery (off by default: explicit endpoints only).
        gossip_scouting: Learn peers' endpoints through already-open links (on by default).
        lease_ms: Link lease, ms: how long a silent link lives before it is closed.
        retry_period_ms: Initial and maximum reconnect periods, ms.
        connect_timeout_ms: How long a client tries to reach its endpoint before opening
            fails, ms (clients only: a peer keeps retrying in the background).
        security: Mutual TLS and access control (None: the open loopback bus); every
            endpoint must then be ``tls/…``.
        linked_routers: A router linked to other hosts' routers (the stack across hosts):
            it gossips to peers only (its peers' loopback locators mean nothing on another
            host) and, on the secure bus, accepts what the other routers forward (the
            :data:`~protocol.security.RELAY_COMMON_NAME` certificate; each router checked it
            on its own ingress).
        drop_on_congestion: Key expressions whose puts this session sends on with
            congestion control DROP, whatever their publisher asked: the hub across hosts
            sheds the simulator's state streams rather than let a slow link between hosts
            hold up the vehicle's lockstep (the local peers get them on their own links).
        lowlatency: Zenoh's ``lowlatency`` unicast transport (no transmission thread, no QoS
            priorities); only the lockstep link (:meth:`for_lockstep_link`) uses it.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = (LOOPBACK_ANY_PORT,)
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    lease_ms: int = 1000
    retry_period_ms: tuple[int, int] = field(default=(50, 200))
    connect_timeout_ms: int = 5000
    security: Security | None = None
    linked_routers: bool = False
    drop_on_congestion: tuple[str, ...] = ()
    lowlatency: bool = False

    def __post_init__(self) -> None:
        """Validate the endpoint syntax and the numbers."""
        for endpoint in (*self.listen, *self.connect):
            proto, sep, rest = endpoint.partition("/")
            if not sep or not proto or not rest:
                raise ValueError(f"zenoh endpoint {endpoint!r} is not '<proto>/<address>'")
        if self.lease_ms <= 0:
            raise ValueError(f"lease_ms must be > 0, got {self.lease_ms}")
        if self.connect_timeout_ms <= 0:
            raise ValueError(f"connect_timeout_ms must be > 0, got {self.connect_timeout_ms}")
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"mode must be peer, client or router, got {self.mode!r}")
        if self.security is not None:
            plain = [e for e in (*self.listen, *self.connect) if not e.startswith("tls/")]
            if plain:
                raise ValueError(f"a secure session needs tls/ endpoints, got {plain}")
            if self.lowlatency:
                raise ValueError("the lowlatency transport is the open lockstep link's; a "
                                 "secure session carries the lockstep on the bus")

    def secured(self, security: Security | None) -> ZenohConfig:
        """This configuration with ``security`` (its endpoints turned ``tls/``); None: as is."""
        if security is None:
            return self
        return dataclasses.replace(
            self, listen=tuple(secure_endpoint(e) for e in self.listen),
            connect=tuple(secure_endpoint(e) for e in self.connect), security=security)

    @classmethod
    def for_stack(cls, endpoint: str = DEFAULT_ENDPOINT) -> ZenohConfig:
        """A stack process: a peer that connects to the stack's endpoint."""
        return cls(mode="peer", listen=(LOOPBACK_ANY_PORT,), connect=(endpoint,))

    @classmethod
    def for_hub(cls, endpoint: str = DEFAULT_ENDPOINT) -> ZenohConfig:
        """The supervisor's router session that listens on the stack's endpoint."""
        return cls(mode="router", listen=(endpoint,), connect=())

    @classmethod
    def for_lockstep_link(cls, endpoint: str, *, listen: bool) -> ZenohConfig:
        """One end of the lockstep link: the simulator listens on ``endpoint``, the autopilot
        connects to it; ``lowlatency``, no scouting (the link reaches no one else)."""
        ends = ((endpoint,), ()) if listen else ((), (endpoint,))
        return cls(mode="peer", listen=ends[0], connect=ends[1], gossip_scouting=False,
                   lowlatency=True)

    @classmethod
    def for_client(cls, endpoint: str = DEFAULT_ENDPOINT) -> ZenohConfig:
        """An outside tool or CLI request: a client of the stack's endpoint."""
        return cls(mode="client", listen=(), connect=(endpoint,))

    def to_zenoh(self) -> zenoh.Config:
        """Build the ``zenoh.Config``."""
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        cfg.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip_scouting))
        cfg.insert_json5("transport/link/tx/lease", json.dumps(self.lease_ms))
        init_ms, max_ms = self.retry_period_ms
        # The parent of these keys is null in the defaults: insert the whole object.
        retry = {"period_init_ms": init_ms, "period_max_ms": max_ms, "period_increase_factor": 2}
        cfg.insert_json5("connect/retry", json.dumps(retry))
        if self.mode == "client":
            cfg.insert_json5("connect/timeout_ms", json.dumps(self.connect_timeout_ms))
        if self.lowlatency:
            cfg.insert_json5("transport/unicast/lowlatency", "true")
            cfg.insert_json5("transport/unicast/qos/enabled", "false")  # lowlatency needs it off
        if self.drop_on_congestion:
            cfg.insert_json5("qos/network", json.dumps([{
                "key_exprs": list(self.drop_on_congestion), "messages": ["put"],
                "flows": ["egress"], "overwrite": {"congestion_control": "drop"}}]))
        if self.linked_routers:
            cfg.insert_json5("scouting/gossip/target",
                             json.dumps({"router": ["peer"], "peer": ["router", "peer"]}))
        if self.security is not None:
            cfg.insert_json5("transport/link/tls", json.dumps(self.security.identity.tls_config()))
            cfg.insert_json5("transport/link/protocols", json.dumps(["tls"]))
            if self.mode != "client":  # a client links to the router only, which checks it
                relays = (RELAY_COMMON_NAME,) if self.mode == "peer" or self.linked_routers \
                    else ()
                acl = access_control(self.security.namespace, self.security.vehicle_ids, relays)
                cfg.insert_json5("access_control", json.dumps(acl))
        return cfg


def free_loopback_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (TCP by default; ``SOCK_DGRAM`` for UDP).

    For private endpoints of tests and benchmarks, so parallel runs never meet.
    """
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def lockstep_link_endpoint(bus_endpoint: str, namespace: str, vehicle_id: str,
                           directory: str | None = None) -> str:
    """The Unix socket endpoint of one vehicle's lockstep link on this host.

    Named after the bus endpoint, the namespace and the vehicle (two stacks on one host differ
    in at least one, as their hubs cannot share a port) and the user, in ``directory``
    (default ``$XDG_RUNTIME_DIR``, else the temporary folder). Zenoh removes the socket when the
    listener closes and replaces one left behind by a killed process.

    Raises:
        ValueError: the path would be longer than :data:`UNIX_SOCKET_PATH_MAX`.
    """
    folder = directory or os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    tag = hashlib.sha256(f"{bus_endpoint}|{namespace}|{vehicle_id}".encode()).hexdigest()[:16]
    path = os.path.join(folder, f"canopy-lockstep-{os.getuid()}-{tag}.sock")
    if len(path.encode()) > UNIX_SOCKET_PATH_MAX:
        raise ValueError(f"lockstep link socket path {path!r} is longer than "
                         f"{UNIX_SOCKET_PATH_MAX} bytes; set XDG_RUNTIME_DIR to a shorter folder")
    return f"unixsock-stream/{path}"


def free_loopback_port_block(count: int, kind: int = socket.SOCK_DGRAM,
                             tries: int = 100) -> int:
    """The first of ``count`` consecutive ports on 127.0.0.1 that were free a moment ago (UDP
    by default): a fleet's API links, ``base`` … ``base + count − 1``, for tests and benchmarks.

    Raises:
        OSError: no such block found in ``tries`` attempts.
    """
    for _ in range(tries):
        base = free_loopback_port(kind)
        if base + count > 65536:
            continue
        socks: list[socket.socket] = []
        try:
            for port in range(base, base + count):
                sock = socket.socket(socket.AF_INET, kind)
                socks.append(sock)
                sock.bind(("127.0.0.1", port))
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
        return base
    raise OSError(f"no {count} consecutive free loopback ports found in {tries} tries")


def open_session(config: ZenohConfig) -> zenoh.Session:
    """Open a session; close it with ``session.close()`` or a ``with`` block.

    A process with callback subscribers hangs at exit unless its session is closed.
    """
    # A secure session says so at info level: which certificate a process linked as is what an
    # operator checks first when the hub refuses it.
    logger.log(logging.DEBUG if config.security is None else logging.INFO,
               "opening zenoh %s session: listen=%s connect=%s%s", config.mode, config.listen,
               config.connect, "" if config.security is None
               else f" (mutual TLS as {config.security.identity.cert.stem})")
    return zenoh.open(config.to_zenoh())
