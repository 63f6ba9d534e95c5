"""Did the vehicle fly the reference that was planned? Per flight, from its log alone.

The ground station streams the planned reference as setpoints stamped in sim time (0.2 s of
stamped preview); the autopilot flies each from its stamp on and extrapolates the newest one
when the next is late. Where the ground station falls behind the sim (``--speed max`` on a
busy machine), what the vehicle flew departs from the plan. This reads, for each flight:

- the flown reference (the ``motors`` table's ``ref_x/y/z_m``, after the onboard clamp)
  against the planned one (``reference``, interpolated to each motor tick as the metrics do,
  :class:`canopy.metrics.ReferenceOnTruth`): the largest distance and the share of ticks
  more than 1 cm apart;
- the setpoints' stamps (``setpoints``): the longest gap between two, s of sim time, and how
  many gaps exceed 0.3 s;
- when they reached the bus (the recorder's ``rx_t_sim_s``, logs from 2026-12-25 on): how many
  arrived after the sim time they are stamped for (the autopilot extrapolated the one before
  meanwhile) and the latest, s of sim time after its stamp (negative: every one was early).

    python benchmarks/reference_fidelity.py RUN_OR_BENCH_DIR [...] [--json OUT]

Each argument is a run folder (with ``flight/``) or a folder holding run folders (a
``canopy bench --out`` or campaign folder); every ``flight/`` below it is read.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from canopy.metrics import ReferenceOnTruth
from canopy.recorder import read_flight_log

DEVIATION_M = 0.01
"""A flown reference further than this from the planned one counts as departed, m."""
LATE_GAP_S = 0.3
"""Setpoint stamps further apart than this count as a late stream, s of sim time."""
ARRIVAL_SLACK_S = 0.01
"""A setpoint on the bus more than this after its stamp arrived late, s of sim time (one
control step: the recorder's clock is the newest state it had read)."""


@dataclass(frozen=True)
class Fidelity:
    """One flight's flown reference against its planned one."""

    run: str
    ticks: int  # motor ticks with a reference inside the planned span
    max_deviation_m: float | None
    departed_pct: float | None  # share of those ticks more than DEVIATION_M off, %
    longest_setpoint_gap_s: float | None
    late_gaps: int  # setpoint stamp gaps longer than LATE_GAP_S
    arrived_after_stamp: int | None = None  # setpoints on the bus after their stamp (None: no
    latest_arrival_s: float | None = None  # rx_t_sim_s in the log); the largest rx − stamp, s


def flight_fidelity(flight: Path, name: str | None = None) -> Fidelity:
    """The fidelity of the flight logged in ``flight`` (a ``flight/`` folder)."""
    log = read_flight_log(flight, tables=("reference", "motors", "setpoints"))
    run = name if name is not None else flight.parent.name
    motors, reference = log["motors"], log["reference"]
    max_dev: float | None = None
    departed: float | None = None
    ticks = 0
    if motors.num_rows and reference.num_rows:
        has = np.asarray(motors["has_reference"].to_pylist(), dtype=bool)
        t = np.asarray(motors["t_sim_s"].to_pylist(), dtype=float)[has]
        flown = np.column_stack([np.asarray(motors[k].to_pylist(), dtype=float)[has]
                                 for k in ("ref_x_m", "ref_y_m", "ref_z_m")])
        planned = ReferenceOnTruth(reference, t)
        dev = np.linalg.norm(flown[planned.mask] - planned.pos, axis=1)
        ticks = len(dev)
        if ticks:
            max_dev = float(dev.max())
            departed = float(np.mean(dev > DEVIATION_M) * 100.0)
    setpoints = log["setpoints"]
    stamps = np.unique(np.asarray(setpoints["t_sim_s"].to_pylist(), dtype=float)) \
        if setpoints.num_rows else np.zeros(0)
    gaps = np.round(np.diff(stamps), 3)  # stamps are whole milliseconds (time_boot_ms)
    after: int | None = None
    latest: float | None = None
    if setpoints.num_rows and "rx_t_sim_s" in setpoints.column_names:
        late = np.round(np.asarray(setpoints["rx_t_sim_s"].to_pylist(), dtype=float)
                        - np.asarray(setpoints["t_sim_s"].to_pylist(), dtype=float), 3)
        after, latest = int(np.sum(late > ARRIVAL_SLACK_S)), float(late.max())
    return Fidelity(run, ticks, max_dev, departed,
                    float(gaps.max()) if len(gaps) else None, int(np.sum(gaps > LATE_GAP_S)),
                    after, latest)


def flights_under(paths: Sequence[Path]) -> list[tuple[str, Path]]:
    """(name, flight folder) of every flight under ``paths``, sorted by name."""
    found: list[tuple[str, Path]] = []
    for root in paths:
        for flight in sorted({p.parent for p in Path(root).rglob("motors-*.parquet")}):
            parts = [p for p in flight.relative_to(root).parts if p != "flight"]  # a fleet: cf<k>
            found.append(("/".join(parts) or Path(root).resolve().name, flight))
    return sorted(found)


def summarise(rows: Sequence[Fidelity]) -> dict[str, float | int]:
    """Counts over flights: departed by > 1 cm / > 5 cm, late streams, the median worst."""
    devs = [r.max_deviation_m for r in rows if r.max_deviation_m is not None]
    return {
        "flights": len(rows),
        "departed_over_1cm": sum(d > DEVIATION_M for d in devs),
        "departed_over_5cm": sum(d > 0.05 for d in devs),
        "with_late_setpoints": sum(r.late_gaps > 0 for r in rows),
        "with_setpoints_after_their_stamp": sum((r.arrived_after_stamp or 0) > 0 for r in rows),
        "median_max_deviation_m": statistics.median(devs) if devs else float("nan"),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="run folders or folders of runs")
    parser.add_argument("--json", type=Path, default=None, help="write every flight's row")
    parser.add_argument("--worst", type=int, default=10, help="list this many worst flights")
    args = parser.parse_args(argv)
    flights = flights_under(args.dirs)
    if not flights:
        parser.error("no flight log (flight/motors-*.parquet) under the folders given")
    rows = [flight_fidelity(flight, name) for name, flight in flights]
    summary = summarise(rows)
    print(f"{summary['flights']} flights: the flown reference more than 1 cm from the planned "
          f"at some tick in {summary['departed_over_1cm']}, more than 5 cm in "
          f"{summary['departed_over_5cm']}; setpoint stamps more than {LATE_GAP_S} s apart in "
          f"{summary['with_late_setpoints']}; setpoints on the bus after their stamp in "
          f"{summary['with_setpoints_after_their_stamp']}; the median flight's largest departure "
          f"{summary['median_max_deviation_m'] * 1000:.1f} mm")
    worst = sorted(rows, key=lambda r: -(r.max_deviation_m or 0.0))[:args.worst]
    print("| flight | largest departure m | ticks > 1 cm | longest setpoint gap s | gaps > 0.3 s "
          "| setpoints after their stamp | latest arrival after its stamp s |")
    print("|---|---|---|---|---|---|---|")
    for r in worst:
        arrival = "–" if r.arrived_after_stamp is None else str(r.arrived_after_stamp)
        latest = "–" if r.latest_arrival_s is None else f"{r.latest_arrival_s:+.2f}"
        print(f"| {r.run} | {r.max_deviation_m or 0.0:.3f} | {r.departed_pct or 0.0:.2f} % | "
              f"{r.longest_setpoint_gap_s or 0.0:.2f} | {r.late_gaps} | {arrival} | {latest} |")
    if args.json is not None:
        args.json.write_text(json.dumps({"summary": summary,
                                         "flights": [asdict(r) for r in rows]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
