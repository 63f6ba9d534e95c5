"""``canopy fly``: the main job — start the stack, fly one mission, write a report, stop.

The run folder (default ``runs/<scenario>-<controller>-<time>/``) holds ``report.json``,
``flight/`` (the flight log, with ``plan.json`` and a copy of the forest, so
``canopy plot`` needs nothing else), ``figures/``, ``logs/`` (each process's output) and
``state/`` (the run's own state directory: nothing a GCS set in another run applies).
Exit codes: 0 the mission completed, 1 it failed (collision, timeout, planning failure,
the report says which), 2 bad input, 130 interrupted (SIGINT/SIGTERM: the vehicle was landed
first; the report says so).

``--via mission`` flies the plan as an uploaded MAVLink mission instead of offboard streaming
(:mod:`ground_station.mission_upload`); the report says ``via`` and, since such a flight has no
planned time-indexed reference, its metrics are those of
:func:`canopy.metrics.mission_flight_metrics`, with ``metrics_null_reason`` saying which are
null and why (None for an offboard flight).

A **fleet mission** (``vehicles`` = N > 1, e.g. ``fleet-gap``, ``fleet-forest``) starts the
stack with N vehicles at the mission's start poses (one recorder per vehicle); the ground
station plans the fleet (:func:`ground_station.fleet.plan_fleet`) and flies every vehicle's
plan at once (:mod:`ground_station.fleet_executor`: every vehicle takes off and holds its
first pose in offboard, then all references are released at one sim time). ``flight/`` then
holds ``fleet.json`` and per vehicle ``cf<k>/`` (its log, ``plan.json``, the forest);
``report.json`` has the keys of a single report summed or combined over the vehicles (the
tracking metrics per vehicle only: ``metrics_null_reason`` says so) plus
:data:`FLEET_REPORT_KEYS`; ``figures/top_view.png`` shows every vehicle's flown path. The run
completes (exit 0) only when every vehicle completed without a collision; a collision of any
vehicle aborts all (hold, then land). A fleet mission is flown offboard only.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import shutil
import socket
import sys
import time
import uuid
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from canopy.metrics import METRIC_KEYS
from canopy.mission_cli import (
    MissionClient,
    MissionClientError,
    print_plan_summary,
    progress_line,
)
from canopy.supervisor import StackConfig, Supervisor, install_signal_handlers
from ground_station.mission import (
    CircleTask,
    HelixTask,
    Mission,
    MissionFileError,
    load_mission,
    orbit_centre,
)
from protocol.airframe import CRAZYFLIE_21
from protocol.conditions import DEFAULT_CONDITIONS, load_conditions
from protocol.fleet import fleet_vehicle_ids
from protocol.keys import DEFAULT_NAMESPACE, Keys
from protocol.provenance import git_rev
from protocol.session import DEFAULT_ENDPOINT, free_loopback_port

logger = logging.getLogger(__name__)

REPORT_SCHEMA_VERSION = 3
"""Version of ``report.json``'s layout (2: metrics on the truth against the planned reference;
3: ``via`` and ``metrics_null_reason``; whether the flight log is complete, ``log_*``)."""

REPORT_KEYS = (
    "schema_version", "scenario", "controller", "via", "conditions", "completed", "failure",
    "collisions", "targets_total", "targets_inspected", "duration_sim_s", "wall_s",
    "realtime_factor", *METRIC_KEYS, "metrics_null_reason", "planning_s", "cruise_speed_m_s",
    "end_pos_world_m", "end_on_ground", "policy", "git_rev",
    "log_complete", "log_incomplete_from_sim_s", "log_rows_dropped", "log_error")
"""The report's keys. ``end_pos_world_m`` is where the vehicle was at the end of the log
(world ENU, m) and ``end_on_ground`` whether it was down. ``log_complete`` is False when the
recorder lost rows (a full disk) or did not finish; ``log_incomplete_from_sim_s`` is then the
sim time from which rows are missing, s (the metrics cover only what was recorded),
``log_rows_dropped`` how many were lost and ``log_error`` why."""


FLEET_REPORT_KEYS = (
    "vehicles", "min_separation_m", "makespan_s", "planned_makespan_s", "baseline_makespan_s",
    "makespan_ratio", "planned_makespan_ratio", "planned_min_separation_m", "release_sim_s")
"""A fleet report's own keys: ``vehicles``, one single-vehicle report per vehicle (with
``vehicle``, its id, ``mission_time_s``, its reference's flown time from the common
release, s, and ``planned_time_s``, the planned one, s); ``min_separation_m``, the least
distance between two vehicles over the truth on the sim steps they share, m;
``makespan_s``, the longest ``mission_time_s``, s; the planned makespan and the
single-vehicle baseline (reference times, s) and their ratios to the baseline; the planned
least separation, m; ``release_sim_s``, the sim time at which every reference was
released, s."""
FLEET_METRICS_NULL_REASON = (
    "a fleet: the tracking metrics are per vehicle (vehicles[k]); at the top level only "
    "min_clearance_m (least over the vehicles) and tracking_err_max_m, cross_track_max_m, "
    "altitude_err_max_m (largest) are given")


def policy_info(controller: str, policy: str | None = None) -> dict[str, str] | None:
    """The flying policy's file and SHA-256 when the RL controller flies."""
    if controller != "rl":
        return None
    from onboard.policy_files import DEFAULT_POLICY, policy_path

    try:
        path = policy_path(policy or DEFAULT_POLICY)
    except FileNotFoundError:
        return None
    return {"file": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def _orbit_centres(mission: Mission) -> list[tuple[float, float, float]]:
    return [(*orbit_centre(mission.forest, task), task.radius_m) for task in mission.tasks
            if isinstance(task, CircleTask | HelixTask)]


def _flight_log(flight_dir: Path) -> dict[str, Any] | None:
    """The flight log in ``flight_dir`` (:func:`canopy.recorder.read_flight_log`); None when
    there is none (the stack never came up)."""
    from canopy.recorder import read_flight_log

    try:
        return read_flight_log(flight_dir)
    except FileNotFoundError:
        return None


def build_report(mission: Mission, run_dir: Path, *, controller: str, status: dict[str, Any],
                 failure: str | None, wall_s: float,
                 conditions: str = DEFAULT_CONDITIONS,
                 policy: str | None = None, via: str = "offboard",
                 flight_dir: Path | None = None,
                 log: dict[str, Any] | None = None) -> dict[str, Any]:
    """Every key of :data:`REPORT_KEYS` (None where not applicable).

    ``via``: how the plan was flown (``offboard`` or ``mission``, see the module docstring).
    ``flight_dir``: the flight log folder (default ``run_dir/flight``; a fleet vehicle's:
    ``run_dir/flight/cf<k>``); ``log``: its flight log if already read
    (:func:`canopy.recorder.read_flight_log`).
    """
    from canopy.metrics import MISSION_NULL_REASON, flight_metrics, mission_flight_metrics
    from canopy.recorder import read_recorder_status

    report: dict[str, Any] = dict.fromkeys(REPORT_KEYS)
    report.update(schema_version=REPORT_SCHEMA_VERSION, scenario=mission.name,
                  controller=controller, via=via, wall_s=round(wall_s, 2),
                  policy=policy_info(controller, policy), git_rev=git_rev(short=True),
                  targets_total=status.get("targets_total"),
                  targets_inspected=status.get("targets_inspected"),
                  cruise_speed_m_s=mission.cruise_speed_m_s,
                  conditions=load_conditions(conditions).to_dict())
    flight_dir = flight_dir if flight_dir is not None else run_dir / "flight"
    plan_path = flight_dir / "plan.json"
    plan = json.loads(plan_path.read_text()) if plan_path.is_file() else {"legs": []}
    report["planning_s"] = plan.get("planning_s")
    if log is None:
        log = _flight_log(flight_dir)
    collisions = 0
    if log is not None and log["truth"].num_rows:
        states = log["truth"]
        collisions = int(max(states["collision_count"].to_pylist()))
        z = states["z_m"].to_pylist()
        t = states["t_sim_s"].to_pylist()
        flying = [ti for ti, zi in zip(t, z, strict=True) if zi > 0.05]
        report["duration_sim_s"] = round(flying[-1] - flying[0], 2) if flying else 0.0
        report["realtime_factor"] = round(t[-1] / wall_s, 2) if wall_s > 0 else None
        last = states.num_rows - 1
        end = [float(states[f"{axis}_m"][last].as_py()) for axis in ("x", "y", "z")]
        report["end_pos_world_m"] = end
        report["end_on_ground"] = end[2] < LANDED_ALT_M
        if via == "mission":
            report.update(mission_flight_metrics(
                log, plan, mission.forest, body_radius_m=CRAZYFLIE_21.collision_radius_m,
                targets_total=int(status.get("targets_total") or 0)))
        else:
            report.update(flight_metrics(log, plan, mission.forest,
                                         body_radius_m=CRAZYFLIE_21.collision_radius_m,
                                         orbit_centres=_orbit_centres(mission),
                                         targets_total=int(status.get("targets_total") or 0)))
    elif via == "mission":
        report["metrics_null_reason"] = MISSION_NULL_REASON
    report["collisions"] = collisions
    recorder = read_recorder_status(flight_dir)
    report.update(log_complete=recorder["complete"],
                  log_incomplete_from_sim_s=recorder["incomplete_from_sim_s"],
                  log_rows_dropped=recorder["rows_dropped"], log_error=recorder["last_error"])
    if not recorder["complete"] and report["log_incomplete_from_sim_s"] is None:
        # The recorder died or left no status: what it wrote ends at its last chunk.
        last = [float(log[t]["t_sim_s"][-1].as_py()) for t in ("truth", "states")
                if log is not None and log[t].num_rows]
        report["log_incomplete_from_sim_s"] = max(last) if last else 0.0
    if failure is None and collisions:
        failure = f"collision ({collisions})"
    report["failure"] = failure
    report["completed"] = failure is None and status.get("phase") == "completed"
    for key, value in report.items():
        if isinstance(value, float):
            report[key] = round(value, 5)
        elif isinstance(value, list):
            report[key] = [round(v, 5) if isinstance(v, float) else v for v in value]
    return report


def fly(target: str, *, controller: str = "rl", speed: float | None = None,
        out_dir: Path | None = None, seed: int = 0, endpoint: str = DEFAULT_ENDPOINT,
        timeout_s: float | None = None, show: bool = True,
        conditions: str = DEFAULT_CONDITIONS, policy: str | None = None,
        cruise_speed_m_s: float | None = None, secure: bool = False,
        certs_dir: Path | None = None, via: str = "offboard",
        namespace: str = DEFAULT_NAMESPACE,
        mavlink_ports: tuple[int, int] | None = None, lockstep_link: bool = True) -> int:
    """Fly one scenario or mission file; return the exit code.

    ``cruise_speed_m_s`` (m/s) overrides the mission's cruise speed (``--cruise-speed``).
    ``secure``/``certs_dir``: the secure bus (see :class:`canopy.supervisor.StackConfig`).
    ``via``: ``offboard`` (streamed setpoints) or ``mission`` (an uploaded MAVLink mission).
    ``namespace``: the stack's key namespace; ``mavlink_ports``: the UDP ports the MAVLink
    gateway sends its API and GCS links to (None: PX4's 14540 and 14550); see
    :func:`fly_isolated` for a stack of its own. ``lockstep_link``: the simulator and the
    autopilot on their private lockstep link (``--lockstep``, see
    :attr:`canopy.supervisor.StackConfig.lockstep_link`).
    """
    from canopy.scenarios import FLEET_SCENARIOS, SCENARIOS, scenario_path

    shipped = SCENARIOS + FLEET_SCENARIOS
    mission_path = scenario_path(target) if target in shipped else Path(target)
    try:
        mission = load_mission(mission_path, cruise_speed_m_s=cruise_speed_m_s)
    except MissionFileError as exc:
        print(f"canopy fly: {exc}", file=sys.stderr)
        return 2
    if mission.is_fleet and via != "offboard":
        print(f"canopy fly: {mission_path}: a fleet mission ({mission.vehicles} vehicles) is "
              f"flown offboard only, not --via {via}", file=sys.stderr)
        return 2
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = out_dir or Path("runs") / f"{mission.name}-{controller}-{stamp}"
    flight_dir = run_dir / "flight"
    flight_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(mission.forest_path, flight_dir / "forest.toml")
    shutil.copy(mission_path, flight_dir / "mission.toml")
    vehicle_ids = fleet_vehicle_ids(mission.vehicles)
    if mission.is_fleet:
        for vid in vehicle_ids:  # each vehicle's log folder stands alone (canopy plot)
            (flight_dir / vid).mkdir(exist_ok=True)
            shutil.copy(mission.forest_path, flight_dir / vid / "forest.toml")
    keys = Keys(namespace=namespace)
    gateway_args: tuple[str, ...] = () if mavlink_ports is None else (
        "--api-port", str(mavlink_ports[0]), "--gcs-port", str(mavlink_ports[1]))
    config = StackConfig(
        endpoint=endpoint, namespace=namespace, speed=speed, forest=str(mission.forest_path),
        controller=controller,
        conditions=conditions, policy=policy,
        spawn=(mission.start_xy_m[0], mission.start_xy_m[1],
               math.degrees(mission.start_yaw_enu_rad)),
        log_dir=run_dir / "logs", record_dir=flight_dir, restart=False,
        # A state directory of its own: a flight never inherits parameters or a signing key
        # a GCS set on another run (a report must depend on its inputs only).
        state_dir=run_dir / "state",
        extra_args={"sim_bridge": ("--seed", str(seed)),
                    "ground_station": ("--plan-seed", str(seed + 1), *gateway_args)},
        secure=secure, certs_dir=certs_dir,
        vehicles=mission.vehicles, lockstep_link=lockstep_link,
        starts=tuple((p.xy_m[0], p.xy_m[1], math.degrees(p.yaw_enu_rad))
                     for p in mission.start_poses) if mission.is_fleet else None)
    supervisor = Supervisor(config)
    install_signal_handlers(supervisor)
    started = time.monotonic()
    status: dict[str, Any] = {"phase": "not started"}
    failure: str | None = None
    try:
        supervisor.start()
        if not supervisor.wait_until_alive(60.0):
            fatal = supervisor.fatal_errors()
            failure = f"the stack cannot run: {'; '.join(fatal)}" if fatal else \
                "the stack did not come up within 60 s"
        else:
            extra: dict[str, Any] = {"via": via}
            if cruise_speed_m_s is not None:
                extra["cruise_speed_m_s"] = cruise_speed_m_s
            plan_out = flight_dir / ("fleet.json" if mission.is_fleet else "plan.json")
            with MissionClient(config.bus_endpoint, keys, config.security()) as stack:
                reply = stack.request("submit", path=str(mission_path.resolve()),
                                      plan_out=str(plan_out.resolve()), **extra)
                if not reply["ok"]:
                    failure = f"mission refused: {reply['error']}"
                else:
                    status, failure = _watch(stack, supervisor, started, timeout_s=timeout_s,
                                             show=show)
    except MissionClientError as exc:
        failure = str(exc)
    finally:
        supervisor.shutdown()  # the recorder stops last and writes all it received
    wall_s = time.monotonic() - started
    if mission.is_fleet:
        report = build_fleet_report(mission, run_dir, controller=controller, status=status,
                                    failure=failure, wall_s=wall_s, conditions=conditions,
                                    policy=policy)
    else:
        log = _flight_log(flight_dir)  # read once, for the report and the figures
        report = build_report(mission, run_dir, controller=controller, status=status,
                              failure=failure, wall_s=wall_s, conditions=conditions,
                              policy=policy, via=via, flight_dir=flight_dir, log=log)
    write_report(run_dir / "report.json", report)
    try:
        if mission.is_fleet:
            from canopy.figures import plot_fleet_flight

            plot_fleet_flight(flight_dir, run_dir / "figures", vehicle_ids)
        else:
            from canopy.figures import plot_flight

            plot_flight(flight_dir, run_dir / "figures", log)
    except Exception as exc:  # a figure must never hide the report
        logger.error("figures failed: %s", exc)
    if show:
        print(f"\n{mission.name} with {controller} via {via}: "
              f"{'completed' if report['completed'] else 'FAILED: ' + str(report['failure'])}")
        if not report["log_complete"]:
            print(f"WARNING: the flight log is incomplete from t_sim "
                  f"{report['log_incomplete_from_sim_s']:.2f} s ({report['log_error']}); the "
                  f"metrics cover only what was recorded")
        print(f"report: {run_dir / 'report.json'}")
    if report["failure"] == INTERRUPTED:
        return EXIT_INTERRUPTED
    return 0 if report["completed"] else 1


def write_report(path: Path, report: dict[str, Any]) -> None:
    """Write ``report.json`` atomically (a temporary file renamed over it), so a reader (a
    resumed campaign) sees either no report or a whole one, even if the writer is killed."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(report, indent=1))
    os.replace(tmp, path)


@dataclass(frozen=True, slots=True)
class PrivateStack:
    """Where a stack of its own talks: nothing it sends reaches another stack on the host.

    Attributes:
        endpoint: The hub's Zenoh endpoint, a free loopback TCP port.
        namespace: A key namespace no other stack uses.
        mavlink_ports: UDP ports (API link, GCS link) the MAVLink gateway sends to, free
            loopback ports (its own local ports are ephemeral, chosen by the kernel).
    """

    endpoint: str
    namespace: str
    mavlink_ports: tuple[int, int]


def private_stack(prefix: str = "iso") -> PrivateStack:
    """A fresh :class:`PrivateStack`: ports that were free a moment ago and a unique namespace
    (``prefix``, the process id and a random part; a key chunk: letters and digits only).

    A port may still be taken by the time the hub binds it (another process got it first):
    :func:`fly_isolated` then tries again with new ports; the namespace keeps stacks apart
    even then."""
    tag = "".join(ch for ch in prefix if ch.isalnum()) or "iso"
    api_port, gcs_port = (free_loopback_port(socket.SOCK_DGRAM) for _ in range(2))
    return PrivateStack(endpoint=f"tcp/127.0.0.1:{free_loopback_port()}",
                        namespace=f"{tag}{os.getpid()}{uuid.uuid4().hex[:10]}",
                        mavlink_ports=(api_port, gcs_port))


START_ATTEMPTS = 3
"""How many private stacks :func:`fly_isolated` tries before it gives up (a port that was free
when chosen can be taken by another process before the hub binds it)."""


def fly_isolated(target: str, run_dir: Path, **options: Any) -> tuple[int, dict[str, Any]]:
    """Fly one scenario or mission file in a stack of its own (:func:`private_stack`); return
    the exit code and the report (``options``: those of :func:`fly`, less ``endpoint``,
    ``namespace``, ``mavlink_ports``, ``out_dir``). Parallel calls never meet on the bus or on
    MAVLink. If the hub cannot bind its port, the run folder is cleared and a new private
    stack tried, up to :data:`START_ATTEMPTS` times."""
    import zenoh

    prefix = str(options.pop("prefix", "iso"))
    for attempt in range(1, START_ATTEMPTS + 1):
        stack = private_stack(prefix)
        try:
            code = fly(target, out_dir=run_dir, endpoint=stack.endpoint,
                       namespace=stack.namespace, mavlink_ports=stack.mavlink_ports, **options)
        except zenoh.ZError as exc:  # the hub could not listen: its port was taken meanwhile
            if attempt == START_ATTEMPTS:
                raise
            logger.warning("the stack on %s did not start (%s); trying new ports",
                           stack.endpoint, exc)
            shutil.rmtree(run_dir, ignore_errors=True)
            continue
        return code, json.loads((run_dir / "report.json").read_text())
    raise AssertionError("unreachable")


INTERRUPTED = "interrupted by the operator"
"""The report's ``failure`` after SIGINT/SIGTERM."""
EXIT_INTERRUPTED = 130
"""``canopy fly``'s exit code after SIGINT/SIGTERM (a caller such as ``canopy bench`` stops)."""
ABORT_LAND_TIMEOUT_S = 60.0
"""How long ``canopy fly`` waits, in wall time, for an aborted mission to end with the vehicle
on the ground before it tears the stack down anyway, s."""
LANDED_ALT_M = 0.05
"""Altitude below which the vehicle counts as on the ground at the end of a flight, m."""


def _until_landed(stack: MissionClient, supervisor: Supervisor,
                  status: dict[str, Any]) -> dict[str, Any]:
    """After an abort (hold, then land): wait until the mission has ended and the vehicle is
    down (bounded by :data:`ABORT_LAND_TIMEOUT_S`), so the stack is never torn down with the
    vehicle in the air when it can still land; the last mission status."""
    deadline = time.monotonic() + ABORT_LAND_TIMEOUT_S
    while time.monotonic() < deadline:
        try:
            status = stack.request("status")["status"]
        except MissionClientError:  # the ground station is gone: nothing more to wait for
            break
        states = supervisor.latest_states().values()
        down = all(s is not None and s.pos_world_m[2] < LANDED_ALT_M for s in states)
        if status["phase"] in ("completed", "aborted", "failed") and down:
            return status
        time.sleep(0.1)
    logger.warning("the vehicle(s) did not land within %.0f s of the abort",
                   ABORT_LAND_TIMEOUT_S)
    return status


def _watch(stack: MissionClient, supervisor: Supervisor, started: float, *,
           timeout_s: float | None, show: bool) -> tuple[dict[str, Any], str | None]:
    printed_plan = False
    while True:
        status = stack.request("status")["status"]
        states = supervisor.latest_states()
        state = next(iter(states.values()))
        if show and not printed_plan and status.get("plan"):
            print_plan_summary(status)
            printed_plan = True
        if show and not printed_plan and status.get("fleet"):
            _print_fleet_summary(status["fleet"])
            printed_plan = True
        wall = time.monotonic() - started
        if show:
            rtf = state.t_sim_s / wall if state is not None and wall > 0 else 0.0
            sys.stdout.write(f"\r{progress_line(status)}  x{rtf:4.1f} real time ")
            sys.stdout.flush()
        if status["phase"] in ("completed", "aborted", "failed"):
            return status, status.get("failure") if status["phase"] != "completed" else None
        if supervisor.stop_requested:
            stack.request("abort")
            status = _until_landed(stack, supervisor, status)
            return status, INTERRUPTED
        hit = [(vid, s) for vid, s in states.items() if s is not None and s.collision_count]
        if hit:
            stack.request("abort")
            vid, s = hit[0]
            who = f" of {vid}" if len(states) > 1 else ""
            return status, f"collision{who} at t_sim {s.t_sim_s:.2f} s"
        if timeout_s is not None and wall > timeout_s:
            stack.request("abort")
            status = _until_landed(stack, supervisor, status)
            return status, f"timeout after {timeout_s:.0f} s of wall time"
        time.sleep(0.25)


def _print_fleet_summary(fleet: dict[str, Any]) -> None:
    """The planned fleet: each vehicle's targets and time, the makespan and the baseline."""
    print()
    for v in fleet["vehicles"]:
        wait = f" (waits {v['wait_s']:.2f} s)" if v["wait_s"] else ""
        print(f"{v['vehicle']}: targets {v['targets']}, {v['duration_s']:.1f} s{wait}")
    base = fleet.get("baseline_makespan_s")
    ratio = f", {fleet['makespan_s'] / base:.3f} x one vehicle ({base:.1f} s)" if base else ""
    print(f"makespan {fleet['makespan_s']:.1f} s{ratio}, min separation "
          f"{fleet['min_separation_m']:.3f} m, planned in {fleet['planning_s']:.1f} s")


def build_fleet_report(mission: Mission, run_dir: Path, *, controller: str,
                       status: dict[str, Any], failure: str | None, wall_s: float,
                       conditions: str = DEFAULT_CONDITIONS,
                       policy: str | None = None) -> dict[str, Any]:
    """A fleet flight's report: :data:`REPORT_KEYS` over the fleet and
    :data:`FLEET_REPORT_KEYS` (see the module docstring)."""
    from canopy.metrics import fleet_separation_m, reference_span_s

    flight = run_dir / "flight"
    vehicle_ids = fleet_vehicle_ids(mission.vehicles)
    by_vehicle = {v.get("vehicle"): v for v in status.get("vehicles", [])}
    vehicles: list[dict[str, Any]] = []
    truths, spans = [], []
    for vid in vehicle_ids:
        own = by_vehicle.get(vid, {"phase": status.get("phase", "not started")})
        own_failure = None if own.get("phase") == "completed" else \
            (own.get("failure") or f"ended {own.get('phase')}")
        log = _flight_log(flight / vid)
        report = build_report(mission, run_dir, controller=controller, status=own,
                              failure=own_failure, wall_s=wall_s, conditions=conditions,
                              policy=policy, flight_dir=flight / vid, log=log)
        truths.append(log["truth"] if log is not None else None)
        spans.append(reference_span_s(log["reference"]) if log is not None else None)
        vehicles.append({"vehicle": vid, **report})
    release = status.get("release_sim_s")
    if release is None and all(s is not None for s in spans):
        release = min(s[0] for s in spans if s is not None)
    fleet_path = flight / "fleet.json"
    planned = json.loads(fleet_path.read_text()) if fleet_path.is_file() else {}
    planned_s = {p["vid"]: p["duration_s"] for p in planned.get("vehicles", [])}
    for v, span in zip(vehicles, spans, strict=True):
        v["mission_time_s"] = None if span is None or release is None else \
            round(span[1] - float(release), 3)
        v["planned_time_s"] = planned_s.get(v["vehicle"])
    out: dict[str, Any] = dict.fromkeys((*REPORT_KEYS, *FLEET_REPORT_KEYS))
    first = vehicles[0]
    for key in ("schema_version", "scenario", "controller", "via", "conditions", "policy",
                "git_rev", "wall_s", "cruise_speed_m_s", "realtime_factor"):
        out[key] = first[key]
    out["vehicles"] = vehicles
    collisions = sum(int(v["collisions"] or 0) for v in vehicles)
    out["collisions"] = collisions
    out["targets_total"] = status.get("targets_total")
    out["targets_inspected"] = status.get("targets_inspected")
    durations = [v["duration_sim_s"] for v in vehicles if v["duration_sim_s"] is not None]
    out["duration_sim_s"] = max(durations) if durations else None
    out["end_pos_world_m"] = [v["end_pos_world_m"] for v in vehicles]
    out["end_on_ground"] = all(bool(v["end_on_ground"]) for v in vehicles)
    for key, pick in (("min_clearance_m", min), ("tracking_err_max_m", max),
                      ("cross_track_max_m", max), ("altitude_err_max_m", max)):
        values = [v[key] for v in vehicles if v[key] is not None]
        out[key] = pick(values) if values else None
    out["metrics_null_reason"] = FLEET_METRICS_NULL_REASON
    out["log_complete"] = all(bool(v["log_complete"]) for v in vehicles)
    incomplete = [v["log_incomplete_from_sim_s"] for v in vehicles
                  if v["log_incomplete_from_sim_s"] is not None]
    out["log_incomplete_from_sim_s"] = min(incomplete) if incomplete else None
    out["log_rows_dropped"] = sum(int(v["log_rows_dropped"] or 0) for v in vehicles)
    out["log_error"] = next((f"{v['vehicle']}: {v['log_error']}" for v in vehicles
                             if v["log_error"]), None)
    out["planning_s"] = planned.get("planning_s")
    out["planned_makespan_s"] = planned.get("makespan_s")
    out["planned_min_separation_m"] = planned.get("min_separation_m")
    out["baseline_makespan_s"] = base = planned.get("baseline_makespan_s")
    out["planned_makespan_ratio"] = planned.get("makespan_ratio")
    out["release_sim_s"] = release
    times = [v["mission_time_s"] for v in vehicles]
    out["makespan_s"] = max(times) if times and all(t is not None for t in times) else None
    out["makespan_ratio"] = round(out["makespan_s"] / base, 4) \
        if out["makespan_s"] is not None and base else None
    separation = None if any(t is None for t in truths) else \
        fleet_separation_m([t for t in truths if t is not None])
    out["min_separation_m"] = None if separation is None else round(separation, 5)
    if failure is None and collisions:
        failure = f"collision ({collisions})"
    if failure is None:
        failure = next((f"{v['vehicle']}: {v['failure']}" for v in vehicles if v["failure"]),
                       None)
    out["failure"] = failure
    out["completed"] = failure is None and status.get("phase") == "completed" and \
        all(v["completed"] for v in vehicles)
    return out
