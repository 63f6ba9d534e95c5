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
machine.

Then the same runs flown at each worker count are compared with the first count's
(:func:`canopy.campaign.compare_runs`: the exact keys equal, the continuous metrics within
10 % plus 2 mm / 0.1° / 0.2 s), with each run's tracking RMSE and view-pose p95 side by side:
whether flights sharing the machine fly as a flight alone does. Results in
``<out>/bench_campaign.json``.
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


def measure(scenario: Path, controller: str, conditions: str, flights: int,  # noqa: PLR0917
            workers: int, out: Path) -> dict[str, Any]:
    """One campaign of ``flights`` seeds on ``workers`` workers: its throughput and flights."""
    from canopy.campaign import read_results

    out.mkdir(parents=True, exist_ok=True)
    path = out / "campaign.toml"
    path.write_text(f"""[campaign]
name = "bench-w{workers}"
scenarios = ["{scenario.resolve()}"]
controllers = ["{controller}"]
conditions = ["{conditions}"]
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
                statistics.median(r["realtime_factor"] for r in rows), 2),
            "runs": {r["run_id"]: {k: r[k] for k in ("tracking_err_rmse_m", "view_pose_err_m")}
                     for r in rows},
            "rows": rows}


def compare(first: dict[str, Any], other: dict[str, Any]) -> dict[str, Any]:
    """The runs of ``other`` against the same runs of ``first``: the differences beyond
    :func:`canopy.campaign.compare_runs`'s band, and the per-run metric pairs."""
    from canopy.campaign import compare_runs

    pairs = {run_id: {k: (m[k], other["runs"][run_id][k]) for k in m}
             for run_id, m in first["runs"].items() if run_id in other["runs"]}
    return {"workers": (first["workers"], other["workers"]),
            "beyond_band": compare_runs(first["rows"], other["rows"]), "pairs": pairs}


def _f(x: float | None) -> str:
    return "–" if x is None else f"{x:.4f}"


def _pct(a: float | None, b: float | None) -> str:
    return "–" if a is None or b is None or a == 0 else f"{100.0 * (b - a) / a:+.0f} %"


def main(argv: list[str] | None = None) -> int:
    """Measure and print the table; write ``bench_campaign.json``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flights", type=int, default=4, help="flights per worker count")
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    parser.add_argument("--scenario", type=Path, default=HOP, help="mission file to fly")
    parser.add_argument("--controller", default="pid", choices=["rl", "pid"])
    parser.add_argument("--conditions", default="paper", help="flight conditions preset")
    parser.add_argument("--out", type=Path, default=Path("runs/bench-campaign"))
    args = parser.parse_args(argv)
    from protocol.provenance import git_rev

    results = [measure(args.scenario, args.controller, args.conditions, args.flights, int(w),
                       args.out / f"w{w}") for w in args.workers.split(",")]
    print("| workers | flights | wall s | flights/h | passed | one flight's wall s (median) "
          "| × real time (median) |\n|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['workers']} | {r['flights']} | {r['wall_s']} | {r['flights_per_hour']} | "
              f"{r['passed']}/{r['flights']} | {r['flight_wall_s_median']} | "
              f"{r['realtime_factor_median']} |")
    comparisons = [compare(results[0], r) for r in results[1:]]
    for c in comparisons:
        a, b = c["workers"]
        print(f"\n{b} workers against {a} ({args.controller}, {args.conditions}): "
              f"{len(c['beyond_band'])} differences beyond the band"
              + "".join(f"\n- {p}" for p in c["beyond_band"]))
        print(f"\n| run | tracking RMSE m, {a} / {b} workers | Δ | view-pose p95 m (worst), "
              f"{a} / {b} | Δ |\n|---|---|---|---|---|")
        for run_id, m in c["pairs"].items():
            (ta, tb), (va, vb) = m["tracking_err_rmse_m"], m["view_pose_err_m"]
            print(f"| {run_id} | {_f(ta)} / {_f(tb)} | {_pct(ta, tb)} | {_f(va)} / {_f(vb)} "
                  f"| {_pct(va, vb)} |")
    for r in results:
        del r["rows"]
    (args.out / "bench_campaign.json").write_text(json.dumps(
        {"git_rev": git_rev(short=True), "scenario": str(args.scenario),
         "controller": args.controller, "conditions": args.conditions,
         "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
         "results": results, "comparisons": comparisons}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
