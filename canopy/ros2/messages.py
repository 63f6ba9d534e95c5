"""The ROS 2 messages of the stack's ROS view: their type descriptions, RIHS01 hashes and CDR.

Three message types go out (``geometry_msgs/msg/PoseStamped``, ``nav_msgs/msg/Odometry``,
``tf2_msgs/msg/TFMessage``); each is described here field by field, exactly as ROS 2 Jazzy's
interface files declare them (``rosidl`` turns them into the same descriptions), together with
every type they nest. From those descriptions:

- the **type hash** (REP-2011, version ``RIHS01``): SHA-256 over the JSON of the type's
  description and of every type it references, sorted by name, each field written as
  ``{"name", "type": {"type_id", "capacity", "string_capacity", "nested_type_name"}}`` (no
  default values), with ``json.dumps`` separators ``", "`` and ``": "``; written
  ``RIHS01_<64 hex digits>``. rmw_zenoh puts it in every key expression, so a subscriber whose
  hash differs never matches;
- the **DDS type name** (``geometry_msgs::msg::dds_::PoseStamped_``), rmw_zenoh's second
  naming part;
- the **CDR payload**: little-endian plain CDR (XCDR1) after the 4-byte encapsulation header
  ``00 01 00 00``; every primitive aligned to its size counted from the end of that header;
  a string is its ``uint32`` length including the NUL, the bytes and the NUL; a sequence its
  ``uint32`` count and the elements; a fixed array only the elements.

Units and frames are the caller's; the builders below take SI units (m, rad, m/s, rad/s) and
quaternions ``(x, y, z, w)``. Stamps are integer nanoseconds, split into
``builtin_interfaces/Time`` ``{sec: int32, nanosec: uint32}``.
"""

from __future__ import annotations

import hashlib
import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

# ----------------------------------------------------------------- type descriptions
# type_description_interfaces/msg/FieldType: the ids this module needs.
NESTED_TYPE = 1
INT32 = 6
UINT32 = 7
DOUBLE = 11
STRING = 17
_ARRAY = 48
"""Added to an element type id for a fixed-size array."""
_UNBOUNDED_SEQUENCE = 144
"""Added to an element type id for an unbounded sequence."""

NS_PER_S = 1_000_000_000


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a type description (``type_description_interfaces/msg/Field``)."""

    name: str
    type_id: int
    capacity: int = 0
    string_capacity: int = 0
    nested_type_name: str = ""

    def description(self) -> dict[str, Any]:
        """The field as REP-2011 hashes it (no default value)."""
        return {"name": self.name, "type": {
            "type_id": self.type_id, "capacity": self.capacity,
            "string_capacity": self.string_capacity,
            "nested_type_name": self.nested_type_name}}


def _nested(name: str, type_name: str) -> Field:
    return Field(name, NESTED_TYPE, nested_type_name=type_name)


def _doubles(*names: str) -> tuple[Field, ...]:
    return tuple(Field(n, DOUBLE) for n in names)


TIME = "builtin_interfaces/msg/Time"
HEADER = "std_msgs/msg/Header"
POINT = "geometry_msgs/msg/Point"
QUATERNION = "geometry_msgs/msg/Quaternion"
VECTOR3 = "geometry_msgs/msg/Vector3"
POSE = "geometry_msgs/msg/Pose"
TWIST = "geometry_msgs/msg/Twist"
TRANSFORM = "geometry_msgs/msg/Transform"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovariance"
TWIST_WITH_COVARIANCE = "geometry_msgs/msg/TwistWithCovariance"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

TYPE_FIELDS: dict[str, tuple[Field, ...]] = {
    TIME: (Field("sec", INT32), Field("nanosec", UINT32)),
    HEADER: (_nested("stamp", TIME), Field("frame_id", STRING)),
    POINT: _doubles("x", "y", "z"),
    QUATERNION: _doubles("x", "y", "z", "w"),
    VECTOR3: _doubles("x", "y", "z"),
    POSE: (_nested("position", POINT), _nested("orientation", QUATERNION)),
    TWIST: (_nested("linear", VECTOR3), _nested("angular", VECTOR3)),
    TRANSFORM: (_nested("translation", VECTOR3), _nested("rotation", QUATERNION)),
    POSE_WITH_COVARIANCE: (_nested("pose", POSE),
                           Field("covariance", DOUBLE + _ARRAY, capacity=36)),
    TWIST_WITH_COVARIANCE: (_nested("twist", TWIST),
                            Field("covariance", DOUBLE + _ARRAY, capacity=36)),
    TRANSFORM_STAMPED: (_nested("header", HEADER), Field("child_frame_id", STRING),
                        _nested("transform", TRANSFORM)),
    POSE_STAMPED: (_nested("header", HEADER), _nested("pose", POSE)),
    ODOMETRY: (_nested("header", HEADER), Field("child_frame_id", STRING),
               _nested("pose", POSE_WITH_COVARIANCE), _nested("twist", TWIST_WITH_COVARIANCE)),
    TF_MESSAGE: (Field("transforms", NESTED_TYPE + _UNBOUNDED_SEQUENCE,
                       nested_type_name=TRANSFORM_STAMPED),),
}
"""Every type of the view and every type it nests, field by field (ROS 2 Jazzy)."""


def _referenced(type_name: str) -> list[str]:
    """The names of every type ``type_name`` nests, directly or not, sorted."""
    seen: set[str] = set()
    stack = [f.nested_type_name for f in TYPE_FIELDS[type_name] if f.nested_type_name]
    while stack:
        name = stack.pop()
        if name not in seen:
            seen.add(name)
            stack += [f.nested_type_name for f in TYPE_FIELDS[name] if f.nested_type_name]
    return sorted(seen)


def type_description(type_name: str) -> dict[str, Any]:
    """``type_description_interfaces/msg/TypeDescription`` of a type, as REP-2011 hashes it."""
    def one(name: str) -> dict[str, Any]:
        return {"type_name": name, "fields": [f.description() for f in TYPE_FIELDS[name]]}

    return {"type_description": one(type_name),
            "referenced_type_descriptions": [one(n) for n in _referenced(type_name)]}


def rihs01(type_name: str) -> str:
    """The RIHS01 type hash of ``type_name`` (REP-2011), ``RIHS01_<hex>``.

    Raises:
        KeyError: ``type_name`` is not one of :data:`TYPE_FIELDS`.
    """
    text = json.dumps(type_description(type_name), ensure_ascii=True, allow_nan=False,
                      separators=(", ", ": "), sort_keys=False)
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def dds_type_name(type_name: str) -> str:
    """The DDS name of a ROS type: ``pkg/msg/Name`` → ``pkg::msg::dds_::Name_``."""
    package, kind, name = type_name.split("/")
    return f"{package}::{kind}::dds_::{name}_"


@dataclass(frozen=True, slots=True)
class RosType:
    """A published message type: its ROS name, DDS name and RIHS01 hash."""

    name: str
    dds_name: str
    type_hash: str

    @classmethod
    def of(cls, type_name: str) -> RosType:
        """The type ``type_name`` of :data:`TYPE_FIELDS`, with its names and hash."""
        return cls(type_name, dds_type_name(type_name), rihs01(type_name))


POSE_STAMPED_TYPE = RosType.of(POSE_STAMPED)
ODOMETRY_TYPE = RosType.of(ODOMETRY)
TF_MESSAGE_TYPE = RosType.of(TF_MESSAGE)


# ----------------------------------------------------------------- CDR
CDR_LE_HEADER = b"\x00\x01\x00\x00"
"""Encapsulation header of a little-endian plain-CDR payload (``CDR_LE``, options 0)."""


class CdrWriter:
    """Little-endian plain CDR after the encapsulation header (see the module docstring)."""

    def __init__(self) -> None:
        self._buf = bytearray(CDR_LE_HEADER)

    def _align(self, size: int) -> None:
        pad = -(len(self._buf) - len(CDR_LE_HEADER)) % size
        self._buf += b"\x00" * pad

    def int32(self, value: int) -> None:
        """A signed 32-bit integer."""
        self._align(4)
        self._buf += struct.pack("<i", value)

    def uint32(self, value: int) -> None:
        """An unsigned 32-bit integer."""
        self._align(4)
        self._buf += struct.pack("<I", value)

    def float64(self, *values: float) -> None:
        """Doubles, one after the other (a fixed array, or consecutive fields)."""
        self._align(8)
        self._buf += struct.pack(f"<{len(values)}d", *values)

    def string(self, value: str) -> None:
        """A string: uint32 length with the NUL, UTF-8 bytes, NUL."""
        data = value.encode("utf-8") + b"\x00"
        self.uint32(len(data))
        self._buf += data

    def bytes(self) -> bytes:
        """The payload, header included."""
        return bytes(self._buf)


def split_stamp(t_ns: int) -> tuple[int, int]:
    """Nanoseconds → ``builtin_interfaces/Time`` ``(sec, nanosec)``.

    Raises:
        ValueError: ``t_ns`` is negative or past 2³¹ − 1 s.
    """
    sec, nanosec = divmod(t_ns, NS_PER_S)
    if not 0 <= sec < 2**31:
        raise ValueError(f"stamp {t_ns} ns does not fit builtin_interfaces/Time")
    return sec, nanosec


def _header(w: CdrWriter, t_ns: int, frame_id: str) -> None:
    sec, nanosec = split_stamp(t_ns)
    w.int32(sec)
    w.uint32(nanosec)
    w.string(frame_id)


ZERO_COVARIANCE: tuple[float, ...] = (0.0,) * 36
"""A 6×6 row-major covariance of zeros (the view publishes no uncertainty)."""


def pose_stamped(t_ns: int, frame_id: str, pos: Sequence[float],
                 quat_xyzw: Sequence[float]) -> bytes:
    """``geometry_msgs/msg/PoseStamped`` as CDR: a position (m) and orientation in ``frame_id``."""
    w = CdrWriter()
    _header(w, t_ns, frame_id)
    w.float64(*pos, *quat_xyzw)
    return w.bytes()


def odometry(t_ns: int, frame_id: str, child_frame_id: str, *, pos: Sequence[float],
             quat_xyzw: Sequence[float], linear_m_s: Sequence[float],
             angular_rad_s: Sequence[float],
             pose_covariance: Sequence[float] = ZERO_COVARIANCE,
             twist_covariance: Sequence[float] = ZERO_COVARIANCE) -> bytes:
    """``nav_msgs/msg/Odometry`` as CDR.

    Args:
        t_ns: Stamp, ns.
        frame_id: Frame of the pose.
        child_frame_id: Frame of the twist (the body).
        pos: Position of the body in ``frame_id``, m.
        quat_xyzw: Orientation of the body in ``frame_id``.
        linear_m_s: Linear velocity in ``child_frame_id``, m/s.
        angular_rad_s: Angular velocity in ``child_frame_id``, rad/s.
        pose_covariance: Row-major 6×6 covariance of (x, y, z, roll, pitch, yaw).
        twist_covariance: Row-major 6×6 covariance of the twist.

    Raises:
        ValueError: A covariance does not have 36 entries.
    """
    if len(pose_covariance) != 36 or len(twist_covariance) != 36:
        raise ValueError("an Odometry covariance has 36 entries")
    w = CdrWriter()
    _header(w, t_ns, frame_id)
    w.string(child_frame_id)
    w.float64(*pos, *quat_xyzw, *pose_covariance)
    w.float64(*linear_m_s, *angular_rad_s, *twist_covariance)
    return w.bytes()


@dataclass(frozen=True, slots=True)
class Transform:
    """One ``geometry_msgs/TransformStamped``: the pose of ``child`` in ``parent``."""

    t_ns: int
    parent: str
    child: str
    translation_m: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]


def tf_message(transforms: Sequence[Transform]) -> bytes:
    """``tf2_msgs/msg/TFMessage`` as CDR: a sequence of stamped transforms."""
    w = CdrWriter()
    w.uint32(len(transforms))
    for t in transforms:
        _header(w, t.t_ns, t.parent)
        w.string(t.child)
        w.float64(*t.translation_m, *t.rotation_xyzw)
    return w.bytes()
