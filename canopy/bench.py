"""``canopy bench sim``: the in-process physics floor beside the ``canopy up`` lockstep loop.

(a) :class:`~sim_bridge.physics.VehicleSim` stepped in this process with a constant hover
command (no transport, no controller): the floor. (b) The whole stack as ``canopy up`` runs
it (supervisor router, ``sim_bridge``, ``onboard``, ``ground_station``; ``--speed max``,
flight conditions ``paper``) on a private loopback endpoint, once per controller, with the
vehicle armed and hovering at 1 m so the controller computes every step; a stock Zenoh client
counts ``vehicle/state`` samples (:func:`measure_stack`). Each is reported in control steps
per second and × real time, with its ratio to the floor; best of ``repeats`` runs each (the
2-core box is noisy).

``canopy bench controllers`` (:func:`bench_controllers`): the compute cost per call, median µs,
of each part of the RL control step (observation, policy forward, action mapping, the whole
step) and of the PID step, in this process.
"""

from __future__ import annotations

import logging
import os
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from tqdm import tqdm

from protocol.airframe import CRAZYFLIE_21
from protocol.codec import decode_motor_command, decode_vehicle_state
from protocol.keys import Keys
from protocol.messages import VehicleState
from protocol.px4 import PX4_AUTO_LOITER, MavCmd
from protocol.session import LOCKSTEPS, ZenohConfig, open_session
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


@dataclass(frozen=True, slots=True)
class StackRate:
    """One measurement of the lockstep loop as ``canopy up`` runs it.

    Attributes:
        steps_s: Control steps per second of wall time, counted by the outside client.
        samples: ``vehicle/state`` samples the client counted in the timed window.
        step_span: Step ids the window spans (last minus first; equals ``samples`` when no
            state was lost or re-published).
        altitude_m: Height above home at the end of the window, m (None: disarmed).
        flying: What flew the last motor command seen after the window (``"rl"``, ``"pid"``,
            ``"fallback"``; ``"none"`` when the autopilot flew no reference: disarmed).
    """

    steps_s: float
    samples: int
    step_span: int
    altitude_m: float | None
    flying: str


class _StateCounter:
    """A ``vehicle/state`` callback that counts samples and stamps two of them.

    It does the least work per sample it can (the counting client must not load the two
    cores it measures): one increment and one comparison; only the two marked samples are
    kept, decoded after the window.
    """

    def __init__(self) -> None:
        self.count = 0
        self._mark_at = -1
        self.marks: list[tuple[float, bytes]] = []
        self.done = threading.Event()
        self._end_at = -1
        self.latest: zenoh.Sample | None = None

    def window(self, samples: int) -> None:
        """Stamp the next sample and the one ``samples`` later (then :attr:`done`)."""
        self.marks.clear()
        self.done.clear()
        self._end_at = self.count + 1 + samples
        self._mark_at = self.count + 1

    def __call__(self, sample: zenoh.Sample) -> None:
        n = self.count = self.count + 1
        self.latest = sample
        if n == self._mark_at:
            self.marks.append((time.perf_counter(), sample.payload.to_bytes()))
            if n == self._end_at:
                self.done.set()
            else:
                self._mark_at = self._end_at

    def latest_state(self) -> VehicleState | None:
        """The newest state seen (decoded now)."""
        sample = self.latest
        return None if sample is None else decode_vehicle_state(sample.payload.to_bytes())


def _wait(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError(f"bench sim: timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.01)


def _take_off(session: zenoh.Session, keys: Keys, counter: _StateCounter,
              timeout_s: float, target_system: int = 1) -> float:
    """Arm and take off to ``MIS_TAKEOFF_ALT`` (1 m) over ``mavlink/up``; wait for the hold.

    Talks MAVLink over the bus as any client would (system 245, not a GCS, so the GCS-loss
    failsafe stays unarmed) to MAVLink system ``target_system``; returns the home height, m.
    """
    from ground_station.vehicle_client import VehicleClient

    client = VehicleClient(target_system=target_system)
    lock = threading.Lock()

    def on_down(sample: zenoh.Sample) -> None:
        with lock:
            client.feed(sample.payload.to_bytes(), time.time())

    down = session.declare_subscriber(keys.mavlink_down, on_down)
    up = session.declare_publisher(keys.mavlink_up)
    try:
        # The stub says bool; the object is a MatchingStatus (always truthy): read .matching.
        _wait(lambda: bool(up.matching_status.matching),  # type: ignore[attr-defined]
              timeout_s, "the onboard's mavlink/up")
        _wait(lambda: counter.count > 20, timeout_s, "vehicle states")
        home_z = None

        def ack(command: int, frame: bytes) -> bool:
            up.put(frame)
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                with lock:
                    result = client.acks.get(command)
                if result is not None:
                    return result == 0
                time.sleep(0.01)
            return False

        deadline = time.monotonic() + timeout_s
        while not ack(MavCmd.COMPONENT_ARM_DISARM, client.arm()):
            if time.monotonic() > deadline:
                raise RuntimeError("bench sim: the vehicle refused to arm")
        state = counter.latest_state()
        home_z = state.pos_world_m[2] if state is not None else 0.0
        if not ack(MavCmd.NAV_TAKEOFF, client.takeoff()):
            raise RuntimeError("bench sim: take-off refused")

        def holding() -> bool:
            with lock:
                tel = client.telemetry
                loiter = (tel.px4_main_mode, tel.px4_sub_mode) == tuple(PX4_AUTO_LOITER)
            s = counter.latest_state()
            return loiter and s is not None and abs(s.pos_world_m[2] - home_z - 1.0) < 0.03

        _wait(holding, timeout_s, "the take-off to 1 m to finish")
        return home_z
    finally:
        down.undeclare()
        up.undeclare()


def measure_stack(controller: str, steps: int, *, hover: bool = True,
                  lockstep_link: bool = True, timeout_s: float = 120.0) -> StackRate:
    """Control steps/s of the whole ``canopy up`` stack at ``--speed max``, seen from outside.

    The stack (the supervisor's router in this process; ``sim_bridge``, ``onboard`` with
    ``controller`` and ``ground_station`` as child processes, flight conditions ``paper``)
    runs on a private loopback endpoint and namespace. A stock Zenoh *client* session
    counts ``vehicle/state`` samples; with ``hover`` the vehicle is first armed and taken
    off to 1 m over MAVLink, so the controller computes every step (disarmed, the autopilot
    answers with motors stopped and no controller runs). The rate is ``steps`` samples over
    the wall time between the first and the last of them.

    Args:
        controller: The onboard controller, ``rl`` or ``pid``.
        steps: Samples in the timed window.
        hover: Arm and hover at 1 m before timing (else time the disarmed vehicle).
        lockstep_link: The simulator and the autopilot on their private lockstep link (as
            ``canopy up`` runs them); False: the lockstep over the bus.
        timeout_s: Bound on each wait (start-up, take-off, the window), s.
    """
    from canopy.fly import private_stack
    from canopy.supervisor import StackConfig, Supervisor

    stack = private_stack(f"bench{controller}")
    endpoint = stack.endpoint
    keys = Keys(namespace=stack.namespace)
    api_port, gcs_port = stack.mavlink_ports
    with tempfile.TemporaryDirectory(prefix="canopy-bench-sim-") as logs:
        config = StackConfig(
            endpoint=endpoint, namespace=keys.namespace, vehicle_id=keys.vehicle_id,
            speed=None, controller=controller, log_level="warning", restart=False,
            log_dir=Path(logs), lockstep_link=lockstep_link,
            extra_args={"ground_station": ("--api-port", str(api_port),
                                           "--gcs-port", str(gcs_port))})
        with Supervisor(config) as supervisor:
            if not supervisor.wait_until_alive(timeout_s):
                raise RuntimeError("bench sim: the stack did not come up")
            session = open_session(ZenohConfig.for_client(endpoint))
            counter = _StateCounter()
            sub = session.declare_subscriber(keys.vehicle_state, counter)
            try:
                home_z = _take_off(session, keys, counter, timeout_s) if hover else None
                start = counter.count
                _wait(lambda: counter.count >= start + 100, timeout_s, "the loop to settle")
                counter.window(steps)
                if not counter.done.wait(timeout_s):
                    raise RuntimeError("bench sim: the timed window did not finish")
                (t0, first), (t1, last) = counter.marks
                s0, s1 = decode_vehicle_state(first), decode_vehicle_state(last)
                flying = _flying(session, keys, timeout_s)
            finally:
                sub.undeclare()
                session.close()
    return StackRate(steps_s=steps / (t1 - t0), samples=steps, step_span=s1.step_id - s0.step_id,
                     altitude_m=None if home_z is None else s1.pos_world_m[2] - home_z,
                     flying=flying)


def _flying(session: zenoh.Session, keys: Keys, timeout_s: float) -> str:
    """What flew the next motor command on the bus: ``primary``, ``fallback`` or ``none``."""
    sub = session.declare_subscriber(keys.vehicle_motors, zenoh.handlers.RingChannel(1))
    try:
        deadline = time.monotonic() + timeout_s
        while (sample := sub.try_recv()) is None:
            if time.monotonic() > deadline:
                raise RuntimeError("bench sim: no motor command seen")
            time.sleep(0.001)
    finally:
        sub.undeclare()
    command = decode_motor_command(sample.payload.to_bytes())
    if not command.has_reference:
        return "none"
    return "fallback" if command.fallback else "primary"


def bench_sim(steps: int = 5000, repeats: int = 3, *, hover: bool = True,
              controllers: tuple[str, ...] = ("pid", "rl"),
              locksteps: tuple[str, ...] = LOCKSTEPS) -> dict[str, Any]:
    """The in-process floor and the stack's lockstep loop per controller and lockstep, in one
    run.

    Each repeat measures the floor and then each controller's stack once per lockstep
    (interleaved, so the machine's other load hits all alike); the best of ``repeats`` is
    reported, with every run listed. A stack over the bus is named ``<controller>_bus``.

    Returns:
        ``{"in_process_steps_s": ..., "<name>_steps_s": ..., "<name>_ratio": ...,
        "runs": {...}}``.
    """
    names = {(c, lock): c if lock == "link" else f"{c}_{lock}"
             for c in controllers for lock in locksteps}
    runs: dict[str, list[float]] = {"in_process": [], **{n: [] for n in names.values()}}
    details: dict[str, list[StackRate]] = {n: [] for n in names.values()}
    for _ in tqdm(range(repeats), desc="bench sim", unit="repeat"):
        runs["in_process"].append(measure_in_process(steps))
        for (controller, lock), name in names.items():
            rate = measure_stack(controller, steps, hover=hover, lockstep_link=lock == "link")
            details[name].append(rate)
            runs[name].append(rate.steps_s)
    floor = max(runs["in_process"])
    setup = "armed, hovering at 1 m" if hover else "disarmed"
    print(f"canopy bench sim: best of {repeats} x {steps} control steps "
          f"(flight conditions paper, --speed max, vehicle {setup})")
    print(f"  in-process floor: VehicleSim, constant command    {floor:9.0f} steps/s "
          f"({floor / 100:5.0f}x real time)")
    result: dict[str, Any] = {"in_process_steps_s": floor, "hover": hover, "steps": steps,
                              "repeats": repeats}
    for (controller, lock), name in names.items():
        best = max(runs[name])
        label = f"canopy up, --controller {controller}, lockstep on the {lock}"
        print(f"  {label:<50}{best:9.0f} steps/s ({best / 100:5.0f}x real time)  "
              f"ratio to the floor {best / floor:.3f}")
        result[f"{name}_steps_s"] = best
        result[f"{name}_ratio"] = best / floor
    for name, values in runs.items():
        print(f"  runs {name}: {[round(v) for v in values]}")
    for name in names.values():
        for rate in details[name]:
            alt = "-" if rate.altitude_m is None else f"{rate.altitude_m:.3f} m"
            print(f"  {name}: {rate.samples} samples over {rate.step_span} steps, "
                  f"altitude {alt}, flown by {rate.flying}")
    result["runs"] = runs
    return result


FLEET_SIZES = (1, 2, 4, 8)
"""Fleet sizes ``canopy bench fleet`` measures by default."""


@dataclass(frozen=True, slots=True)
class FleetRate:
    """One measurement of a fleet's lockstep loop (``canopy up --vehicles N``).

    Attributes:
        vehicles: Vehicles in the world.
        steps_s: Lockstep ticks per second of wall time (every vehicle steps each tick),
            counted on ``cf1``'s ``vehicle/state`` by an outside client.
        samples: States counted in the timed window.
        step_span: Step ids the window spans (equals ``samples`` when none was lost).
        min_altitude_m: Lowest vehicle's height above its home at the end, m (all hovering
            at 1 m: the controllers computed every step).
    """

    vehicles: int
    steps_s: float
    samples: int
    step_span: int
    min_altitude_m: float

    @property
    def realtime_factor(self) -> float:
        """Sim seconds per wall second (ticks are 10 ms)."""
        return self.steps_s / 100.0


def measure_fleet(vehicles: int, controller: str, steps: int, *,
                  timeout_s: float = 180.0) -> FleetRate:
    """Ticks/s of a ``canopy up --vehicles N`` stack at ``--speed max``, every vehicle armed
    and hovering at 1 m (taken off together over MAVLink on the bus), seen from outside.

    The stack runs on a private loopback endpoint, namespace and UDP port block, as
    :func:`measure_stack`'s.
    """
    from concurrent.futures import ThreadPoolExecutor

    from canopy.fly import private_stack
    from canopy.supervisor import StackConfig, Supervisor
    from protocol.fleet import fleet_vehicle_ids
    from protocol.session import free_loopback_port_block

    private = private_stack(f"benchfleet{vehicles}")
    endpoint, namespace = private.endpoint, private.namespace
    ids = fleet_vehicle_ids(vehicles)
    all_keys = [Keys(namespace=namespace, vehicle_id=vid) for vid in ids]
    api_base = free_loopback_port_block(vehicles)  # the fleet's API links: a block of N
    gcs_port = private.mavlink_ports[1]
    with tempfile.TemporaryDirectory(prefix="canopy-bench-fleet-") as logs:
        config = StackConfig(
            endpoint=endpoint, namespace=namespace, speed=None, controller=controller,
            log_level="warning", restart=False, log_dir=Path(logs), vehicles=vehicles,
            extra_args={"ground_station": ("--api-port", str(api_base),
                                           "--gcs-port", str(gcs_port))})
        with Supervisor(config) as supervisor:
            if not supervisor.wait_until_alive(timeout_s):
                raise RuntimeError(f"bench fleet: the {vehicles}-vehicle stack did not come up")
            session = open_session(ZenohConfig.for_client(endpoint))
            counters = [_StateCounter() for _ in ids]
            subs = [session.declare_subscriber(k.vehicle_state, c)
                    for k, c in zip(all_keys, counters, strict=True)]
            try:
                with ThreadPoolExecutor(max_workers=vehicles) as pool:
                    homes = list(pool.map(
                        lambda i: _take_off(session, all_keys[i], counters[i], timeout_s,
                                            target_system=i + 1), range(vehicles)))
                counter = counters[0]
                start = counter.count
                _wait(lambda: counter.count >= start + 100, timeout_s, "the loop to settle")
                counter.window(steps)
                if not counter.done.wait(timeout_s):
                    raise RuntimeError("bench fleet: the timed window did not finish")
                (t0, first), (t1, last) = counter.marks
                s0, s1 = decode_vehicle_state(first), decode_vehicle_state(last)
                ends = [c.latest_state() for c in counters]
            finally:
                for sub in subs:
                    sub.undeclare()
                session.close()
    altitude = min((e.pos_world_m[2] - h) if e is not None else float("nan")
                   for e, h in zip(ends, homes, strict=True))
    return FleetRate(vehicles=vehicles, steps_s=steps / (t1 - t0), samples=steps,
                     step_span=s1.step_id - s0.step_id, min_altitude_m=altitude)


def bench_fleet(sizes: tuple[int, ...] = FLEET_SIZES, steps: int = 1000, repeats: int = 1,
                controller: str = "pid", out_dir: Path | None = None) -> dict[str, Any]:
    """Lockstep ticks/s and real-time factor of a hovering fleet for each size in ``sizes``.

    Each repeat measures every size once (interleaved, so the machine's other load hits all
    alike); the best of ``repeats`` is reported, with every run listed. Writes
    ``fleet.json`` into ``out_dir`` when given.

    Returns:
        ``{"controller", "steps", "repeats", "sizes": [{"vehicles", "steps_s",
        "realtime_factor", "vehicle_steps_s", "per_vehicle_cost_ratio", "runs"}, ...]}``.
    """
    runs: dict[int, list[FleetRate]] = {n: [] for n in sizes}
    for _ in tqdm(range(repeats), desc="bench fleet", unit="repeat"):
        for n in sizes:
            runs[n].append(measure_fleet(n, controller, steps))
    print(f"canopy bench fleet: best of {repeats} x {steps} lockstep ticks, --controller "
          f"{controller}, flight conditions paper, --speed max, every vehicle armed and "
          "hovering at 1 m")
    print(f"  {'vehicles':>8}  {'ticks/s':>8}  {'x real time':>11}  {'vehicle-steps/s':>15}  "
          f"{'vs N=1 per vehicle':>18}")
    rows: list[dict[str, Any]] = []
    base: float | None = None
    for n in sizes:
        best = max(runs[n], key=lambda r: r.steps_s)
        base = base if base is not None else best.steps_s * best.vehicles
        vehicle_steps = best.steps_s * n
        row: dict[str, Any] = {
            "vehicles": n, "steps_s": best.steps_s, "realtime_factor": best.realtime_factor,
            "vehicle_steps_s": vehicle_steps, "per_vehicle_cost_ratio": base / vehicle_steps,
            "min_altitude_m": best.min_altitude_m, "runs": [r.steps_s for r in runs[n]],
            "step_spans": [r.step_span for r in runs[n]]}
        rows.append(row)
        print(f"  {n:>8}  {best.steps_s:8.0f}  {best.realtime_factor:10.1f}x  "
              f"{vehicle_steps:15.0f}  {base / vehicle_steps:17.2f}x")
    for row in rows:
        print(f"  runs N={row['vehicles']}: {[round(v) for v in row['runs']]}, lowest vehicle "
              f"{row['min_altitude_m']:.3f} m above home")
    result: dict[str, Any] = {"controller": controller, "steps": steps, "repeats": repeats,
                              "sizes": rows, "load_avg_1min": os.getloadavg()[0]}
    if out_dir is not None:
        import json

        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "fleet.json").write_text(json.dumps(result, indent=2) + "\n")
        print(f"  wrote {out_dir / 'fleet.json'}")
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
                    seeds: int = 3, conditions: list[str] | None = None,
                    policy: str | None = None, lockstep_link: bool = True) -> int:
    """Fly every scenario × controller × conditions × seed; write bench.json/md/png.

    ``policy``: the RL controller's policy (a shipped name or a file; ``None``: the default),
    the same for every flight; each run's report names the one flown. ``lockstep_link``: the
    lockstep on the private link (as ``canopy fly`` does by default); False: over the bus.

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
                   endpoint=endpoint or DEFAULT_ENDPOINT, show=False, conditions=cond,
                   policy=policy, lockstep_link=lockstep_link)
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
