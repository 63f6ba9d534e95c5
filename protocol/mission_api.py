"""The mission request/reply format of the ground station's ``<ns>/gs/mission`` queryable.

A request is a msgpack map ``{"v": 1, "op": OP, ...}``:

- ``{"op": "submit", "path": "/abs/path/mission.toml"}`` — plan, then fly it (optional
  ``"plan_out": "/abs/path/plan.json"``: where to write the plan once made; optional
  ``"cruise_speed_m_s": float``: overrides the mission file's cruise speed, m/s, checked
  against the same bounds; optional ``"via"``, one of :data:`VIA` — how the plan is flown:
  ``"offboard"`` (the default) streams the planned reference as offboard setpoints,
  ``"mission"`` uploads the plan as a MAVLink mission and the vehicle flies it in
  AUTO.MISSION);
- ``{"op": "status"}`` — the current (or last) mission's progress;
- ``{"op": "abort"}`` — hold, then land.

A reply is ``{"v": 1, "ok": bool, "error": str | None, "status": {...}}`` where ``status``
holds ``phase`` (``idle``, ``planning``, ``waiting``, ``arming``, ``taking_off``,
``starting_offboard``, ``following``, ``landing``, ``aborting``, ``completed``, ``aborted``,
``failed``; a mission flown ``via`` ``"mission"`` has ``uploading`` and ``starting_mission``
instead of ``taking_off`` and ``starting_offboard``), ``mission``, ``mission_id`` (a fresh id
for each accepted submit, None before the first: a client waiting for its mission tells by it
that the mission it waits for is gone, e.g. after a restart of the ground station), ``via``,
``label``, ``targets_inspected``, ``targets_total``, ``t_sim_s``, ``paused``, ``failure``,
``events`` and, once planned, ``plan`` (the plan summary).
"""

from __future__ import annotations

import math
from typing import Any

import msgpack

from protocol.errors import ProtocolError

MISSION_API_VERSION = 1
OPS = ("submit", "status", "abort")
VIA = ("offboard", "mission")
"""How a submitted plan is flown: offboard setpoint streaming (the default) or an uploaded
MAVLink mission."""


def encode_request(op: str, **fields: Any) -> bytes:
    """A request map (``op`` one of :data:`OPS`)."""
    if op not in OPS:
        raise ValueError(f"mission op must be one of {OPS}, got {op!r}")
    return msgpack.packb({"v": MISSION_API_VERSION, "op": op, **fields}, use_bin_type=True)


def decode_request(payload: bytes) -> dict[str, Any]:
    """Validate a request; raise :class:`ProtocolError` naming the problem."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception as exc:
        raise ProtocolError(f"mission request: payload is not msgpack ({exc})") from None
    if not isinstance(body, dict):
        raise ProtocolError("mission request: expected a msgpack map")
    if body.get("v") != MISSION_API_VERSION:
        raise ProtocolError(f"mission request: version {body.get('v')!r} not supported "
                            f"(expected {MISSION_API_VERSION})")
    op = body.get("op")
    if op not in OPS:
        raise ProtocolError(f"mission request: op must be one of {OPS}, got {op!r}")
    if op == "submit" and not (isinstance(body.get("path"), str) and body["path"]):
        raise ProtocolError("mission request: submit needs 'path', the mission file")
    speed = body.get("cruise_speed_m_s")
    if op == "submit" and speed is not None and (
            isinstance(speed, bool) or not isinstance(speed, int | float)
            or not math.isfinite(speed)):
        raise ProtocolError("mission request: 'cruise_speed_m_s' must be a finite number, "
                            f"got {speed!r}")
    if op == "submit" and body.get("via", VIA[0]) not in VIA:
        raise ProtocolError(f"mission request: 'via' must be one of {VIA}, "
                            f"got {body.get('via')!r}")
    return body


def encode_reply(ok: bool, status: dict[str, Any], error: str | None = None) -> bytes:
    """A reply map."""
    return msgpack.packb({"v": MISSION_API_VERSION, "ok": ok, "error": error,
                          "status": status}, use_bin_type=True)


def decode_reply(payload: bytes) -> dict[str, Any]:
    """Validate a reply; raise :class:`ProtocolError` naming the problem."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception as exc:
        raise ProtocolError(f"mission reply: payload is not msgpack ({exc})") from None
    if not isinstance(body, dict) or body.get("v") != MISSION_API_VERSION:
        raise ProtocolError("mission reply: not a version-1 map")
    if not isinstance(body.get("ok"), bool) or not isinstance(body.get("status"), dict):
        raise ProtocolError("mission reply: needs 'ok' (bool) and 'status' (map)")
    return body
