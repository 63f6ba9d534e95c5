"""rmw_zenoh's mapping of ROS 2 onto Zenoh, for the publishers of the stack's ROS view.

What a ROS 2 node on ``rmw_zenoh_cpp`` (Jazzy) expects of a publisher, from its
``docs/design.md`` and ``liveliness_utils.cpp``:

- **data key**: ``<domain_id>/<topic without its leading and trailing '/'>/<DDS type name>/
  <type hash>``, e.g. ``0/cf1/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3…``;
  a subscriber of another domain, type or type definition never matches it;
- **graph**: liveliness tokens under the hermetic prefix ``@ros2_lv``, one per node,
  ``@ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node name>``, and
  one per publisher, ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP/<enclave>/
  <namespace>/<node name>/<topic>/<DDS type>/<hash>/<qos>``, where each name has its ``/``
  replaced by ``%`` (an empty enclave and the root namespace are ``%``), ``<zid>`` is the
  Zenoh session id as Zenoh prints it (lower-case hex) and the ids are decimal counters of
  the process. ``ros2 topic list`` and ``ros2 node list`` read these tokens;
- **QoS** in the token: ``<reliability>:<durability>:<history>,<depth>:<deadline s>,
  <ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>``, each value left empty where it equals
  rmw_zenoh's default (reliable 1, volatile 2, keep-last 1, depth 42, infinite durations,
  automatic liveliness), e.g. ``::,10:,:,:,,`` for reliable, volatile, keep last 10;
- **attachment** on every publication (a sample without one is dropped by the subscriber):
  the sequence number (int64 LE, from 1), the source timestamp (int64 LE, ns since the UNIX
  epoch), the GID length (one byte, 16) and the 16-byte publisher GID;
- **payload**: CDR with its encapsulation header (:mod:`canopy.ros2.messages`).

The publisher GID: rmw_zenoh derives it from the publisher's liveliness key (XXH3-128); here it
is the first 16 bytes of the SHA-256 of the same key — unique per publisher, stable for its
lifetime, which is all a subscriber uses it for (telling publishers apart in the message
info).
"""

from __future__ import annotations

import hashlib
import logging
import struct
import threading
import time
from dataclasses import dataclass

import zenoh

from canopy.ros2.messages import RosType

logger = logging.getLogger(__name__)

ADMIN_SPACE = "@ros2_lv"
NODE = "NN"
PUBLISHER = "MP"

GID_SIZE = 16

# rmw's enumerations (rmw/types.h) and rmw_zenoh's defaults (qos.cpp).
RELIABLE = 1
BEST_EFFORT = 2
TRANSIENT_LOCAL = 1
VOLATILE = 2
KEEP_LAST = 1
KEEP_ALL = 2
DEFAULT_DEPTH = 42


def mangle(name: str) -> str:
    """A ROS name as one key chunk: each ``/`` replaced by ``%`` (``""`` and ``"/"``: ``%``)."""
    return "%" if name in ("", "/") else name.replace("/", "%")


def topic_key(domain_id: int, topic: str, ros_type: RosType) -> str:
    """The data key expression of ``topic`` (see the module docstring)."""
    return f"{domain_id}/{topic.strip('/')}/{ros_type.dds_name}/{ros_type.type_hash}"


@dataclass(frozen=True, slots=True)
class Qos:
    """The QoS a publisher announces in its liveliness token (durations: infinite)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10

    def token(self) -> str:
        """The compact QoS string of the liveliness token (defaults left empty)."""
        def unless_default(value: int, default: int) -> str:
            return "" if value == default else str(value)

        return (f"{unless_default(self.reliability, RELIABLE)}:"
                f"{unless_default(self.durability, VOLATILE)}:"
                f"{unless_default(self.history, KEEP_LAST)},"
                f"{unless_default(self.depth, DEFAULT_DEPTH)}:,:,:,,")


SENSOR_QOS = Qos(depth=10)
"""Pose and odometry: reliable, volatile, keep last 10 (rclcpp's default profile)."""

TF_QOS = Qos(depth=100)
"""``/tf``: reliable, volatile, keep last 100 (tf2_ros's ``DynamicBroadcasterQoS``)."""


@dataclass(frozen=True, slots=True)
class NodeName:
    """Where a node sits in the ROS graph."""

    domain_id: int
    zid: str
    node_id: int
    name: str
    namespace: str = "/"
    enclave: str = ""

    def _prefix(self, entity_id: int, kind: str) -> str:
        return (f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{entity_id}/{kind}/"
                f"{mangle(self.enclave)}/{mangle(self.namespace)}/{mangle(self.name)}")

    def token(self) -> str:
        """The node's liveliness key."""
        return self._prefix(self.node_id, NODE)

    def publisher_token(self, entity_id: int, topic: str, ros_type: RosType, qos: Qos) -> str:
        """The liveliness key of one of its publishers."""
        return (f"{self._prefix(entity_id, PUBLISHER)}/{mangle(topic)}/{ros_type.dds_name}/"
                f"{ros_type.type_hash}/{qos.token()}")


def gid_of(liveliness_key: str) -> bytes:
    """The 16-byte GID of an entity: the first bytes of the SHA-256 of its liveliness key."""
    return hashlib.sha256(liveliness_key.encode()).digest()[:GID_SIZE]


@dataclass(frozen=True, slots=True)
class Attachment:
    """The attachment of one publication (see the module docstring)."""

    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        """33 bytes: int64 LE sequence, int64 LE timestamp, u8 GID length, the GID."""
        if len(self.gid) != GID_SIZE:
            raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(self.gid)}")
        return struct.pack("<qqB", self.sequence_number, self.source_timestamp_ns,
                           GID_SIZE) + self.gid

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        """Parse an attachment.

        Raises:
            ValueError: Shorter than its header, or a GID length that is not 16 / not there.
        """
        if len(data) < 17:
            raise ValueError(f"an attachment has at least 17 bytes, got {len(data)}")
        seq, stamp, size = struct.unpack_from("<qqB", data)
        if size != GID_SIZE or len(data) != 17 + size:
            raise ValueError(f"attachment: GID length {size} in {len(data)} bytes")
        return cls(seq, stamp, bytes(data[17:]))


class RosPublisher:
    """One ROS publisher: its Zenoh publisher, liveliness token and sequence counter."""

    def __init__(self, session: zenoh.Session, node: NodeName, entity_id: int, *, topic: str,
                 ros_type: RosType, qos: Qos) -> None:
        self.topic = topic
        self.ros_type = ros_type
        self.key = topic_key(node.domain_id, topic, ros_type)
        self.liveliness_key = node.publisher_token(entity_id, topic, ros_type, qos)
        self.gid = gid_of(self.liveliness_key)
        self.published = 0
        reliability = zenoh.Reliability.RELIABLE if qos.reliability == RELIABLE \
            else zenoh.Reliability.BEST_EFFORT
        self._publisher = session.declare_publisher(self.key, reliability=reliability)
        self._token = session.liveliness().declare_token(self.liveliness_key)

    def publish(self, cdr: bytes) -> None:
        """Put one CDR payload with its attachment (sequence from 1, wall-clock stamp)."""
        self.published += 1
        attachment = Attachment(self.published, time.time_ns(), self.gid).encode()
        self._publisher.put(cdr, attachment=attachment)

    def close(self) -> None:
        """Withdraw the token, then the publisher."""
        for entity in (self._token, self._publisher):
            try:
                entity.undeclare()
            except zenoh.ZError:
                logger.debug("undeclare failed for %s", self.topic, exc_info=True)


class RosNode:
    """A ROS node made of one Zenoh session: its liveliness token and its publishers.

    The entity ids are one counter per process, as in rmw_zenoh: the node takes the first,
    each publisher the next.
    """

    def __init__(self, session: zenoh.Session, domain_id: int, name: str,
                 namespace: str = "/") -> None:
        if domain_id < 0:
            raise ValueError(f"a ROS domain id is >= 0, got {domain_id}")
        self._session = session
        self._lock = threading.Lock()
        self._next_id = 0
        self.name = NodeName(domain_id, str(session.info.zid()), self._new_id(), name,
                             namespace)
        self._token = session.liveliness().declare_token(self.name.token())
        self.publishers: list[RosPublisher] = []

    def _new_id(self) -> int:
        with self._lock:
            entity_id = self._next_id
            self._next_id += 1
            return entity_id

    def create_publisher(self, topic: str, ros_type: RosType, qos: Qos) -> RosPublisher:
        """Declare a publisher of ``ros_type`` on ``topic`` (an absolute ROS topic name)."""
        if not topic.startswith("/"):
            raise ValueError(f"a topic name here is absolute, got {topic!r}")
        publisher = RosPublisher(self._session, self.name, self._new_id(), topic=topic,
                                 ros_type=ros_type, qos=qos)
        self.publishers.append(publisher)
        logger.info("ROS publisher %s [%s] on %s", topic, ros_type.name, publisher.key)
        return publisher

    def close(self) -> None:
        """Withdraw every publisher, then the node."""
        for publisher in self.publishers:
            publisher.close()
        self.publishers.clear()
        try:
            self._token.undeclare()
        except zenoh.ZError:
            logger.debug("undeclare failed for the node token", exc_info=True)
