"""The recorder's event stamps: a downlink event carries the sim time of the autopilot's tick
that sent it (the sample's attachment), not the newest state the recorder had received."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from canopy.recorder import FlightRecorder, read_flight_log
from protocol.codec import encode, encode_sim_stamp
from protocol.keys import Keys
from protocol.messages import VehicleState


@dataclass
class _Bytes:
    raw: bytes

    def to_bytes(self) -> bytes:
        return self.raw


@dataclass
class _Sample:
    key_expr: str
    payload: _Bytes
    attachment: _Bytes | None


class _Subscriber:
    def __init__(self, samples: list[_Sample]) -> None:
        self.samples = samples

    def try_recv(self) -> _Sample | None:
        return self.samples.pop(0) if self.samples else None

    def undeclare(self) -> None:
        pass


class _Session:
    def __init__(self, samples: list[_Sample]) -> None:
        self.subscriber = _Subscriber(samples)

    def declare_subscriber(self, *_args: Any, **_kwargs: Any) -> _Subscriber:
        return self.subscriber


def _state(t_sim_s: float) -> bytes:
    return encode(VehicleState(
        step_id=round(t_sim_s * 100), t_sim_s=t_sim_s, pos_world_m=(0.0, 0.0, 1.0),
        vel_world_m_s=(0.0, 0.0, 0.0), quat_world_xyzw=(0.0, 0.0, 0.0, 1.0),
        omega_body_rad_s=(0.0, 0.0, 0.0), motor_rpm=(0.0, 0.0, 0.0, 0.0)))


def _text(text: str) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(mav.statustext_encode(6, text.encode()).pack(mav))


def test_that_a_downlink_event_is_stamped_by_its_attachment_else_on_arrival(
        tmp_path: Path) -> None:
    keys = Keys(namespace="t")
    down = keys.mavlink_down
    samples = [
        _Sample(keys.vehicle_state, _Bytes(_state(2.0)), None),
        # Sent at 1.87 s of sim time, received after the state of 2.0 s: stamped 1.87.
        _Sample(down, _Bytes(_text("LOITER -> OFFBOARD")), _Bytes(encode_sim_stamp(1.87))),
        _Sample(down, _Bytes(_text("no stamp")), None),
        _Sample(down, _Bytes(_text("bad stamp")), _Bytes(b"\x01\x02\x03")),
        _Sample(keys.vehicle_state, _Bytes(_state(2.5)), None),
        _Sample(down, _Bytes(_text("stamped later")), _Bytes(encode_sim_stamp(2.49))),
    ]
    recorder = FlightRecorder(_Session(samples), keys, tmp_path)  # type: ignore[arg-type]
    assert recorder._drain(100) == 6
    recorder.flush()
    events = read_flight_log(tmp_path)["events"].to_pylist()
    assert [(e["text"], e["t_sim_s"]) for e in events] == [
        ("LOITER -> OFFBOARD", 1.87), ("no stamp", 2.0), ("bad stamp", 2.0),
        ("stamped later", 2.49)]
    assert recorder.bad_stamps == 1  # counted, and its event kept
    assert recorder.rejected == 0
