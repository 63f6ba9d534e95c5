"""Does a change keep the flights' metrics within the run-to-run spread? (issue 9's check)

Compares `canopy bench` outputs of the tree before a change (two or more runs) with the tree
after it (one or more runs), scenario × controller, on the report metrics both trees write,
by the issue's rule: a value of a candidate run is *inside* when it lies in
``[min(a, b) − |a − b|, max(a, b) + |a − b|]`` of a reference pair (a, b). Because a band
drawn from two runs is itself noisy, every pair of "before" runs is also scored against the
remaining "before" runs (the placebo: the unchanged tree against itself), so the count of the
"after" runs can be read against what the rule gives when nothing changed.

    python benchmarks/behaviour_spread.py --before B1 B2 B3 --after A1 A2 [--markdown]

Each directory is a `canopy bench --out` folder (``<scenario>-<controller>/report.json`` or
``<conditions>/<scenario>-<controller>-s<seed>/report.json``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
from collections.abc import Sequence
from pathlib import Path

SCENARIOS = ("forest", "view-poses", "scan", "circle", "helix")
CONTROLLERS = ("rl", "pid")
METRICS = ("completed", "collisions", "targets_inspected", "duration_sim_s", "pos_err_rmse_m",
           "pos_err_max_m", "yaw_err_rmse_deg", "cross_track_rmse_m", "cross_track_max_m",
           "min_clearance_m", "view_pose_err_m", "view_pose_err_deg", "radial_err_rmse_m",
           "pointing_err_rmse_deg", "altitude_err_max_m", "yaw_coverage_deg")
"""The metrics both the old and the restructured tree report (old definitions)."""

Key = tuple[str, str, str]


def _report(run: Path, scenario: str, controller: str) -> dict[str, object] | None:
    name = f"{scenario}-{controller}"
    hits = sorted(p for p in run.rglob("report.json")
                  if p.parent.name == name or p.parent.name.startswith(f"{name}-s"))
    return json.loads(hits[0].read_text()) if hits else None


def _number(value: object) -> float | None:
    """A metric as one number (a per-target list: its largest entry; None: absent)."""
    if isinstance(value, list):
        numbers = [v for v in value if isinstance(v, int | float)]
        return float(max(numbers)) if numbers else None
    if isinstance(value, bool | int | float):
        return float(value)
    return None


def values(run: Path) -> dict[Key, float]:
    """Every (scenario, controller, metric) → value of one bench run."""
    out: dict[Key, float] = {}
    for scenario, controller in itertools.product(SCENARIOS, CONTROLLERS):
        report = _report(run, scenario, controller)
        if report is None:
            continue
        for metric in METRICS:
            number = _number(report.get(metric))
            if number is not None:
                out[(scenario, controller, metric)] = number
    return out


def outside(a: dict[Key, float], b: dict[Key, float], candidate: dict[Key, float]
            ) -> tuple[int, list[Key]]:
    """How many values the pair (a, b) and the candidate share, and those outside the band."""
    shared = [k for k in a if k in b and k in candidate]
    bad = []
    for key in shared:
        x, y, z = a[key], b[key], candidate[key]
        spread = abs(x - y)
        if not min(x, y) - spread - 1e-9 <= z <= max(x, y) + spread + 1e-9:
            bad.append(key)
    return len(shared), bad


def report(before: Sequence[Path], after: Sequence[Path]) -> str:
    """The Markdown table of every reference pair against every other run, and the mean shift
    of the continuous metrics (after − before, relative) beside the before runs' spread."""
    runs = {f"before{i + 1}": values(p) for i, p in enumerate(before)}
    runs |= {f"after{i + 1}": values(p) for i, p in enumerate(after)}
    lines = ["| reference pair | candidate | values | outside the pair's band |",
             "|---|---|---|---|"]
    pairs = list(itertools.combinations([n for n in runs if n.startswith("before")], 2))
    if len(after) >= 2:
        pairs.append(("after1", "after2"))
    for r1, r2 in pairs:
        for name in runs:
            if name in (r1, r2):
                continue
            n, bad = outside(runs[r1], runs[r2], runs[name])
            if n:
                lines.append(f"| {r1}, {r2} | {name} | {n} | {len(bad)} "
                             f"({100 * len(bad) / n:.0f} %) |")
    lines += ["", "| metric | cells | mean shift after − before | sd of the shifts | "
              "before runs' own sd (median) |", "|---|---|---|---|---|"]
    for metric in METRICS[3:]:
        shifts, spreads = [], []
        for scenario, controller in itertools.product(SCENARIOS, CONTROLLERS):
            key = (scenario, controller, metric)
            b = [runs[n][key] for n in runs if n.startswith("before") and key in runs[n]]
            a = [runs[n][key] for n in runs if n.startswith("after") and key in runs[n]]
            if len(b) < 2 or not a or statistics.mean(b) == 0.0:
                continue
            mean_b = statistics.mean(b)
            shifts.append((statistics.mean(a) - mean_b) / abs(mean_b))
            spreads.append(statistics.stdev(b) / abs(mean_b))
        if len(shifts) >= 2:
            lines.append(f"| {metric} | {len(shifts)} | {100 * statistics.mean(shifts):+.2f} % "
                         f"| {100 * statistics.stdev(shifts):.2f} % "
                         f"| {100 * statistics.median(spreads):.2f} % |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the comparison (exit 0; this is a measurement, the reading is the user's)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, nargs="+", required=True)
    parser.add_argument("--after", type=Path, nargs="+", required=True)
    ns = parser.parse_args(argv)
    if len(ns.before) < 2:
        parser.error("--before needs at least two runs (the band is drawn from a pair)")
    missing = [p for p in (*ns.before, *ns.after) if not p.is_dir()]
    if missing:
        parser.error(f"not a directory: {', '.join(map(str, missing))}")
    print(report(ns.before, ns.after))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
