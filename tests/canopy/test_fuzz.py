"""The fuzzers of ``canopy.fuzz``: what they make is what they say (no stack needed)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import common as mavlink

from canopy.fuzz import (
    INVALID_FRAME_KINDS,
    MESSAGE_TYPES,
    NEVER_TARGETED,
    FrameFuzzer,
    PayloadFuzzer,
)
from protocol.codec import decode_motor_command, decode_planned_reference, decode_vehicle_state
from protocol.errors import ProtocolError
from protocol.px4 import MavCmd


def _decode(frame: bytes) -> mavlink.MAVLink_message:
    """Decode one frame as the vehicle does; raise unless it is a message of the dialect."""
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    msg = mav.decode(bytearray(frame))
    if isinstance(msg, mavlink.MAVLink_unknown | mavlink.MAVLink_bad_data):
        raise ValueError(f"not a message of the dialect: {msg}")  # the vehicle drops these
    return msg


def test_that_valid_frames_cover_every_common_message_type_with_a_right_crc() -> None:
    fuzzer = FrameFuzzer(11)
    names = []
    for _ in range(len(MESSAGE_TYPES)):
        msg = _decode(fuzzer.valid_frame())  # raises on a bad CRC or length
        names.append(msg.get_type())
    assert sorted(names) == sorted(cls.msgname for cls in MESSAGE_TYPES)  # each once
    assert len(MESSAGE_TYPES) == len(mavlink.mavlink_map)


def test_that_no_invalid_kind_ever_decodes_and_the_kinds_are_counted() -> None:
    fuzzer = FrameFuzzer(12)
    decoded = {kind: 0 for kind in INVALID_FRAME_KINDS}
    for kind, frame in fuzzer.frames(3000):
        if kind in INVALID_FRAME_KINDS:
            try:
                _decode(frame)
            except Exception:
                continue
            decoded[kind] += 1
    assert decoded == dict.fromkeys(INVALID_FRAME_KINDS, 0)
    assert sum(fuzzer.counts.values()) == 3000 and all(fuzzer.counts.values())


def test_that_targeted_messages_are_addressed_to_the_vehicle_and_reach_its_handlers() -> None:
    fuzzer = FrameFuzzer(13, targeted=1.0)
    commands = set()
    for _ in range(4 * len(MESSAGE_TYPES)):
        msg = _decode(fuzzer.valid_frame())
        if msg.get_msgId() in NEVER_TARGETED:
            assert msg.target_system not in (0, 1)
            continue
        if not hasattr(msg, "target_system"):
            continue
        assert msg.target_system == 1, msg
        if msg.get_type() == "COMMAND_LONG":
            commands.add(msg.command)
    # some command ids the vehicle handles (protocol.px4.MavCmd) among the random ones
    assert commands & {int(c) for c in MavCmd}


@pytest.mark.parametrize(("message", "decode"), [
    ("state", decode_vehicle_state), ("motors", decode_motor_command),
    ("reference", decode_planned_reference)])
def test_that_no_zenoh_payload_is_a_valid_message(message: str, decode: object) -> None:
    fuzzer, again = PayloadFuzzer(14), PayloadFuzzer(14)
    assert [fuzzer.payload(message) for _ in range(20)] == [
        again.payload(message) for _ in range(20)]  # reproducible from the seed
    for _ in range(5000):
        with pytest.raises(ProtocolError):
            decode(fuzzer.payload(message))  # type: ignore[operator]
