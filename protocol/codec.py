"""msgpack encoding of the vehicle-link messages, with validation on decode.

Wire format: a msgpack map whose keys are the dataclass field names plus ``"v"`` (the
schema version) and ``"type"`` (the message type name), so any msgpack reader can decode
it. Vectors are msgpack arrays of floats.

Decoding never lets garbage through: wrong type, missing or unknown field, wrong vector
length, non-finite number, negative counter or another schema version each raise
:class:`~protocol.errors.ProtocolError` naming the field.
"""

from __future__ import annotations

import math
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
    body: dict[str, Any] = {"type": cls.__name__, "v": message.SCHEMA_VERSION}
    for name in _field_names(cls):
        value = getattr(message, name)
        body[name] = list(value) if isinstance(value, tuple) else value
    return _packb(body)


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


def decode_vehicle_state(payload: bytes | bytearray | memoryview) -> VehicleState:
    """Decode a :class:`VehicleState` (see :func:`decode`)."""
    return decode(payload, VehicleState)


def decode_motor_command(payload: bytes | bytearray | memoryview) -> MotorCommand:
    """Decode a :class:`MotorCommand` (see :func:`decode`)."""
    return decode(payload, MotorCommand)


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
