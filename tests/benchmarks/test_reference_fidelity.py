"""benchmarks/reference_fidelity.py: the flown reference against the planned one, per flight."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

from canopy.recorder import write_chunk


def _flight(run: Path, *, bump_m: float, gap_after_s: float | None,
            arrival_s: Callable[[float], float] | None = None) -> Path:
    """A 4 s straight reference along x at 0.5 m/s, the flown one equal to it except a bump of
    ``bump_m`` in y for 0.5 s; setpoints stamped every 50 ms, with one gap after
    ``gap_after_s``."""
    flight = run / "flight"
    flight.mkdir(parents=True)
    t_ref = [round(0.05 * k, 3) for k in range(81)]  # 0 .. 4 s
    reference = [{"seq": k, "t_sim_s": t, "x_m": 0.5 * t, "y_m": 0.0, "z_m": 1.0,
                  "yaw_rad": 0.0, "segment_index": 0, "segment_kind": "path",
                  "target_index": -1} for k, t in enumerate(t_ref)]
    motors = []
    for k in range(400):  # 100 Hz
        t = 0.01 * k
        y = bump_m if 2.0 <= t < 2.5 else 0.0
        motors.append({"step_id": k, "t_sim_s": t, "has_reference": True, "ref_x_m": 0.5 * t,
                       "ref_y_m": y, "ref_z_m": 1.0})
    stamps = [t for t in t_ref if gap_after_s is None or not gap_after_s < t < gap_after_s + 0.6]
    setpoints = [{"t_sim_s": t, "x_m": 0.5 * t} | ({} if arrival_s is None else
                                                   {"rx_t_sim_s": arrival_s(t)})
                 for t in stamps]
    write_chunk(flight, 1, {"reference": reference, "motors": motors, "setpoints": setpoints})
    return flight


def test_that_a_departure_and_a_late_stream_are_measured(
        tmp_path: Path, benchmark_script: Callable[[str], ModuleType]) -> None:
    sut = benchmark_script("reference_fidelity")
    row = sut.flight_fidelity(_flight(tmp_path / "a", bump_m=0.04, gap_after_s=1.0))

    assert row.run == "a"
    assert row.max_deviation_m == pytest.approx(0.04, abs=1e-9)
    assert row.departed_pct == pytest.approx(50 / 400 * 100)  # 0.5 s of 4 s
    assert row.longest_setpoint_gap_s == pytest.approx(0.6)  # 1.0 -> 1.6
    assert row.late_gaps == 1


def test_that_setpoints_reaching_the_bus_after_their_stamp_are_counted(
        tmp_path: Path, benchmark_script: Callable[[str], ModuleType]) -> None:
    sut = benchmark_script("reference_fidelity")
    # Stamped 0.2 s ahead of the state they answer (the preview), so early by 0.2 s; but the
    # three stamped 2.0 .. 2.1 s reached the bus 0.35 s after the state they answer.
    late = sut.flight_fidelity(_flight(
        tmp_path / "late", bump_m=0.0, gap_after_s=None,
        arrival_s=lambda t: t - 0.2 + (0.35 if 2.0 <= t <= 2.1 else 0.0)))
    assert late.arrived_after_stamp == 3
    assert late.latest_arrival_s == pytest.approx(0.15)
    early = sut.flight_fidelity(_flight(tmp_path / "early", bump_m=0.0, gap_after_s=None,
                                        arrival_s=lambda t: t - 0.2))
    assert early.arrived_after_stamp == 0
    assert early.latest_arrival_s == pytest.approx(-0.2)
    # A log from before the column: not measured, not zero.
    old = sut.flight_fidelity(_flight(tmp_path / "old", bump_m=0.0, gap_after_s=None))
    assert old.arrived_after_stamp is None and old.latest_arrival_s is None


def test_that_a_faithful_flight_departs_nowhere_and_the_summary_counts_over_flights(
        tmp_path: Path, benchmark_script: Callable[[str], ModuleType],
        capsys: pytest.CaptureFixture[str]) -> None:
    sut = benchmark_script("reference_fidelity")
    _flight(tmp_path / "bench" / "paper" / "forest-rl-s0", bump_m=0.0, gap_after_s=None)
    _flight(tmp_path / "bench" / "paper" / "forest-rl-s1", bump_m=0.06, gap_after_s=None)
    flights = sut.flights_under([tmp_path / "bench"])

    assert [name for name, _ in flights] == ["paper/forest-rl-s0", "paper/forest-rl-s1"]
    faithful = sut.flight_fidelity(flights[0][1], flights[0][0])
    assert faithful.max_deviation_m == pytest.approx(0.0, abs=1e-12)
    assert faithful.departed_pct == 0.0
    assert faithful.longest_setpoint_gap_s == pytest.approx(0.05)
    assert faithful.late_gaps == 0
    assert sut.main([str(tmp_path / "bench"), "--json", str(tmp_path / "f.json")]) == 0
    out = capsys.readouterr().out
    assert "2 flights: the flown reference more than 1 cm from the planned at some tick in 1, " \
           "more than 5 cm in 1" in out
    assert "| paper/forest-rl-s1 | 0.060 |" in out
    assert (tmp_path / "f.json").exists()


def test_that_a_folder_without_flight_logs_is_refused(
        tmp_path: Path, benchmark_script: Callable[[str], ModuleType]) -> None:
    sut = benchmark_script("reference_fidelity")
    with pytest.raises(SystemExit):
        sut.main([str(tmp_path)])
