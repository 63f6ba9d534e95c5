"""``canopy bench sim``: PyBullet stepping in-process vs the full lockstep loop over Zenoh.

(a) :class:`~sim_bridge.physics.VehicleSim` stepped in this process with a constant hover
command; (b) the real :class:`~sim_bridge.node.SimNode` loop in this process at ``--speed max``
answered by the real onboard process (``python -m onboard``: autopilot and MAVLink endpoint,
disarmed, so it answers with motors stopped) over Zenoh on a private loopback port. Both
report control steps per second; the ratio is the transport's share. Best of ``repeats`` runs
each (the 2-core box is noisy). With ``--secure`` (c) the same loop over the secure bus — mutual
TLS on the link and both sessions enforcing the stack's access control (certificates made in a
temporary folder) — measured in the same repeats, interleaved with (b), so (c)/(b) compares
like with like.

``canopy bench controllers`` (:func:`bench_controllers`): the compute cost per call, median µs,
of each part of the RL control step (observation, policy forward, action mapping, the whole
step) and of the PID step, in this process.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from protocol.airframe import CRAZYFLIE_21
from protocol.keys import Keys
from protocol.security import ROLE_SIM, Security, TlsIdentity
from protocol.session import ZenohConfig, free_loopback_port, open_session
from sim_bridge.node import SimNode, SimNodeConfig
from sim_bridge.physics import VehicleSim

logger = logging.getLogger(__name__)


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


def measure_lockstep(steps: int, timeout_s: float = 120.0,
                     certs_dir: Path | None = None) -> float:
    """Control steps/s of the SimNode loop answered by a separate onboard process.

    ``certs_dir``: run the link over the secure bus with the certificates there (made by
    :func:`canopy.certs.init_certs`); None: the open bus. ``timeout_s``: limit, s.
    """
    port = free_loopback_port()
    keys = Keys(namespace=f"bench{os.getpid()}")
    security = None
    certs_args: list[str] = []
    if certs_dir is not None:
        security = Security(TlsIdentity.from_dir(certs_dir, ROLE_SIM), keys.namespace,
                            (keys.vehicle_id,))
        certs_args = ["--certs", str(certs_dir)]
    config = ZenohConfig(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), connect=())
    config = config.secured(security)
    session = open_session(config)
    sim = VehicleSim()
    node = SimNode(sim, session, keys, SimNodeConfig(speed=None, free_wheel=False,
                                                     max_steps=steps + 100))
    child = subprocess.Popen(
        [sys.executable, "-m", "onboard", "--zenoh-endpoint", config.listen[0],
         "--listen", "none", "--namespace", keys.namespace, "--log-level", "warning",
         *certs_args],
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


def bench_sim(steps: int = 5000, repeats: int = 3, secure: bool = False) -> dict[str, float]:
    """Run the measurements, print a table, return the numbers (control steps/s).

    ``secure``: also (c), the lockstep over the secure bus, interleaved with (b).
    """
    from canopy.certs import init_certs

    in_process = []
    lockstep = []
    secured: list[float] = []
    with tempfile.TemporaryDirectory(prefix="canopy-bench-certs-") as tmp:
        certs_dir = Path(tmp)
        if secure:
            init_certs(certs_dir)
        for _ in tqdm(range(repeats), desc="bench sim", unit="repeat"):
            in_process.append(measure_in_process(steps))
            lockstep.append(measure_lockstep(steps))
            if secure:
                secured.append(measure_lockstep(steps, certs_dir=certs_dir))
    a, b = max(in_process), max(lockstep)
    print(f"(a) PyBullet in-process, constant command : {a:9.0f} control steps/s "
          f"({a / 100:.0f}x real time)")
    print(f"(b) lockstep sim_bridge <-> onboard, Zenoh: {b:9.0f} control steps/s "
          f"({b / 100:.0f}x real time)")
    result = {"in_process_steps_s": a, "lockstep_steps_s": b, "ratio": b / a}
    if secure:
        c = max(secured)
        print(f"(c) the same over mutual TLS + ACL        : {c:9.0f} control steps/s "
              f"({c / 100:.0f}x real time)")
        print(f"ratio (c)/(b): {c / b:.3f}   (secure vs open bus; all runs c: "
              f"{[round(x) for x in secured]})")
        result.update(secure_lockstep_steps_s=c, secure_ratio=c / b)
    print(f"ratio (b)/(a): {b / a:.3f}   (best of {repeats} x {steps} steps; "
          f"all runs a: {[round(x) for x in in_process]}, b: {[round(x) for x in lockstep]})")
    return result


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

    from canopy.fly import EXIT_INTERRUPTED, fly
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
        if code == EXIT_INTERRUPTED:  # Ctrl-C / SIGTERM: the whole bench stops, not one flight
            logger.warning("interrupted: the bench stops after %d of %d flights", len(runs),
                           len(grid))
            raise SystemExit(EXIT_INTERRUPTED)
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


CONTROLLER_BENCH_SCHEMA_VERSION = 1
"""Version of ``controllers.json``'s layout."""

CONTROLLER_PARTS = (
    ("observation_us", "RL observation (scalar builder, flight)"),
    ("observation_batched_us", "RL observation (batched builder, one vehicle)"),
    ("forward_us", "RL policy forward (numpy, flight)"),
    ("forward_torch_us", "RL policy forward (torch, one observation)"),
    ("action_map_us", "RL action -> rpm (scalar, flight)"),
    ("rl_step_us", "RL step (integrator, observation, forward, rpm)"),
    ("pid_step_us", "PID step (cascaded controller)"),
)
"""The rows of ``canopy bench controllers``: (result key, label)."""


def median_call_us(fn: Callable[[], object], *, calls: int, block: int) -> float:
    """Median per-call wall time of ``fn``, µs, over ``calls // block`` timed blocks (≥ 1).

    Each block's time divided by its ``block`` calls is one sample (two clock reads per block,
    not per call); the median over the blocks resists the other load on the machine. One
    block of untimed calls warms up first.
    """
    block = max(1, min(block, calls))
    for _ in range(block):
        fn()
    samples = []
    for _ in range(max(1, calls // block)):
        start = time.perf_counter_ns()
        for _ in range(block):
            fn()
        samples.append((time.perf_counter_ns() - start) / block / 1e3)
    return float(np.median(samples))


def bench_controllers(calls: int = 20000, block: int = 100,
                      out_dir: Path | None = None) -> dict[str, float]:
    """Per-call compute time (µs, medians) of each part of the RL step and of the PID step.

    The parts run on one fixed state of a vehicle hovering 2 cm from a slowly moving
    reference (so the integrator and the ``track`` feed-forward run), with the default flying
    policy; the batched builder and the torch forward are timed on the same inputs for
    comparison. Prints a table and, with ``out_dir``, writes ``controllers.json`` there.

    Args:
        calls: Timed calls of each part.
        block: Calls per timed block (:func:`median_call_us`).
        out_dir: Where to write ``controllers.json`` (None: nowhere).

    Returns:
        ``{key: µs}`` for the keys of :data:`CONTROLLER_PARTS` that ran (no policy: PID only).
    """
    import json

    from onboard.controllers.base import Reference
    from onboard.controllers.pid import CascadedPidController
    from protocol.frames import quat_xyzw_from_euler_rad
    from protocol.messages import VehicleState
    from protocol.provenance import git_rev

    qx, qy, qz, qw = quat_xyzw_from_euler_rad(0.02, -0.04, 0.5).tolist()
    state = VehicleState(0, 0.0, (0.3, -0.2, 1.08), (0.01, -0.005, 0.0), (qx, qy, qz, qw),
                         (0.02, -0.01, 0.05), (CRAZYFLIE_21.hover_rpm,) * 4)
    reference = Reference(pos_world_m=(0.3, -0.2, 1.1), yaw_enu_rad=0.5,
                          vel_world_m_s=(0.0, 0.0, 0.005), acc_world_m_s2=(0.0, 0.0, 0.02),
                          yaw_rate_enu_rad_s=0.05)
    results: dict[str, float] = {}
    policy_name = None

    def timed(key: str, fn: Callable[[], object]) -> None:
        results[key] = median_call_us(fn, calls=calls, block=block)

    try:
        from onboard.action import action_to_rpm_scalar
        from onboard.observation import build_observation_scalar, observation_from_state
        from onboard.policy import DEFAULT_POLICY, Policy, RlController, policy_path

        policy = Policy.load(policy_path(DEFAULT_POLICY))
        policy_name = DEFAULT_POLICY
    except (ImportError, FileNotFoundError) as exc:
        print(f"(no RL policy: {exc})")
    else:
        rl = RlController(policy)
        tracks = policy.observation.tracks
        feed_forward: dict[str, Any] = {
            "target_vel_world_m_s": reference.vel_world_m_s,
            "target_yaw_rate_rad_s": reference.yaw_rate_enu_rad_s,
            "target_acc_world_m_s2": reference.acc_world_m_s2} if tracks else {}
        last_action = (0.01, -0.02, 0.03, 0.0)
        obs = build_observation_scalar(
            pos_world_m=state.pos_world_m, vel_world_m_s=state.vel_world_m_s,
            quat_world_xyzw=state.quat_world_xyzw, omega_body_rad_s=state.omega_body_rad_s,
            target_pos_world_m=reference.pos_world_m, target_yaw_enu_rad=reference.yaw_enu_rad,
            last_action=last_action, **feed_forward)
        action = policy.act_single(obs)
        timed("observation_us", lambda: build_observation_scalar(
            pos_world_m=state.pos_world_m, vel_world_m_s=state.vel_world_m_s,
            quat_world_xyzw=state.quat_world_xyzw, omega_body_rad_s=state.omega_body_rad_s,
            target_pos_world_m=reference.pos_world_m, target_yaw_enu_rad=reference.yaw_enu_rad,
            last_action=last_action, **feed_forward))
        timed("observation_batched_us", lambda: observation_from_state(
            state, reference.pos_world_m, reference.yaw_enu_rad, last_action, **feed_forward))
        timed("forward_us", lambda: policy.act_single(obs))
        obs_array = np.asarray(obs)
        timed("forward_torch_us", lambda: policy.act(obs_array))
        timed("action_map_us", lambda: action_to_rpm_scalar(action, rl.params))
        timed("rl_step_us", lambda: rl.compute(state, reference, 0.0))
    pid = CascadedPidController()
    timed("pid_step_us", lambda: pid.compute(state, reference, 0.0))

    print(f"canopy bench controllers: median µs per call ({calls} calls in blocks of "
          f"{block}; policy {policy_name or 'none'})")
    for key, label in CONTROLLER_PARTS:
        if key in results:
            print(f"  {label:<48} {results[key]:8.2f}")
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / "controllers.json"
        path.write_text(json.dumps(
            {"schema_version": CONTROLLER_BENCH_SCHEMA_VERSION, "statistic": "median",
             "unit": "us", "calls": calls, "block": block, "policy": policy_name,
             "git_rev": git_rev(), "results": results}, indent=1) + "\n")
        print(f"wrote {path}")
    return results
