"""Flight events from the MAVLink downlink (shared by the recorder and the live Foxglove view)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from canopy.events import DownlinkEvents
from protocol.px4 import PX4_AUTO_LOITER, PX4_OFFBOARD, encode_px4_custom_mode, heartbeat_base_mode


def _frame(msg: mavlink2.MAVLink_message, component: int = 1) -> bytes:
    return bytes(msg.pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=component)))


def _heartbeat(armed: bool, mode: int, component: int = 1) -> bytes:
    return _frame(mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, heartbeat_base_mode(armed),
        mode, mavlink2.MAV_STATE_ACTIVE, 3), component)


def test_that_statustext_mode_and_arming_changes_are_events_and_repeats_are_not() -> None:
    events = DownlinkEvents()
    loiter, offboard = encode_px4_custom_mode(PX4_AUTO_LOITER), encode_px4_custom_mode(PX4_OFFBOARD)

    first = events.feed(_heartbeat(False, loiter))
    repeat = events.feed(_heartbeat(False, loiter))
    text = events.feed(_frame(mavlink2.MAVLink_statustext_message(6, b"LOITER -> OFFBOARD")))
    change = events.feed(_heartbeat(True, offboard))
    other_component = events.feed(_heartbeat(False, loiter, component=190))

    assert first == [("mode", "px4 main 4 sub 3"), ("armed", "disarmed")]
    assert repeat == []
    assert text == [("statustext", "LOITER -> OFFBOARD")]
    assert change == [("mode", "px4 main 6 sub 0"), ("armed", "armed")]
    assert other_component == []


def test_that_bytes_that_are_no_frame_give_no_event() -> None:
    assert DownlinkEvents().feed(b"\x00\x01garbage\xfd") == []


def test_that_a_sample_of_other_messages_is_not_parsed_and_a_mixed_one_is_read_whole(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    events = DownlinkEvents()
    parsed: list[bytes] = []
    parse = events._parser.parse_buffer
    monkeypatch.setattr(events._parser, "parse_buffer",
                        lambda data: parsed.append(bytes(data)) or parse(data))
    attitude = _frame(mavlink2.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    text = _frame(mavlink2.MAVLink_statustext_message(4, b"geofence"))

    assert events.feed(attitude) == []
    assert parsed == []  # a frame that can hold no event costs a header check only
    assert events.feed(attitude + text + attitude) == [("statustext", "geofence")]
    assert parsed == [text]
    assert events.feed(b"\x00" + text) == [("statustext", "geofence")]  # not whole frames
    assert parsed[-1] == b"\x00" + text  # ... parsed as they came, as before
