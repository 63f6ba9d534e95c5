"""``canopy bench sim``: PyBullet stepping in-process vs the full lockstep loop over Zenoh.

(a) :class:`~sim_bridge.physics.VehicleSim` stepped in this process with a constant hover
command; (b) the real :class:`~sim_bridge.node.SimNode` loop in this process at ``--speed max``
answered by the real onboard process (``python -m onboard``: autopilot and MAVLink endpoint,
disarmed, so it answers with motors stopped) over Zenoh on a private loopback port. Both
report control steps per second; the ratio is the transport's share. Best of ``repeats`` runs
each (the 2-core box is noisy).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from protocol.airframe import CRAZYFLIE_21
from protocol.keys import Keys
from protocol.session import ZenohConfig, free_loopback_port, open_session
from sim_bridge.node import SimNode, SimNodeConfig
from sim_bridge.physics import VehicleSim


def measure_in_process(steps: int) -> float:
    """Control steps/s of VehicleSim with a constant hover command (no transport)."""
    sim = VehicleSim()
    hover = (CRAZYFLIE_21.hover_rpm,) * 4
    sim.reset((0.0, 0.0, 1.0), motor_rpm=hover)
    start = time.perf_counter()
    for _ in range(steps):
        sim.step(hover)
    elapsed = time.perf_counter() - start
    sim.close()
    return steps / elapsed


def measure_lockstep(steps: int, timeout_s: float = 120.0) -> float:
    """Control steps/s of the SimNode loop answered by a separate onboard process."""
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys(namespace=f"bench{os.getpid()}")
    session = open_session(ZenohConfig(mode="peer", listen=(endpoint,), connect=()))
    sim = VehicleSim()
    node = SimNode(sim, session, keys, SimNodeConfig(speed=None, free_wheel=False,
                                                     max_steps=steps + 100))
    child = subprocess.Popen(
        [sys.executable, "-m", "onboard", "--zenoh-endpoint", endpoint, "--listen", "none",
         "--namespace", keys.namespace, "--log-level", "warning"],
        stdin=subprocess.DEVNULL)
    marks: dict[str, float] = {}

    def watch() -> None:
        # Time steps 100 .. 100 + steps (skip the start-up handshake).
        while sim.step_id < 100 and not node_done.is_set():
            time.sleep(0.0005)
        marks["start"], marks["start_step"] = time.perf_counter(), sim.step_id
        node_done.wait(timeout_s)
        marks["end"], marks["end_step"] = time.perf_counter(), sim.step_id

    node_done = threading.Event()
    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        node.run()
    finally:
        node_done.set()
        watcher.join(timeout=5)
        child.terminate()
        child.wait(timeout=10)
        node.close()
        session.close()
        sim.close()
    return (marks["end_step"] - marks["start_step"]) / (marks["end"] - marks["start"])


def bench_sim(steps: int = 5000, repeats: int = 3) -> dict[str, float]:
    """Run both measurements, print a table, return the numbers."""
    in_process = []
    lockstep = []
    for _ in tqdm(range(repeats), desc="bench sim", unit="repeat"):
        in_process.append(measure_in_process(steps))
        lockstep.append(measure_lockstep(steps))
    a, b = max(in_process), max(lockstep)
    print(f"(a) PyBullet in-process, constant command : {a:9.0f} control steps/s "
          f"({a / 100:.0f}x real time)")
    print(f"(b) lockstep sim_bridge <-> onboard, Zenoh: {b:9.0f} control steps/s "
          f"({b / 100:.0f}x real time)")
    print(f"ratio (b)/(a): {b / a:.3f}   (best of {repeats} x {steps} steps; "
          f"all runs a: {[round(x) for x in in_process]}, b: {[round(x) for x in lockstep]})")
    return {"in_process_steps_s": a, "lockstep_steps_s": b, "ratio": b / a}


HEADLINE = (("completed", "done"), ("collisions", "coll."), ("fallback_engaged", "fallback"),
            ("targets_inspected", "targets"),
            ("tracking_err_rmse_m", "tracking RMSE m"), ("tracking_err_p95_m", "tracking p95 m"),
            ("yaw_tracking_err_rmse_deg", "yaw RMSE °"),
            ("cross_track_rmse_m", "cross-track RMSE m"), ("min_clearance_m", "clearance m"),
            ("view_pose_err_m", "view-pose p95 m (worst)"),
            ("view_pose_err_deg", "view-pose p95 ° (worst)"),
            ("view_pose_settle_s", "settle s (worst)"),
            ("radial_err_rmse_m", "radial RMSE m"), ("pointing_err_rmse_deg", "pointing RMSE °"),
            ("altitude_err_max_m", "alt. err max m"), ("yaw_coverage_deg", "yaw coverage °"),
            ("duration_sim_s", "sim s"), ("realtime_factor", "× real time"))
"""The columns of the benchmark table: (report key, header)."""


def _cell(value: object) -> str:
    if value is None:
        return "–"
    if isinstance(value, list):
        value = max(value) if value else None
        return _cell(value)
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e6:
        return str(int(value))
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 10 else f"{value:.1f}"
    return str(value)


BENCH_SCHEMA_VERSION = 2
"""Version of ``bench.json``'s layout."""


def aggregate(values: list[Any]) -> dict[str, Any] | None:
    """One bench cell over the seeds: median, min and max of the numbers (lists: their max).

    Booleans aggregate to ``{"all": ..., "count": n_true, "n": n}``; None values are left out
    (a metric that does not apply), so an all-None column is None.
    """
    flat = [_worst(v) if isinstance(v, list) else v for v in values]
    flat = [v for v in flat if v is not None]
    if not flat:
        return None
    if all(isinstance(v, bool) for v in flat):
        return {"all": all(flat), "count": sum(flat), "n": len(flat)}
    never = sum(1 for v in flat if v == float("inf"))
    numbers = sorted(float(v) for v in flat if v != float("inf"))
    if not numbers:
        return {"never": never, "n": len(flat)}
    cell: dict[str, Any] = {"median": float(np.median(numbers)), "min": numbers[0],
                            "max": numbers[-1], "n": len(flat)}
    if never:
        cell["never"] = never  # runs where some target never reached/settled
    return cell


def _worst(values: list[Any]) -> Any:
    """The largest of a per-target list; None when any target has none (never reached)."""
    if not values:
        return None
    if any(v is None for v in values):
        return float("inf")
    return max(values)


def bench_scenarios(scenarios: list[str], controllers: list[str], out_dir: Path,
                    speed: float | None = None, endpoint: str | None = None, *,
                    seeds: int = 3, conditions: list[str] | None = None) -> int:
    """Fly every scenario × controller × conditions × seed; write bench.json/md/png.

    Each cell of the table is the median with min–max over the seeds; ``bench.json`` keeps
    every run's full report. A run that did not complete, collided or whose runtime-assurance
    backup flew (``fallback_engaged``) counts as failed and is marked in the table.
    """
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from canopy.fly import fly
    from protocol.conditions import DEFAULT_CONDITIONS
    from protocol.session import DEFAULT_ENDPOINT

    conds = conditions or [DEFAULT_CONDITIONS]
    out_dir.mkdir(parents=True, exist_ok=True)
    runs: list[dict[str, Any]] = []
    failures = 0
    grid = [(c, s, k, seed) for c in conds for s in scenarios for k in controllers
            for seed in range(seeds)]
    for cond, scenario, controller, seed in tqdm(grid, desc="bench", unit="flight"):
        name = Path(cond).stem
        run_dir = out_dir / name / f"{scenario}-{controller}-s{seed}"
        code = fly(scenario, controller=controller, speed=speed, out_dir=run_dir, seed=seed,
                   endpoint=endpoint or DEFAULT_ENDPOINT, show=False, conditions=cond)
        report = json.loads((run_dir / "report.json").read_text())
        report["seed"] = seed
        ok = code == 0 and not report.get("fallback_engaged")
        report["bench_failed"] = not ok
        failures += not ok
        runs.append(report)
    cells = []
    for cond in conds:
        name = Path(cond).stem
        for scenario in scenarios:
            for controller in controllers:
                group = [r for r in runs if r["conditions"]["name"] == name
                         and r["scenario"] == scenario and r["controller"] == controller]
                cell: dict[str, Any] = {"conditions": name, "scenario": scenario,
                                        "controller": controller, "seeds": len(group),
                                        "failed_seeds": [r["seed"] for r in group
                                                         if r["bench_failed"]]}
                for key, _h in HEADLINE:
                    cell[key] = aggregate([r.get(key) for r in group])
                cells.append(cell)
    (out_dir / "bench.json").write_text(json.dumps(
        {"schema_version": BENCH_SCHEMA_VERSION, "seeds": seeds, "conditions": conds,
         "cells": cells, "runs": runs}, indent=1))
    text = bench_tables(cells, [Path(c).stem for c in conds], seeds)
    (out_dir / "bench.md").write_text(text)
    print(text)
    keys = (("tracking_err_rmse_m", "tracking error RMSE (m)"),
            ("cross_track_rmse_m", "cross-track RMSE (m)"),
            ("min_clearance_m", "min clearance (m)"))
    fig, axes = plt.subplots(1, 3, figsize=(14, 4), dpi=100)
    for ax, (key, label) in zip(axes, keys, strict=True):
        names = [f"{c['scenario']}\n{c['controller']}\n{c['conditions']}" for c in cells]
        med = [(c[key] or {}).get("median", 0.0) for c in cells]
        lo = [m - (c[key] or {}).get("min", m) for m, c in zip(med, cells, strict=True)]
        hi = [(c[key] or {}).get("max", m) - m for m, c in zip(med, cells, strict=True)]
        ax.bar(names, med, yerr=[lo, hi], capsize=2,
               color=["tab:blue" if c["controller"] == "rl" else "tab:gray" for c in cells])
        ax.set_title(label)
        ax.tick_params(axis="x", labelsize=6)
    fig.tight_layout()
    fig.savefig(out_dir / "bench.png")
    plt.close(fig)
    print(f"wrote {out_dir / 'bench.json'}, bench.md, bench.png")
    return 0 if failures == 0 else 1


def bench_tables(cells: list[dict[str, Any]], conditions: list[str], seeds: int) -> str:
    """The Markdown tables of ``bench.md``: one per conditions, a row per scenario × controller."""
    tables = []
    for name in conditions:
        header = "| scenario | controller | " + " | ".join(h for _k, h in HEADLINE) + " |"
        lines = [f"Conditions `{name}`, {seeds} seeds (median, min–max; yes/no columns: "
                 "runs out of the seeds):", "", header, "|" + "---|" * (len(HEADLINE) + 2)]
        for c in cells:
            if c["conditions"] != name:
                continue
            mark = f" **FAILED seeds {c['failed_seeds']}**" if c["failed_seeds"] else ""
            lines.append(f"| {c['scenario']} | {c['controller']}{mark} | "
                         + " | ".join(_agg_cell(c[k]) for k, _h in HEADLINE) + " |")
        tables.append("\n".join(lines) + "\n")
    return "\n".join(tables)


def _agg_cell(cell: dict[str, Any] | None) -> str:
    if cell is None:
        return "–"
    if "all" in cell:
        return f"{cell['count']}/{cell['n']}"
    never = f" ({cell['never']} never)" if cell.get("never") else ""
    if "median" not in cell:
        return f"never{never}"
    med, lo, hi = cell["median"], cell["min"], cell["max"]
    if lo == hi:
        return _cell(med) + never
    return f"{_cell(med)} ({_cell(lo)}–{_cell(hi)}){never}"


def bench_controllers(steps: int = 20000) -> dict[str, float]:
    """Per-step compute time (µs) of the onboard controllers, on a hovering vehicle's state."""
    import math

    from onboard.controllers.base import Reference
    from onboard.controllers.pid import CascadedPidController

    sim = VehicleSim()
    state = sim.reset((0.0, 0.0, 1.0), motor_rpm=(CRAZYFLIE_21.hover_rpm,) * 4)
    reference = Reference(pos_world_m=(0.3, -0.2, 1.1), yaw_enu_rad=math.radians(30.0))
    results = {}
    controllers: list[tuple[str, object]] = [("pid", CascadedPidController())]
    try:
        from onboard.policy import RlController

        rl = RlController()
        controllers.append(("rl", rl))
        obs = np.zeros(17)
        start = time.perf_counter()
        for _ in range(steps):
            rl.policy.act(obs)
        results["rl_policy_forward_us"] = (time.perf_counter() - start) / steps * 1e6
    except (ImportError, FileNotFoundError) as exc:
        print(f"(no RL policy: {exc})")
    for name, controller in controllers:
        compute = controller.compute  # type: ignore[attr-defined]
        for _ in range(200):
            compute(state, reference, 0.0)
        start = time.perf_counter()
        for k in range(steps):
            compute(state, reference, k * 0.01)
        results[f"{name}_step_us"] = (time.perf_counter() - start) / steps * 1e6
    sim.close()
    for key, value in results.items():
        print(f"{key:<24} {value:8.1f} µs")
    return results
