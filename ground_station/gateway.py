"""MAVLink UDP gateway: the vehicle's MAVLink stream on the Zenoh bus <-> stock GCS/SDK tools.

Runs inside the ground-station process. Two UDP "udpout" links, as PX4 SITL offers them:

- GCS profile -> ``127.0.0.1:14550`` (QGroundControl, MAVProxy): telemetry is rate-limited on
  the wall clock per message type (``gcs_max_rate_hz``); event-like messages (acks, params,
  status texts, heartbeats, missions, FTP, ...) always pass.
- API profile -> ``127.0.0.1:14540`` (MAVSDK, scripts): every frame, full rate.

Each link is one UDP socket bound to a loopback port — an ephemeral one by default, or a fixed
one (``gcs_local_port`` / ``api_local_port``; PX4 SITL uses 18570 and 14580) so tools can
filter on or connect to a known address; a fixed port that is taken fails the gateway with a
:class:`GatewayPortError` naming it. Frames from
``<ns>/<vid>/mavlink/down`` are sent to the tool's port, and whatever the tool sends back to
that socket is split into single frames and published on ``<ns>/<vid>/mavlink/up`` unchanged
(one frame per sample). Frames are never decoded here beyond their header (magic, length,
message id), so signing passes through untouched.

A fleet (``python -m ground_station --vehicles N``) shares one GCS link: vehicle 1's gateway is
built with the others' keys (``gcs_fleet``), sends every vehicle's downlink to the GCS port from
its one socket (a GCS sees one peer carrying system ids 1 … N, as behind a MAVLink router) and
publishes what the GCS sends on every vehicle's ``mavlink/up`` (each autopilot acts only on
what targets its system id or all; a ``SETUP_SIGNING`` there reaches vehicle 1 only, the
others take it on their API link); the other vehicles' gateways have their API link only.
The GCS rate limit then counts per vehicle and message type.

One exception: ``SETUP_SIGNING`` (which sets the vehicle's signing key) is never published on
``mavlink/up``. When it came from a loopback address on a loopback link, it is tagged with the
host's local-link secret and published on ``mavlink/local``
(:func:`protocol.state_dir.tag_local_frame`), the only place the autopilot takes it from;
from anywhere else (or without a secret) it is dropped, counted and logged
(:func:`route_uplink`).
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import zenoh
from pymavlink.dialects.v20 import common as mavlink

from protocol.keys import Keys
from protocol.px4 import MSG_ID_PROTOCOL_VERSION, frame_msg_id, split_frames
from protocol.state_dir import tag_local_frame

logger = logging.getLogger(__name__)

RECEIVE_BUFFER_BYTES = 1 << 20
"""UDP receive buffer asked for each link's socket, bytes (about 10 000 typical frames)."""


# Messages a GCS must see every copy of (never rate-limited on the GCS link).
EVENT_MESSAGE_IDS = frozenset(
    getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (
        "HEARTBEAT",  # 1 Hz anyway
        "SYS_STATUS",  # 1 Hz
        "PARAM_VALUE",
        "MISSION_ITEM", "MISSION_REQUEST", "MISSION_COUNT", "MISSION_ACK",
        "MISSION_REQUEST_INT", "MISSION_ITEM_INT",
        "COMMAND_ACK",
        "FILE_TRANSFER_PROTOCOL",
        "TIMESYNC",
        "AUTOPILOT_VERSION",
        "HOME_POSITION",
        "MESSAGE_INTERVAL",
        "EXTENDED_SYS_STATE",
        "STATUSTEXT",
    )
) | {MSG_ID_PROTOCOL_VERSION}


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


Route = Literal["up", "local", "refuse"]


def route_uplink(frame: bytes, source_host: str, link_host: str, *,
                 have_secret: bool = True) -> Route:
    """Where a frame a tool sent goes: ``mavlink/up``, ``mavlink/local`` or nowhere.

    Every frame goes ``up`` except ``SETUP_SIGNING``: ``local`` when it came from a loopback
    address to a link bound on loopback and the local-link secret is known, else ``refuse``.

    Args:
        frame: One whole frame (from :func:`split_frames`).
        source_host: The address the datagram came from.
        link_host: The address the gateway's link is bound to.
        have_secret: Whether the gateway holds the host's local-link secret.
    """
    if frame_msg_id(frame) != mavlink.MAVLINK_MSG_ID_SETUP_SIGNING:
        return "up"
    if have_secret and _is_loopback(source_host) and _is_loopback(link_host):
        return "local"
    return "refuse"


@dataclass(frozen=True, slots=True)
class GatewayConfig:
    """Ports and limits of the UDP gateway (loopback by default).

    Attributes:
        host: Where the tools listen (udpin); loopback by default.
        gcs_port: The GCS profile's port (QGroundControl / MAVProxy default 14550).
        api_port: The API profile's port (MAVSDK default 14540).
        gcs_max_rate_hz: Largest rate per telemetry message type on the GCS link, Hz.
        gcs_local_port: The GCS link's own UDP port (None: an ephemeral one).
        api_local_port: The API link's own UDP port (None: an ephemeral one).
        local_link_secret: The host's local-link secret (:mod:`protocol.state_dir`), to tag
            a SETUP_SIGNING from the loopback link (None: every SETUP_SIGNING is refused).
    """

    host: str = "127.0.0.1"
    gcs_port: int | None = 14550
    api_port: int | None = 14540
    gcs_max_rate_hz: float = 10.0
    gcs_local_port: int | None = None
    api_local_port: int | None = None
    local_link_secret: bytes | None = None


class GatewayPortError(OSError):
    """A UDP port the gateway must bind is taken (or cannot be bound); names the port."""


class _Link:
    def __init__(self, name: str, host: str, port: int, max_rate_hz: float | None,
                 local_port: int | None = None) -> None:
        self.name = name
        self.address = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Room for bursts while the relay thread waits for the CPU (the kernel drops what
        # does not fit, uncounted by us; it caps the size at net.core.rmem_max).
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        try:
            self.sock.bind((host, local_port or 0))
        except OSError as exc:
            self.sock.close()
            what = "is already in use (another stack or tool holds it)" \
                if exc.errno == errno.EADDRINUSE else f"cannot be bound ({exc.strerror})"
            raise GatewayPortError(
                exc.errno, f"MAVLink UDP gateway: the {name} link's port udp "
                f"{host}:{local_port} {what}; choose another with --{name}-local-port") from None
        self.sock.setblocking(False)
        self.min_interval_s = None if max_rate_hz is None else 1.0 / max_rate_hz
        self.last_sent_s: dict[tuple[int, int], float] = {}
        self.sent = 0
        self.limited = 0
        self.send_errors = 0

    def send(self, frame: bytes, msgid: int | None, now_s: float, source: int = 0) -> None:
        """Send one frame; ``source``: which vehicle of a shared link it is from."""
        if self.min_interval_s is not None and msgid is not None \
                and msgid not in EVENT_MESSAGE_IDS:
            key = (source, msgid)
            last = self.last_sent_s.get(key)
            if last is not None and now_s - last < self.min_interval_s:
                self.limited += 1
                return
            self.last_sent_s[key] = now_s
        try:
            self.sock.sendto(frame, self.address)
            self.sent += 1
        except OSError:  # nobody listening yet (ECONNREFUSED) or a full buffer: drop
            self.send_errors += 1


class MavlinkUdpGateway:
    """Relays MAVLink frames between the Zenoh bus and UDP tools. Thread-based; call close()."""

    def __init__(self, session: zenoh.Session, keys: Keys,
                 config: GatewayConfig | None = None, *,
                 gcs_fleet: tuple[Keys, ...] = ()) -> None:
        """``gcs_fleet``: the other vehicles of a fleet that share this gateway's GCS link."""
        self.config = config if config is not None else GatewayConfig()
        self._links: list[_Link] = []
        c = self.config
        try:
            if c.gcs_port is not None:
                self._links.append(_Link("gcs", c.host, c.gcs_port, c.gcs_max_rate_hz,
                                         c.gcs_local_port))
            if c.api_port is not None:
                self._links.append(_Link("api", c.host, c.api_port, None, c.api_local_port))
        except GatewayPortError:
            for link in self._links:
                link.sock.close()
            raise
        self._lock = threading.Lock()
        self.datagrams_up = 0
        self.bytes_up = 0
        self.frames_up = 0
        self.bytes_dropped_up = 0
        self.setup_signing_relayed = 0
        self.setup_signing_refused = 0
        self._last_drop_log_s = -1e9
        self._up = session.declare_publisher(keys.mavlink_up)
        self._local = session.declare_publisher(keys.mavlink_local)
        self._down = session.declare_subscriber(keys.mavlink_down, self._on_down)
        gcs = [link for link in self._links if link.name == "gcs"]
        self._fleet_ups = [session.declare_publisher(k.mavlink_up) for k in gcs_fleet] \
            if gcs else []
        self._fleet_downs = [session.declare_subscriber(
            k.mavlink_down, self._fleet_down_handler(gcs[0], i + 1))
            for i, k in enumerate(gcs_fleet)] if gcs else []
        self._stop = threading.Event()
        self._selector = selectors.DefaultSelector()
        for link in self._links:
            self._selector.register(link.sock, selectors.EVENT_READ, link)
        self._thread = threading.Thread(target=self._receive_loop, name="mavlink-udp",
                                        daemon=True)
        self._thread.start()
        logger.info("MAVLink UDP gateway: %s", ", ".join(
            f"{link.name} udp {link.sock.getsockname()[1]} -> {link.address[0]}:"
            f"{link.address[1]}" for link in self._links))

    def _on_down(self, sample: zenoh.Sample) -> None:
        frame = sample.payload.to_bytes()
        msgid = frame_msg_id(frame)
        now = time.monotonic()
        with self._lock:
            for link in self._links:
                link.send(frame, msgid, now)

    def _fleet_down_handler(self, link: _Link, source: int) -> Callable[[zenoh.Sample], None]:
        """The downlink of another vehicle of the fleet: to the shared GCS link only."""
        def on_down(sample: zenoh.Sample) -> None:
            frame = sample.payload.to_bytes()
            now = time.monotonic()
            with self._lock:
                link.send(frame, frame_msg_id(frame), now, source)
        return on_down

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._selector.select(timeout=0.1):
                link: _Link = key.data
                try:
                    datagram, _source = link.sock.recvfrom(65535)
                except (BlockingIOError, ConnectionRefusedError):
                    continue
                except OSError:
                    if self._stop.is_set():
                        return
                    continue
                self.datagrams_up += 1
                self.bytes_up += len(datagram)
                frames, dropped = split_frames(datagram)
                if dropped:
                    self.bytes_dropped_up += dropped
                    now = time.monotonic()
                    if now - self._last_drop_log_s >= 5.0:
                        self._last_drop_log_s = now
                        logger.warning("dropped %d bytes that were not MAVLink frames from %s "
                                       "(%d so far)", dropped, link.name,
                                       self.bytes_dropped_up)
                for frame in frames:
                    self._relay_up(frame, link, str(_source[0]))

    def _relay_up(self, frame: bytes, link: _Link, source_host: str) -> None:
        secret = self.config.local_link_secret
        route = route_uplink(frame, source_host, link.address[0],
                             have_secret=secret is not None)
        shared = link.name == "gcs" and self._fleet_ups
        if route == "up":
            self._up.put(frame)
            if shared:
                for up in self._fleet_ups:
                    up.put(frame)
            self.frames_up += 1
        elif route == "local" and secret is not None:
            # Tagged with this vehicle's secret: on a fleet's shared GCS link it reaches
            # vehicle 1 only (the others take SETUP_SIGNING on their own API link).
            self._local.put(tag_local_frame(secret, frame))
            self.setup_signing_relayed += 1
            logger.warning("relayed a SETUP_SIGNING from %s on the %s link to the vehicle",
                           source_host, link.name)
        else:
            self.setup_signing_refused += 1
            logger.warning("refused a SETUP_SIGNING from %s on the %s link: %s", source_host,
                           link.name, "no local-link secret" if secret is None
                           else "not from a loopback address")

    def stats(self) -> dict[str, int]:
        """Counters: datagrams and bytes in, frames relayed each way, rate-limited and failed
        sends, junk bytes, SETUP_SIGNINGs relayed and refused (``bytes_up`` = the bytes of
        the frames relayed + ``bytes_dropped_up``)."""
        out = {"datagrams_up": self.datagrams_up, "bytes_up": self.bytes_up,
               "frames_up": self.frames_up, "bytes_dropped_up": self.bytes_dropped_up,
               "setup_signing_relayed": self.setup_signing_relayed,
               "setup_signing_refused": self.setup_signing_refused}
        for link in self._links:
            out[f"{link.name}_sent"] = link.sent
            out[f"{link.name}_rate_limited"] = link.limited
            out[f"{link.name}_send_errors"] = link.send_errors
        return out

    def close(self) -> None:
        """Stop the thread, undeclare, close the sockets."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._down.undeclare()
        self._up.undeclare()
        self._local.undeclare()
        for down in self._fleet_downs:
            down.undeclare()
        for up in self._fleet_ups:
            up.undeclare()
        self._selector.close()
        for link in self._links:
            link.sock.close()
