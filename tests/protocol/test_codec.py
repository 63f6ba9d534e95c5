"""Contract tests of the msgpack codec: every message round-trips, garbage never gets through."""

from __future__ import annotations

import contextlib
import math
import struct

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.codec import (
    SIM_STAMP_BYTES,
    decode,
    decode_motor_command,
    decode_planned_reference,
    decode_sim_stamp,
    decode_vehicle_state,
    encode,
    encode_sim_stamp,
)
from protocol.errors import ProtocolError
from protocol.messages import MotorCommand, PlannedReference, VehicleState

STATE = VehicleState(
    step_id=42, t_sim_s=0.42, pos_world_m=(1.0, -2.0, 0.5), vel_world_m_s=(0.1, 0.2, -0.3),
    quat_world_xyzw=(0.0, 0.0, math.sin(0.3), math.cos(0.3)), omega_body_rad_s=(0.01, -0.02, 0.5),
    motor_rpm=(16000.0, 16001.0, 15999.0, 16000.5), in_contact=False, collision=True,
    collision_count=1, stall_count=2, rejected_commands=3,
)
COMMAND = MotorCommand(step_id=42, t_sim_s=0.42, motor_rpm=(16000.0, 16100.0, 15900.0, 0.0))
MESSAGES = [STATE, COMMAND]


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_that_every_message_round_trips(message: VehicleState | MotorCommand) -> None:
    sut = encode(message)
    assert decode(sut, type(message)) == message


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_that_the_wire_format_is_a_plain_map_with_documented_names(
        message: VehicleState | MotorCommand) -> None:
    body = msgpack.unpackb(encode(message))
    assert body["type"] == type(message).__name__
    assert body["v"] == message.SCHEMA_VERSION
    assert body["step_id"] == 42
    assert body["motor_rpm"] == list(message.motor_rpm)


def _mutated(message: VehicleState | MotorCommand, **changes: object) -> bytes:
    body = msgpack.unpackb(encode(message))
    for key, value in changes.items():
        if value is None:
            del body[key]
        else:
            body[key] = value
    return msgpack.packb(body)


@pytest.mark.parametrize(
    ("payload", "fragment"),
    [
        (b"\xc1\xff\x00garbage", "not msgpack"),
        (msgpack.packb([1, 2, 3]), "expected a msgpack map"),
        (_mutated(COMMAND, v=1), "schema version 1"),
        (_mutated(COMMAND, type="VehicleState"), "wrong message type"),
        (_mutated(COMMAND, motor_rpm=[1.0, 2.0, 3.0]), "expected 4 numbers, got 3"),
        (_mutated(COMMAND, motor_rpm=[1.0, float("nan"), 3.0, 4.0]), "non-finite"),
        (_mutated(COMMAND, motor_rpm=[1.0, float("inf"), 3.0, 4.0]), "non-finite"),
        (_mutated(COMMAND, motor_rpm=[1.0, -5.0, 3.0, 4.0]), "negative"),
        (_mutated(COMMAND, motor_rpm=[1.0, "x", 3.0, 4.0]), "expected numbers"),
        (_mutated(COMMAND, motor_rpm="1234"), "expected 4 numbers"),
        (_mutated(COMMAND, step_id=-1), "must be >= 0"),
        (_mutated(COMMAND, step_id=True), "expected an integer"),
        (_mutated(COMMAND, step_id=1.5), "expected an integer"),
        (_mutated(COMMAND, t_sim_s=float("nan")), "non-finite"),
        (_mutated(COMMAND, t_sim_s=None), "missing field"),
        (_mutated(COMMAND, extra=1), "unknown field"),
    ],
)
def test_that_bad_motor_commands_raise_protocol_error_naming_the_problem(
        payload: bytes, fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        decode_motor_command(payload)


@pytest.mark.parametrize(
    ("changes", "fragment"),
    [
        ({"quat_world_xyzw": [0.0, 0.0, 0.0, 2.0]}, "not unit norm"),
        ({"pos_world_m": [0.0, float("nan"), 0.0]}, "VehicleState.pos_world_m: non-finite"),
        ({"in_contact": 1}, "expected a boolean"),
        ({"omega_body_rad_s": [0.0, 0.0]}, "expected 3 numbers"),
        ({"collision_count": -3}, "must be >= 0"),
    ],
)
def test_that_bad_vehicle_states_raise_protocol_error(changes: dict[str, object],
                                                      fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        decode_vehicle_state(_mutated(STATE, **changes))


def test_that_integers_are_accepted_where_floats_are_expected() -> None:
    sut = decode_motor_command(_mutated(COMMAND, motor_rpm=[16000, 16000, 16000, 16000]))
    assert sut.motor_rpm == (16000.0, 16000.0, 16000.0, 16000.0)
    assert all(isinstance(v, float) for v in sut.motor_rpm)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_that_random_bytes_only_ever_raise_protocol_error(payload: bytes) -> None:
    for decoder in (decode_motor_command, decode_vehicle_state):
        with contextlib.suppress(ProtocolError):
            decoder(payload)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.sampled_from(["type", "v", "step_id", "t_sim_s", "motor_rpm", "x"]),
                       st.one_of(st.integers(-(2**63), 2**63 - 1), st.floats(),
                                 st.text(max_size=5), st.none(),
                                 st.lists(st.floats(), max_size=5), st.booleans()),
                       max_size=6))
def test_that_random_maps_only_ever_raise_protocol_error(body: dict[str, object]) -> None:
    try:
        decoded = decode_motor_command(msgpack.packb(body))
    except ProtocolError:
        return
    assert all(math.isfinite(v) and v >= 0 for v in decoded.motor_rpm)


def test_that_a_planned_reference_round_trips_with_its_derivatives() -> None:
    sut = PlannedReference(seq=3, t_sim_s=12.34, pos_world_m=(1.0, 2.0, 1.0), yaw_enu_rad=0.5,
                           segment_index=4, segment_kind=0, target_index=-1,
                           vel_world_m_s=(0.5, 0.0, -0.1), acc_world_m_s2=(0.0, 1.0, 0.0),
                           yaw_rate_enu_rad_s=-0.25)

    body = msgpack.unpackb(encode(sut))

    assert body["v"] == PlannedReference.SCHEMA_VERSION == 2
    assert body["vel_world_m_s"] == [0.5, 0.0, -0.1]
    assert decode_planned_reference(encode(sut)) == sut
    with pytest.raises(ProtocolError, match="schema version 1"):
        decode_planned_reference(msgpack.packb({**body, "v": 1}))


# ------------------------------------------------------------------ the lockstep fast twins

_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
_count = st.integers(0, 2**63 - 1)


@st.composite
def _states(draw: st.DrawFn) -> VehicleState:
    v3 = st.tuples(_finite, _finite, _finite)
    x, y, z, w = draw(st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(
        lambda q: sum(c * c for c in q) > 0.1))
    n = math.sqrt(x * x + y * y + z * z + w * w)
    rpm = st.tuples(*[st.floats(0.0, 1e6)] * 4)
    quat = (x / n, y / n, z / n, w / n)
    return VehicleState(draw(_count), draw(_finite), draw(v3), draw(v3), quat, draw(v3),
                        draw(rpm), draw(st.booleans()), draw(st.booleans()),
                        draw(_count), draw(_count), draw(_count))


@st.composite
def _commands(draw: st.DrawFn) -> MotorCommand:
    return MotorCommand(draw(_count), draw(_finite), draw(st.tuples(*[st.floats(0.0, 1e6)] * 4)),
                        draw(st.tuples(_finite, _finite, _finite)), draw(_finite),
                        draw(st.booleans()), draw(st.booleans()))


@settings(max_examples=300, deadline=None)
@given(st.one_of(_states(), _commands()))
def test_that_the_fast_twins_write_and_read_what_the_generic_code_does(
        message: VehicleState | MotorCommand) -> None:
    from protocol.codec import encode_generic

    payload = encode(message)
    fast = (decode_vehicle_state if isinstance(message, VehicleState)
            else decode_motor_command)(payload)

    assert payload == encode_generic(message)
    assert fast == decode(payload, type(message)) == message


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(
    st.sampled_from(["type", "v", "step_id", "t_sim_s", "pos_world_m", "vel_world_m_s",
                     "quat_world_xyzw", "omega_body_rad_s", "motor_rpm", "in_contact",
                     "collision", "collision_count", "stall_count", "rejected_commands",
                     "ref_pos_world_m", "ref_yaw_enu_rad", "has_reference", "fallback", "x"]),
    st.one_of(st.integers(-(2**63), 2**63 - 1), st.floats(), st.booleans(), st.none(),
              st.sampled_from(["VehicleState", "MotorCommand"]), st.just(1), st.just(2),
              st.lists(st.one_of(st.floats(), st.integers(-5, 5)), min_size=3, max_size=4)),
    max_size=14))
def test_that_the_fast_decoders_accept_and_reject_what_the_generic_one_does(
        body: dict[str, object]) -> None:
    payload = msgpack.packb(body)
    for cls, fast in ((VehicleState, decode_vehicle_state), (MotorCommand, decode_motor_command)):
        try:
            expected: object = decode(payload, cls)
        except ProtocolError as exc:
            expected = str(exc)
        try:
            got: object = fast(payload)
        except ProtocolError as exc:
            got = str(exc)
        assert got == expected


def test_that_a_state_with_integer_floats_takes_the_generic_path_to_the_same_result() -> None:
    payload = _mutated(STATE, t_sim_s=1, pos_world_m=[1, -2, 0])
    assert decode_vehicle_state(payload) == decode(payload, VehicleState)
    assert decode_vehicle_state(payload).pos_world_m == (1.0, -2.0, 0.0)


@pytest.mark.parametrize("t_sim_s", [0.0, 0.01, 17.54, 3600.0 * 24])
def test_that_a_sim_stamp_round_trips_exactly(t_sim_s: float) -> None:
    raw = encode_sim_stamp(t_sim_s)
    assert len(raw) == SIM_STAMP_BYTES and decode_sim_stamp(raw) == t_sim_s


@pytest.mark.parametrize(("raw", "names"), [
    (b"", "0 bytes"), (b"\x00" * 7, "7 bytes"), (b"\x00" * 9, "9 bytes"),
    (struct.pack("<d", float("nan")), "not a sim time"),
    (struct.pack("<d", float("inf")), "not a sim time"),
    (struct.pack("<d", -0.5), "not a sim time"),
])
def test_that_a_bad_sim_stamp_raises_protocol_error_naming_the_problem(
        raw: bytes, names: str) -> None:
    with pytest.raises(ProtocolError, match=names):
        decode_sim_stamp(raw)
