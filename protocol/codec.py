"""msgpack encoding of the vehicle-link messages, with validation on decode.

Wire format: a msgpack map whose keys are the dataclass field names plus ``"v"`` (the
schema version) and ``"type"`` (the message type name), so any msgpack reader can decode
it. Vectors are msgpack arrays of floats.

Decoding never lets garbage through: wrong type, missing or unknown field, wrong vector
length, non-finite number, negative counter or another schema version each raise
:class:`~protocol.errors.ProtocolError` naming the field.

The two lockstep messages (:class:`VehicleState`, :class:`MotorCommand`, one each per control
step) have hand-written twins of the generic schema-driven code: an encoder that builds the map
in one expression (the same bytes), and a decoder that accepts exactly the well-formed message
(floats where floats are expected, every check of the generic decoder) in straight-line code and
hands anything else to the generic decoder, which accepts it or raises the precise error.
"""

from __future__ import annotations

import math
import struct
from dataclasses import fields
from typing import Any, TypeVar, get_type_hints

import msgpack

from protocol.errors import ProtocolError
from protocol.messages import MotorCommand, PlannedReference, VehicleState

_VEC_LEN = {"Vec3": 3, "Quat": 4, "Rpm4": 4}
_NONNEGATIVE_INTS = {"step_id", "seq", "collision_count", "stall_count", "rejected_commands"}
_NONNEGATIVE_VECS = {"motor_rpm"}
_UNIT_QUATS = {"quat_world_xyzw"}

Message = VehicleState | MotorCommand | PlannedReference
M = TypeVar("M", VehicleState, MotorCommand, PlannedReference)

# Field name -> kind ("int", "float", "bool", or vector length), computed once per type.
_SCHEMAS: dict[type, dict[str, str | int]] = {}


def _schema(cls: type) -> dict[str, str | int]:
    schema = _SCHEMAS.get(cls)
    if schema is None:
        hints = get_type_hints(cls)
        raw = {f.name: f.type for f in fields(cls)}
        schema = {}
        for name, annotation in raw.items():
            text = (annotation if isinstance(annotation, str)
                    else getattr(annotation, "__name__", ""))
            if text in _VEC_LEN:
                schema[name] = _VEC_LEN[text]
            elif hints[name] is bool:
                schema[name] = "bool"
            elif hints[name] is int:
                schema[name] = "int"
            elif hints[name] is float:
                schema[name] = "float"
            else:  # pragma: no cover - a new field type must be added above
                raise TypeError(f"{cls.__name__}.{name}: unsupported field type {annotation!r}")
        _SCHEMAS[cls] = schema
    return schema


def encode(message: Message) -> bytes:
    """Encode a message as a msgpack map (field names, plus ``v`` and ``type``).

    Vectors are packed as arrays; numbers keep their Python type (float/int/bool), which the
    dataclass annotations fix.
    """
    cls = type(message)
    if cls is VehicleState:
        return _encode_vehicle_state(message)  # type: ignore[arg-type]
    if cls is MotorCommand:
        return _encode_motor_command(message)  # type: ignore[arg-type]
    return encode_generic(message)


def encode_generic(message: Message) -> bytes:
    """:func:`encode` driven by the dataclass fields (the reference the fast twins match)."""
    cls = type(message)
    body: dict[str, Any] = {"type": cls.__name__, "v": message.SCHEMA_VERSION}
    for name in _field_names(cls):
        value = getattr(message, name)
        body[name] = list(value) if isinstance(value, tuple) else value
    return _packb(body)


_STATE_V = VehicleState.SCHEMA_VERSION
_COMMAND_V = MotorCommand.SCHEMA_VERSION


def _encode_vehicle_state(s: VehicleState) -> bytes:
    # msgpack packs a tuple as an array, like the list the generic encoder makes.
    return _packb({
        "type": "VehicleState", "v": _STATE_V, "step_id": s.step_id, "t_sim_s": s.t_sim_s,
        "pos_world_m": s.pos_world_m, "vel_world_m_s": s.vel_world_m_s,
        "quat_world_xyzw": s.quat_world_xyzw, "omega_body_rad_s": s.omega_body_rad_s,
        "motor_rpm": s.motor_rpm, "in_contact": s.in_contact, "collision": s.collision,
        "collision_count": s.collision_count, "stall_count": s.stall_count,
        "rejected_commands": s.rejected_commands})


def _encode_motor_command(c: MotorCommand) -> bytes:
    return _packb({
        "type": "MotorCommand", "v": _COMMAND_V, "step_id": c.step_id, "t_sim_s": c.t_sim_s,
        "motor_rpm": c.motor_rpm, "ref_pos_world_m": c.ref_pos_world_m,
        "ref_yaw_enu_rad": c.ref_yaw_enu_rad, "has_reference": c.has_reference,
        "fallback": c.fallback})


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}
_packb = msgpack.Packer(use_bin_type=True, autoreset=True).pack


def _field_names(cls: type) -> tuple[str, ...]:
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(_schema(cls))
    return names


def _check_number(cls_name: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(f"{cls_name}.{name}: expected a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise ProtocolError(f"{cls_name}.{name}: non-finite value {number!r}")
    return number


_isfinite = math.isfinite
_unpackb = msgpack.unpackb


def _decode_vector(cls_name: str, name: str, raw: object, length: int) -> tuple[float, ...]:
    if type(raw) is not list or len(raw) != length:
        got = len(raw) if isinstance(raw, list | tuple) else type(raw).__name__
        raise ProtocolError(f"{cls_name}.{name}: expected {length} numbers, got {got}")
    for x in raw:
        kind = type(x)
        if kind is float:
            if not _isfinite(x):
                raise ProtocolError(f"{cls_name}.{name}: non-finite value {x!r} in {raw}")
        elif kind is not int:
            raise ProtocolError(f"{cls_name}.{name}: expected numbers, got {kind.__name__}")
    vec = tuple(raw) if all(type(x) is float for x in raw) else tuple(float(x) for x in raw)
    if name in _NONNEGATIVE_VECS and min(vec) < 0.0:
        raise ProtocolError(f"{cls_name}.{name}: negative value in {vec}")
    if name in _UNIT_QUATS and abs(sum(x * x for x in vec) - 1.0) > 1e-3:
        raise ProtocolError(f"{cls_name}.{name}: quaternion is not unit norm: {vec}")
    return vec


def decode(payload: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Decode and validate one message of type ``cls``.

    Raises:
        ProtocolError: for anything that is not a valid ``cls`` of the current schema version.
    """
    name_of_cls = cls.__name__
    try:
        body = _unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated exception types
        raise ProtocolError(f"{name_of_cls}: payload is not msgpack ({exc})") from None
    if type(body) is not dict:
        raise ProtocolError(f"{name_of_cls}: expected a msgpack map, got {type(body).__name__}")
    if body.get("type") != name_of_cls:
        raise ProtocolError(f"{name_of_cls}: wrong message type {body.get('type')!r}")
    version = body.get("v")
    if version != cls.SCHEMA_VERSION:
        raise ProtocolError(
            f"{name_of_cls}: schema version {version!r} not supported "
            f"(expected {cls.SCHEMA_VERSION})"
        )
    schema = _schema(cls)
    if len(body) != len(schema) + 2:
        unknown = set(body) - set(schema) - {"type", "v"}
        if unknown:
            raise ProtocolError(f"{name_of_cls}: unknown field(s) {sorted(map(str, unknown))}")
    values: list[Any] = []
    for name, kind in schema.items():
        try:
            raw = body[name]
        except KeyError:
            raise ProtocolError(f"{name_of_cls}.{name}: missing field") from None
        if type(kind) is int:
            values.append(_decode_vector(name_of_cls, name, raw, kind))
        elif kind == "float":
            values.append(raw if type(raw) is float and _isfinite(raw)
                          else _check_number(name_of_cls, name, raw))
        elif kind == "int":
            if type(raw) is not int:
                raise ProtocolError(f"{name_of_cls}.{name}: expected an integer, got {raw!r}")
            if raw < 0 and name in _NONNEGATIVE_INTS:
                raise ProtocolError(f"{name_of_cls}.{name}: must be >= 0, got {raw}")
            values.append(raw)
        else:
            if type(raw) is not bool:
                raise ProtocolError(f"{name_of_cls}.{name}: expected a boolean, got {raw!r}")
            values.append(raw)
    return cls(*values)


def _vec3(raw: object) -> tuple[float, float, float] | None:
    """Three finite floats as a tuple, else None (the generic decoder judges)."""
    if type(raw) is list and len(raw) == 3:
        a, b, c = raw
        # A sum of finite floats is finite unless it overflows (then the generic path decides).
        if type(a) is float and type(b) is float and type(c) is float and _isfinite(a + b + c):
            return (a, b, c)
    return None


def _vec4(raw: object) -> tuple[float, float, float, float] | None:
    """Four finite floats as a tuple, else None (the generic decoder judges)."""
    if type(raw) is list and len(raw) == 4:
        a, b, c, d = raw
        if (type(a) is float and type(b) is float and type(c) is float and type(d) is float
                and _isfinite(a + b + c + d)):
            return (a, b, c, d)
    return None


def _unpack_map_or_none(payload: bytes | bytearray | memoryview) -> dict[str, Any] | None:
    try:
        body = _unpackb(payload, raw=False, strict_map_key=True)
    except Exception:  # the generic decoder raises the error
        return None
    return body if type(body) is dict else None


def _fast_vehicle_state(body: dict[str, Any]) -> VehicleState | None:
    """The state of a well-formed map with float fields, else None."""
    if len(body) != 14 or body.get("type") != "VehicleState" or body.get("v") != _STATE_V:
        return None
    get = body.get
    step, t, in_contact, collision = get("step_id"), get("t_sim_s"), get("in_contact"), \
        get("collision")
    collisions, stalls, rejected = get("collision_count"), get("stall_count"), \
        get("rejected_commands")
    pos, vel, omega = _vec3(get("pos_world_m")), _vec3(get("vel_world_m_s")), \
        _vec3(get("omega_body_rad_s"))
    quat, rpm = _vec4(get("quat_world_xyzw")), _vec4(get("motor_rpm"))
    if (type(step) is not int or step < 0 or type(t) is not float or not _isfinite(t)
            or pos is None or vel is None or omega is None or quat is None or rpm is None
            or type(in_contact) is not bool or type(collision) is not bool
            or type(collisions) is not int or collisions < 0 or type(stalls) is not int
            or stalls < 0 or type(rejected) is not int or rejected < 0 or min(rpm) < 0.0):
        return None
    qx, qy, qz, qw = quat
    if abs(qx * qx + qy * qy + qz * qz + qw * qw - 1.0) > 1e-3:
        return None
    return VehicleState(step, t, pos, vel, quat, omega, rpm, in_contact, collision, collisions,
                        stalls, rejected)


def _fast_motor_command(body: dict[str, Any]) -> MotorCommand | None:
    """The command of a well-formed map with float fields, else None."""
    if len(body) != 9 or body.get("type") != "MotorCommand" or body.get("v") != _COMMAND_V:
        return None
    get = body.get
    step, t, yaw, has_ref, fallback = get("step_id"), get("t_sim_s"), get("ref_yaw_enu_rad"), \
        get("has_reference"), get("fallback")
    rpm, ref = _vec4(get("motor_rpm")), _vec3(get("ref_pos_world_m"))
    if (type(step) is not int or step < 0 or type(t) is not float or not _isfinite(t)
            or rpm is None or min(rpm) < 0.0 or ref is None or type(yaw) is not float
            or not _isfinite(yaw) or type(has_ref) is not bool or type(fallback) is not bool):
        return None
    return MotorCommand(step, t, rpm, ref, yaw, has_ref, fallback)


def decode_vehicle_state(payload: bytes | bytearray | memoryview) -> VehicleState:
    """Decode a :class:`VehicleState` (see :func:`decode`; the same result, faster)."""
    body = _unpack_map_or_none(payload)
    state = _fast_vehicle_state(body) if body is not None else None
    return state if state is not None else decode(payload, VehicleState)


def decode_motor_command(payload: bytes | bytearray | memoryview) -> MotorCommand:
    """Decode a :class:`MotorCommand` (see :func:`decode`; the same result, faster)."""
    body = _unpack_map_or_none(payload)
    command = _fast_motor_command(body) if body is not None else None
    return command if command is not None else decode(payload, MotorCommand)


def decode_planned_reference(payload: bytes | bytearray | memoryview) -> PlannedReference:
    """Decode a :class:`PlannedReference` (see :func:`decode`)."""
    return decode(payload, PlannedReference)


def pack_map(body: dict[str, Any]) -> bytes:
    """Pack a plain map (for query replies such as the world map) as msgpack."""
    return msgpack.packb(body, use_bin_type=True)


def unpack_map(payload: bytes | bytearray | memoryview, what: str) -> dict[str, Any]:
    """Unpack a msgpack map, raising :class:`ProtocolError` naming ``what`` if it is not one."""
    try:
        body = msgpack.unpackb(bytes(payload), raw=False)
    except Exception as exc:
        raise ProtocolError(f"{what}: payload is not msgpack ({exc})") from None
    if not isinstance(body, dict):
        raise ProtocolError(f"{what}: expected a msgpack map, got {type(body).__name__}")
    return body


_SIM_STAMP = struct.Struct("<d")
SIM_STAMP_BYTES = _SIM_STAMP.size
"""Length of a sim-time attachment, bytes."""


def encode_sim_stamp(t_sim_s: float) -> bytes:
    """The sim-time attachment of a raw-frame sample (``mavlink/down``): the sim time of the
    autopilot's tick when it sent the frame, s, as a little-endian IEEE 754 double.

    A raw MAVLink frame has no room for it (STATUSTEXT and HEARTBEAT carry no time), so it
    rides as the Zenoh sample's attachment, which MAVLink readers of the key ignore.
    """
    return _SIM_STAMP.pack(t_sim_s)


def decode_sim_stamp(raw: bytes | bytearray | memoryview) -> float:
    """The sim time of a sim-time attachment, s.

    Raises:
        ProtocolError: Not :data:`SIM_STAMP_BYTES` long, or not a finite time >= 0.
    """
    if len(raw) != SIM_STAMP_BYTES:
        raise ProtocolError(f"sim stamp: {len(raw)} bytes, expected {SIM_STAMP_BYTES}")
    (t_sim_s,) = _SIM_STAMP.unpack(raw)
    if not math.isfinite(t_sim_s) or t_sim_s < 0.0:
        raise ProtocolError(f"sim stamp: {t_sim_s!r} is not a sim time (finite, >= 0 s)")
    return float(t_sim_s)
