"""The recorder's chunk clock: the Parquet path warmed before the first flush is due, flushes
kept on their schedule (what a crash can lose is bounded by one flush period)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

import canopy.recorder as recorder_module
from canopy.recorder import FlightRecorder, read_flight_log
from protocol.keys import Keys


class _FakeSubscriber:
    def try_recv(self) -> None:
        return None

    def undeclare(self) -> None:
        pass


class _FakeSession:
    def __init__(self, calls: list[str]) -> None:
        self.calls = calls

    def declare_subscriber(self, *_args: Any, **_kwargs: Any) -> _FakeSubscriber:
        self.calls.append("subscribe")
        return _FakeSubscriber()


def test_that_the_parquet_writer_is_warmed_up_once_the_recorder_has_subscribed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    monkeypatch.setattr(recorder_module, "warm_up_parquet", lambda: calls.append("warm up"))
    FlightRecorder(_FakeSession(calls), Keys(namespace="t"), tmp_path)  # type: ignore[arg-type]
    # Subscribed first: what arrives during the warm-up queues in the FIFO, nothing is missed.
    assert calls == ["subscribe", "warm up"]


def test_that_warming_up_writes_nothing_to_the_log_folder(tmp_path: Path) -> None:
    FlightRecorder(_FakeSession([]), Keys(namespace="t"), tmp_path)  # type: ignore[arg-type]
    assert sorted(p.name for p in tmp_path.iterdir()) == [recorder_module.STATUS_FILE]
    assert all(table.num_rows == 0 for table in read_flight_log(tmp_path).values())


class _FakeClock:
    """``time`` for the recorder's loop: monotonic() reads, sleep() advances."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def monotonic(self) -> float:
        return self.now_s

    def sleep(self, dt_s: float) -> None:
        self.now_s += dt_s


@pytest.mark.parametrize("write_s, expected", [
    (0.0, [1.0, 2.0, 3.0, 4.0]),
    # A write of 0.4 s: the next flush is still due a period after the last was due.
    (0.4, [1.0, 2.0, 3.0, 4.0]),
    # A write longer than a period: the next one at once (its period is over), then on the
    # schedule again.
    (1.5, [1.0, 2.0, 3.5, 4.0]),
])
def test_that_flushes_stay_on_their_schedule_when_a_write_is_slow(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, write_s: float,
        expected: list[float]) -> None:
    clock = _FakeClock()
    monkeypatch.setattr(recorder_module, "time", clock)
    recorder = FlightRecorder(_FakeSession([]), Keys(namespace="t"), tmp_path)  # type: ignore[arg-type]
    started: list[float] = []

    def flush() -> None:
        started.append(round(clock.now_s, 3))
        if len(started) == 2:
            clock.now_s += write_s  # the second write is slow
        if len(started) == 4:
            recorder.stop()

    monkeypatch.setattr(recorder, "flush", flush)
    recorder.run()
    # Each flush is seen within two idle sleeps (5 ms each) of when it is due.
    assert started[:4] == pytest.approx(expected, abs=0.011)


def test_that_a_setpoint_row_carries_the_sim_time_it_reached_the_bus(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common as mavlink2

    from protocol.codec import encode
    from protocol.messages import VehicleState

    sut = FlightRecorder(_FakeSession([]), Keys(namespace="t"), tmp_path)  # type: ignore[arg-type]
    state = VehicleState(step_id=123, t_sim_s=1.23, pos_world_m=(0.0, 0.0, 1.0),
                         vel_world_m_s=(0.0, 0.0, 0.0), quat_world_xyzw=(0.0, 0.0, 0.0, 1.0),
                         omega_body_rad_s=(0.0, 0.0, 0.0), motor_rpm=(0.0,) * 4,
                         in_contact=False, collision=False)
    sut._on_state(encode(state))
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = gcs.set_position_target_local_ned_encode(1430, 1, 1, 1, 0b0000_1111_1111_1000,
                                                   1.0, 2.0, -1.0, 0, 0, 0, 0, 0, 0, 0.5, 0)
    sut._on_up(msg.pack(gcs))
    row = sut._rows["setpoints"][0]
    assert row["t_sim_s"] == pytest.approx(1.43)  # its stamp
    assert row["rx_t_sim_s"] == pytest.approx(1.23)  # the newest state when it arrived


def test_that_only_position_targets_of_the_uplink_make_setpoint_rows(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common as mavlink2

    sut = FlightRecorder(_FakeSession([]), Keys(namespace="t"), tmp_path)  # type: ignore[arg-type]
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    heartbeat = gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)
    target = gcs.set_position_target_local_ned_encode(
        500, 1, 1, 1, 0b0000_1111_1111_1000, 1.0, 2.0, -1.0, 0, 0, 0, 0, 0, 0, 0.5, 0).pack(gcs)

    sut._on_up(heartbeat)
    sut._on_up(heartbeat + target + heartbeat)

    assert [(r["t_sim_s"], r["x_m"], r["y_m"], r["z_m"]) for r in sut._rows["setpoints"]] == [
        (0.5, 2.0, 1.0, 1.0)]  # NED (1, 2, -1) is ENU (2, 1, 1)
