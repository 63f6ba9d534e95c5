"""Campaign throughput: flights per hour of ``canopy campaign`` with 1 and 2 local workers
(issue 15, item 5).

Usage::

    .venv/bin/python benchmarks/bench_campaign.py [--flights 4] [--workers 1,2]
        [--scenario benchmarks/campaign/hop.toml] [--controller pid] [--out runs/bench-campaign]

For each worker count, a fresh campaign of ``--flights`` seeds of one scenario (default the
hop, the shortest flight: take-off, one view pose, landing) runs as ``canopy campaign FILE
--workers N`` in a new out folder; throughput is the flights over the command's wall time
(start-up, every flight in its own stack, the results and plots included), per hour. Also
printed: the median wall time of one flight (report.json's ``wall_s``: stack up to report)
and its real-time factor, which show how much the workers slow each other down on this
machine. Results in ``<out>/bench_campaign.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HOP = Path(__file__).resolve().parent / "campaign" / "hop.toml"


def measure(scenario: Path, controller: str, flights: int, workers: int,
            out: Path) -> dict[str, Any]:
    """One campaign of ``flights`` seeds on ``workers`` workers: its throughput and flights."""
    from canopy.campaign import read_results

    out.mkdir(parents=True, exist_ok=True)
    path = out / "campaign.toml"
    path.write_text(f"""[campaign]
name = "bench-w{workers}"
scenarios = ["{scenario.resolve()}"]
controllers = ["{controller}"]
seeds = {list(range(flights))}
out = "{(out / "out").resolve()}"
""")
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "canopy", "campaign", str(path), "--workers",
                           str(workers)], capture_output=True, text=True, check=False)
    wall_s = time.monotonic() - started
    if proc.returncode != 0:
        raise SystemExit(f"the campaign failed ({proc.returncode}):\n{proc.stdout[-3000:]}"
                         f"{proc.stderr[-3000:]}")
    rows = read_results(out / "out")
    return {"workers": workers, "flights": len(rows), "wall_s": round(wall_s, 1),
            "flights_per_hour": round(len(rows) / wall_s * 3600.0, 1),
            "passed": sum(r["passed"] for r in rows),
            "flight_wall_s_median": round(statistics.median(r["wall_s"] for r in rows), 1),
            "realtime_factor_median": round(
                statistics.median(r["realtime_factor"] for r in rows), 2)}


def main(argv: list[str] | None = None) -> int:
    """Measure and print the table; write ``bench_campaign.json``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flights", type=int, default=4, help="flights per worker count")
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    parser.add_argument("--scenario", type=Path, default=HOP, help="mission file to fly")
    parser.add_argument("--controller", default="pid", choices=["rl", "pid"])
    parser.add_argument("--out", type=Path, default=Path("runs/bench-campaign"))
    args = parser.parse_args(argv)
    from protocol.provenance import git_rev

    results = [measure(args.scenario, args.controller, args.flights, int(w),
                       args.out / f"w{w}") for w in args.workers.split(",")]
    print("| workers | flights | wall s | flights/h | passed | one flight's wall s (median) "
          "| × real time (median) |\n|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['workers']} | {r['flights']} | {r['wall_s']} | {r['flights_per_hour']} | "
              f"{r['passed']}/{r['flights']} | {r['flight_wall_s_median']} | "
              f"{r['realtime_factor_median']} |")
    (args.out / "bench_campaign.json").write_text(json.dumps(
        {"git_rev": git_rev(short=True), "scenario": str(args.scenario),
         "controller": args.controller, "date": time.strftime("%Y-%m-%d %H:%M UTC",
                                                              time.gmtime()),
         "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
