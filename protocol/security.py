"""The secure bus: mutual TLS and access control by certificate Common Name, built in one place.

With ``canopy up --secure`` (and whenever an endpoint is not loopback) every Zenoh link is
TLS with client certificates (mutual TLS, ``transport/link/protocols: ["tls"]``, so a plain
TCP link is refused), all signed by the project CA made by ``canopy certs init``. Each
certificate's Common Name is its *role*:

- ``sim`` (sim_bridge), ``onboard.<vid>`` (one autopilot per vehicle), ``ground``
  (ground_station), ``recorder``, ``supervisor`` (``canopy up``'s hub and its own requests);
- ``observer`` and ``operator`` for outside clients (``canopy certs issue``).

What each role may do (:func:`grants`), keys from :class:`protocol.keys.Keys`:

==========================================  ==================================================
``<ns>/<vid>/vehicle/state``, ``…/truth``   put: ``sim``
``<ns>/<vid>/world``                        declare the queryable and reply: ``sim``; query:
                                            the stack's processes and ``operator``
``<ns>/<vid>/vehicle/motors``, ``…/down``   put: ``onboard.<vid>`` (of that vehicle only)
``<ns>/<vid>/gs/reference``                 put: ``ground``
``<ns>/<vid>/mavlink/up``                   put: ``ground``, ``supervisor``, ``operator``
``<ns>/<vid>/mavlink/local``                put: ``ground`` (the UDP gateway's SETUP_SIGNING)
``<ns>/gs/mission``                         declare the queryable and reply: ``ground``;
                                            query: ``supervisor``, ``operator``
``<ns>/<vid>/alive/<process>``              liveliness token: that process's role only
``<ns>/**``                                 subscribe (data and liveliness): every role
==========================================  ==================================================

Zenoh enforces access control per link, on the messages that cross it (its ACL is an
interceptor on each transport, fixed at session start), and identifies the far end of a link
by its certificate. Zenoh 1.x has known limits here (eclipse-zenoh/zenoh#2137: a router's
ACL does not see traffic that peers exchange over their own direct links; #1562: ACL did not
filter liveliness tokens on the declaring side). So the rules are enforced *on ingress by
every session that holds a listener*:

- the supervisor's router checks every message coming in from its links (outside clients and
  stack peers alike) against the table above;
- each stack process (a peer with a listener of its own, linked directly to the others for
  the lockstep traffic) checks what comes in over each of its links against the same table,
  so a client that opens a peer link straight to the simulator is held to its role there too.
  The one link a peer trusts beyond the table is the one to the router (Common Name
  ``supervisor``): the router forwards only what its own ingress rules let in, on behalf of
  senders the peer cannot see.

Outgoing messages are allowed to every known role (what may *reach* a process is decided by
the receiver); a certificate with an unknown Common Name may open a link but nothing crosses
it. Outside clients (``mode: client``) link only to the router and need no ACL of their own.
"""

from __future__ import annotations

import ipaddress
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.keys import Keys

CA_CERT_FILE = "ca.pem"
CA_KEY_FILE = "ca.key"

ROLE_SIM = "sim"
ROLE_GROUND = "ground"
ROLE_RECORDER = "recorder"
ROLE_SUPERVISOR = "supervisor"
ROLE_OBSERVER = "observer"
ROLE_OPERATOR = "operator"
CLIENT_ROLES = (ROLE_OBSERVER, ROLE_OPERATOR)
"""Roles of the certificates ``canopy certs issue`` signs for outside clients."""

RELAY_COMMON_NAME = ROLE_SUPERVISOR
"""The router's certificate: peers accept what it forwards (it checked it on its ingress)."""

ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
"""Every message kind Zenoh 1.x's access control filters."""
SUBSCRIBE_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")

_CERT_NAME = re.compile(r"^[A-Za-z0-9_\-][A-Za-z0-9_\-.]*$")


def check_cert_name(name: str) -> str:
    """A certificate file's base name: letters, digits, ``_``, ``-`` and inner dots."""
    if not _CERT_NAME.match(name):
        raise ValueError(f"certificate name {name!r} must be letters, digits, '_', '-' or '.' "
                         "(not starting with '.')")
    return name


def onboard_common_name(vehicle_id: str) -> str:
    """The autopilot of one vehicle: ``onboard.<vid>``."""
    return f"onboard.{vehicle_id}"


def client_common_name(role: str) -> str:
    """The Common Name of an outside client's certificate: its role.

    Zenoh matches ``cert_common_names`` exactly (no wildcards; checked with 1.10.2), so every
    client of one role shares the Common Name and the stack's rules never need to know the
    clients' names; the name is kept in the certificate's Organizational Unit.
    """
    if role not in CLIENT_ROLES:
        raise ValueError(f"client role must be one of {', '.join(CLIENT_ROLES)}, got {role!r}")
    return role


PROCESS_ROLES = {"sim_bridge": ROLE_SIM, "ground_station": ROLE_GROUND,
                 "canopy.recorder": ROLE_RECORDER, "recorder": ROLE_RECORDER,
                 "supervisor": ROLE_SUPERVISOR}


def process_common_name(process: str, vehicle_id: str) -> str:
    """The Common Name of a stack process (``sim_bridge``, ``onboard``, ``ground_station``,
    ``canopy.recorder``/``recorder``, ``supervisor``) serving ``vehicle_id``."""
    if process == "onboard":
        return onboard_common_name(vehicle_id)
    try:
        return PROCESS_ROLES[process]
    except KeyError:
        raise ValueError(f"no certificate role for process {process!r}") from None


def stack_common_names(vehicle_ids: Iterable[str]) -> list[str]:
    """Every stack process's Common Name, one autopilot per vehicle."""
    return [ROLE_SIM, *(onboard_common_name(v) for v in vehicle_ids), ROLE_GROUND,
            ROLE_RECORDER, ROLE_SUPERVISOR]


def default_certs_dir() -> Path:
    """``$XDG_STATE_HOME/canopy/certs`` (``~/.local/state/canopy/certs`` when unset)."""
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "canopy" / "certs"


# ---------------------------------------------------------------------------- endpoints

def endpoint_host(endpoint: str) -> str:
    """The host of ``<proto>/<host>:<port>[#…|?…]`` (brackets of an IPv6 address removed)."""
    _proto, _sep, rest = endpoint.partition("/")
    address = re.split(r"[#?]", rest, maxsplit=1)[0]
    if address.startswith("["):
        return address[1:address.find("]")]
    return address.rsplit(":", 1)[0] if ":" in address else address


def is_loopback(endpoint: str) -> bool:
    """True when the endpoint's host is ``localhost`` or a loopback address."""
    host = endpoint_host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def needs_security(endpoints: Iterable[str]) -> bool:
    """Secure mode is on whenever an endpoint is not loopback or already ``tls/``."""
    return any(e.startswith("tls/") or not is_loopback(e) for e in endpoints if e != "none")


def secure_endpoint(endpoint: str) -> str:
    """The TLS form of an endpoint: ``tcp/127.0.0.1:7447`` -> ``tls/127.0.0.1:7447``.

    Raises:
        ValueError: for a protocol other than ``tcp`` or ``tls``.
    """
    proto, _sep, rest = endpoint.partition("/")
    if proto == "tls":
        return endpoint
    if proto != "tcp":
        raise ValueError(f"the secure bus runs over TLS; cannot secure endpoint {endpoint!r}")
    return f"tls/{rest}"


# ---------------------------------------------------------------------------- identity

@dataclass(frozen=True, slots=True)
class TlsIdentity:
    """The certificate material of one session.

    Attributes:
        ca: The project CA's certificate (PEM): every link's far end must be signed by it.
        cert: This session's certificate (PEM), presented both when listening and connecting.
        key: Its private key (PEM).
    """

    ca: Path
    cert: Path
    key: Path

    @classmethod
    def from_dir(cls, certs_dir: Path, name: str) -> TlsIdentity:
        """``DIR/ca.pem``, ``DIR/NAME.pem`` and ``DIR/NAME.key``; each must exist.

        Raises:
            FileNotFoundError: naming the first missing file.
        """
        certs_dir = Path(certs_dir)
        name = check_cert_name(name)
        identity = cls(ca=certs_dir / CA_CERT_FILE, cert=certs_dir / f"{name}.pem",
                       key=certs_dir / f"{name}.key")
        for path in (identity.ca, identity.cert, identity.key):
            if not path.is_file():
                raise FileNotFoundError(f"missing certificate file {path} (make them with "
                                        f"`canopy certs init` or `canopy certs issue`)")
        return identity

    def tls_config(self) -> dict[str, Any]:
        """The ``transport/link/tls`` table: mutual TLS, host names verified."""
        return {"root_ca_certificate": str(self.ca),
                "listen_certificate": str(self.cert), "listen_private_key": str(self.key),
                "connect_certificate": str(self.cert), "connect_private_key": str(self.key),
                "enable_mtls": True, "verify_name_on_connect": True}


# ---------------------------------------------------------------------------- access control

@dataclass(frozen=True, slots=True)
class Grant:
    """Some message kinds on some keys, allowed in from the holders of some Common Names."""

    messages: tuple[str, ...]
    key_exprs: tuple[str, ...]
    common_names: tuple[str, ...]


def grants(namespace: str, vehicle_ids: Sequence[str]) -> list[Grant]:
    """The stack's rules (see the module's table), for one namespace and its vehicles."""
    stack = tuple(stack_common_names(vehicle_ids))
    everyone = (*stack, *CLIENT_ROLES)
    out: list[Grant] = []
    for vid in vehicle_ids:
        keys = Keys(namespace=namespace, vehicle_id=vid)
        onboard = onboard_common_name(vid)
        out += [
            Grant(("put",), (keys.vehicle_state, keys.vehicle_truth), (ROLE_SIM,)),
            Grant(("declare_queryable", "reply"), (keys.world,), (ROLE_SIM,)),
            Grant(("query",), (keys.world,), (*stack, ROLE_OPERATOR)),
            Grant(("put",), (keys.vehicle_motors, keys.mavlink_down), (onboard,)),
            Grant(("put",), (keys.gs_reference,), (ROLE_GROUND,)),
            Grant(("put",), (keys.mavlink_up,), (ROLE_GROUND, ROLE_SUPERVISOR, ROLE_OPERATOR)),
            Grant(("put",), (keys.mavlink_local,), (ROLE_GROUND,)),  # the gateway's SETUP_SIGNING
            Grant(("liveliness_token",), (keys.alive("sim_bridge"),), (ROLE_SIM,)),
            Grant(("liveliness_token",), (keys.alive("onboard"),), (onboard,)),
            Grant(("liveliness_token",), (keys.alive("ground_station"),), (ROLE_GROUND,)),
            Grant(("liveliness_token",), (keys.alive("recorder"),), (ROLE_RECORDER,)),
        ]
    mission = Keys(namespace=namespace).mission
    out += [
        Grant(("declare_queryable", "reply"), (mission,), (ROLE_GROUND,)),
        Grant(("query",), (mission,), (ROLE_SUPERVISOR, ROLE_OPERATOR)),
        Grant(SUBSCRIBE_MESSAGES, (f"{namespace}/**",), everyone),
    ]
    return out


def access_control(namespace: str, vehicle_ids: Sequence[str],
                   relays: Sequence[str] = ()) -> dict[str, Any]:
    """The ``access_control`` table of a session that enforces the stack's rules on ingress.

    Args:
        namespace: Key namespace of the stack.
        vehicle_ids: Its vehicles (one ``onboard.<vid>`` role each).
        relays: Common Names whose links may bring in anything under the namespace: a stack
            peer trusts the router (:data:`RELAY_COMMON_NAME`); the router trusts no one.

    Everything not granted is denied (``default_permission: deny``); outgoing messages under
    the namespace are allowed to every known role.
    """
    every = [*stack_common_names(vehicle_ids), *CLIENT_ROLES]
    subjects = [{"id": f"cn:{cn}", "cert_common_names": [cn]} for cn in every]
    subtree = [f"{namespace}/**"]
    rules: list[dict[str, Any]] = [
        {"id": "egress", "messages": list(ALL_MESSAGES), "flows": ["egress"],
         "permission": "allow", "key_exprs": subtree}]
    policies: list[dict[str, Any]] = [
        {"id": "egress", "rules": ["egress"], "subjects": [s["id"] for s in subjects]}]
    for index, grant in enumerate(grants(namespace, vehicle_ids)):
        rule_id = f"g{index}"
        rules.append({"id": rule_id, "messages": list(grant.messages), "flows": ["ingress"],
                      "permission": "allow", "key_exprs": list(grant.key_exprs)})
        policies.append({"id": rule_id, "rules": [rule_id],
                         "subjects": [f"cn:{cn}" for cn in grant.common_names]})
    if relays:
        rules.append({"id": "relay", "messages": list(ALL_MESSAGES), "flows": ["ingress"],
                      "permission": "allow", "key_exprs": subtree})
        policies.append({"id": "relay", "rules": ["relay"],
                         "subjects": [f"cn:{cn}" for cn in relays]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


@dataclass(frozen=True, slots=True)
class Security:
    """What makes a session secure: its identity, and the stack whose rules it enforces.

    Attributes:
        identity: The session's certificate, key and the CA.
        namespace: Key namespace of the stack (the access control's scope).
        vehicle_ids: The stack's vehicles.
    """

    identity: TlsIdentity
    namespace: str
    vehicle_ids: tuple[str, ...] = ("cf1",)
