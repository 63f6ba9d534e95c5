"""The mission request/reply format."""

from __future__ import annotations

import msgpack
import pytest

from protocol.errors import ProtocolError
from protocol.mission_api import decode_reply, decode_request, encode_reply, encode_request


def test_that_requests_and_replies_round_trip() -> None:
    assert decode_request(encode_request("submit", path="/m.toml")) == {
        "v": 1, "op": "submit", "path": "/m.toml"}
    assert decode_request(encode_request("status"))["op"] == "status"
    assert decode_request(encode_request("submit", path="/m.toml", cruise_speed_m_s=1.0))[
        "cruise_speed_m_s"] == 1.0
    assert decode_request(encode_request("submit", path="/m.toml", via="mission"))[
        "via"] == "mission"
    reply = decode_reply(encode_reply(False, {"phase": "idle"}, "nope"))
    assert reply == {"v": 1, "ok": False, "error": "nope", "status": {"phase": "idle"}}


@pytest.mark.parametrize(
    ("payload", "fragment"),
    [(b"\xc1", "not msgpack"), (msgpack.packb([1]), "expected a msgpack map"),
     (msgpack.packb({"v": 2, "op": "status"}), "version 2"),
     (msgpack.packb({"v": 1, "op": "fly"}), "op must be one of"),
     (msgpack.packb({"v": 1, "op": "submit"}), "needs 'path'"),
     (msgpack.packb({"v": 1, "op": "submit", "path": "/m.toml", "cruise_speed_m_s": "fast"}),
      "'cruise_speed_m_s' must be a finite number"),
     (msgpack.packb({"v": 1, "op": "submit", "path": "/m.toml", "cruise_speed_m_s": True}),
      "'cruise_speed_m_s' must be a finite number"),
     (msgpack.packb({"v": 1, "op": "submit", "path": "/m.toml", "via": "radio"}),
      "'via' must be one of"),
     (msgpack.packb({"v": 1, "op": "submit", "path": "/m.toml", "via": None}),
      "'via' must be one of")],
)
def test_that_bad_requests_are_refused_naming_the_problem(payload: bytes, fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        decode_request(payload)


def test_that_unknown_ops_cannot_be_encoded() -> None:
    with pytest.raises(ValueError, match="op must be one of"):
        encode_request("launch")
