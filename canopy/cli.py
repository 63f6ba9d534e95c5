"""The ``canopy`` command: one entry point for everything a user runs.

Sub-commands: ``fly`` (the main job: one mission end to end, with a report), ``scenarios``,
``up`` (run the stack's processes; ``--ros2`` and ``--foxglove`` add its live views),
``mission send|status|abort`` (talk to the running stack's ground station), ``certs
init|issue`` (certificates of the secure bus), ``plan`` (plan a mission only),
``forest generate``, ``plot``,
``export mcap`` (a flight log as one MCAP file for Foxglove),
``train`` and ``eval`` (the RL policy), ``bench`` and ``campaign`` (many flights over a grid
of scenarios, conditions, controllers, policies and seeds, in parallel).
Exit codes: 0 success, 1 failure, 2 bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from protocol.fleet import API_PORT_BASE, GCS_PORT
from protocol.keys import DEFAULT_NAMESPACE, DEFAULT_VEHICLE_ID
from protocol.session import DEFAULT_ENDPOINT, LOCKSTEPS

if TYPE_CHECKING:
    from canopy.supervisor import StackConfig

logger = logging.getLogger("canopy")

CONTROLLERS = ("rl", "pid")
DEFAULT_CONTROLLER = "rl"


def _speed(text: str) -> float | None:
    from sim_bridge.__main__ import parse_speed

    return parse_speed(text)


def _conditions(text: str) -> str:
    """Validate ``--conditions NAME|FILE.toml``; a file is passed on by its absolute path."""
    from protocol.conditions import PRESETS, ConditionsFileError, load_conditions

    try:
        load_conditions(text)
    except ConditionsFileError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text if text in PRESETS else str(Path(text).resolve())


def _conditions_list(text: str) -> list[str]:
    """``--conditions a,b,c`` for the benchmark: each validated like :func:`_conditions`."""
    return [_conditions(part) for part in text.split(",") if part]


def _add_conditions(p: argparse.ArgumentParser) -> None:
    from protocol.conditions import DEFAULT_CONDITIONS, PRESETS

    p.add_argument("--conditions", type=_conditions, default=DEFAULT_CONDITIONS,
                   metavar="NAME|FILE.toml",
                   help=f"flight conditions: {', '.join(PRESETS)} or a TOML file "
                        f"(default {DEFAULT_CONDITIONS})")


def _policy(text: str) -> str:
    """Validate ``--policy NAME|FILE``: a shipped policy's name or an existing file."""
    from onboard.policy_files import policy_path

    try:
        path = policy_path(text)
    except FileNotFoundError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text if path.parent.name == "policies" and path.stem == text else str(path.resolve())


def _add_policy(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", type=_policy, default=None, metavar="NAME|FILE",
                   help="the RL policy: paper_track (default, trained on moving references), "
                        "paper_hover (the paper's exact policy) or a .pt file")


def _add_secure(p: argparse.ArgumentParser) -> None:
    from protocol.security import default_certs_dir

    p.add_argument("--secure", action="store_true",
                   help="run every Zenoh link over mutual TLS with access control by "
                        "certificate role; the endpoint becomes tls/<host>:<port> (on "
                        "automatically when the endpoint is not loopback)")
    p.add_argument("--certs", type=Path, default=None, metavar="DIR",
                   help=f"certificates of the secure bus, made on first use (default "
                        f"{default_certs_dir()})")


FOXGLOVE_PORT = 8765
"""Port of ``canopy up --foxglove`` without a number (Foxglove's usual one)."""


def _ros_domain(text: str) -> int:
    """Validate ``--ros-domain N``: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"a ROS domain id is >= 0, got {value}")
    return value


def _tcp_port(text: str) -> int:
    """Validate a TCP port number, 1..65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is 1..65535, got {value}")
    return value


def _add_up(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("up", help="start the stack's processes and keep them running",
                       description="Start sim_bridge, onboard and ground_station as separate "
                                   "processes (and the recorder, the ROS 2 view and the "
                                   "Foxglove server when asked), watch and restart them, "
                                   "stop all on Ctrl-C.")
    p.add_argument("--speed", type=_speed, default=1.0,
                   help="speed factor against the wall clock, or 'max' (default 1.0)")
    _add_lockstep(p)
    p.add_argument("--vehicle-id", default=DEFAULT_VEHICLE_ID)
    p.add_argument("--namespace", default=DEFAULT_NAMESPACE)
    p.add_argument("--forest", default=None, help="forest TOML file (default: no trunks)")
    p.add_argument("--spawn", type=float, nargs=3, default=None, metavar=("X_M", "Y_M", "YAW_DEG"),
                   help="where the vehicle starts on the ground (default 0 0 0)")
    p.add_argument("--zenoh-endpoint", default=None,
                   help=f"the stack's Zenoh endpoint: the hub listens there, or, with "
                        f"--zenoh-listen, connects there (default {DEFAULT_ENDPOINT})")
    _add_hosts(p)
    p.add_argument("--record", type=Path, default=None,
                   help="record a flight log (Parquet chunks) into this folder")
    p.add_argument("--ros2", action="store_true",
                   help="publish a ROS 2 view over Zenoh in rmw_zenoh's format: /<vid>/pose, "
                        "/<vid>/odom, /tf (the vehicle's estimate, <= 50 Hz wall)")
    p.add_argument("--ros-domain", type=_ros_domain, default=None, metavar="N",
                   help="ROS domain id of the ROS 2 view (default 0; needs --ros2)")
    p.add_argument("--foxglove", type=_tcp_port, nargs="?", const=FOXGLOVE_PORT, default=None,
                   metavar="PORT",
                   help=f"serve the flight live to Foxglove on ws://127.0.0.1:PORT "
                        f"(default port {FOXGLOVE_PORT})")
    p.add_argument("--duration", type=float, default=None,
                   help="run this many seconds of wall time, then shut down cleanly")
    p.add_argument("--controller", default=DEFAULT_CONTROLLER, choices=CONTROLLERS,
                   help=f"onboard controller (default {DEFAULT_CONTROLLER})")
    _add_conditions(p)
    _add_policy(p)
    p.add_argument("--no-restart", action="store_true", help="do not restart crashed children")
    p.add_argument("--restart-backoff", type=float, nargs=2, default=(0.5, 8.0),
                   metavar=("FIRST_S", "MAX_S"),
                   help="restart delay: first, doubling up to max (default 0.5 8.0)")
    p.add_argument("--status-period", type=float, default=10.0,
                   help="log the health lines every N s (0: only at the end)")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="write each process's output to DIR/<process>.log")
    _add_secure(p)
    p.add_argument("--gcs-local-port", type=int, default=None, metavar="PORT",
                   help="the MAVLink gateway's own UDP port on the GCS link (default: an "
                        "ephemeral one; PX4 SITL uses 18570)")
    p.add_argument("--api-local-port", type=int, default=None, metavar="PORT",
                   help="the same on the API link (PX4 SITL uses 14580)")
    p.add_argument("--state-dir", type=Path, default=None,
                   help="what the vehicle keeps across restarts: parameters and the signing "
                        "key a GCS set (default $XDG_STATE_HOME/canopy, else "
                        "~/.local/state/canopy)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    _add_fleet(p)


def _add_fleet(p: argparse.ArgumentParser) -> None:
    """``canopy up``'s fleet and MAVLink port options (see :mod:`protocol.fleet`)."""
    p.add_argument("--vehicles", type=int, default=1, metavar="N",
                   help="fly N vehicles cf1 … cfN in one world (MAVLink system ids 1 … N; "
                        "default 1)")
    p.add_argument("--start", type=float, nargs=3, action="append", default=None,
                   metavar=("X_M", "Y_M", "YAW_DEG"),
                   help="a fleet's start poses on the ground, once per vehicle in order "
                        "(default: a row 1 m apart from --spawn)")
    p.add_argument("--api-port", type=int, default=None, metavar="PORT",
                   help=f"UDP port of vehicle 1's API/offboard link (MAVSDK; default "
                        f"{API_PORT_BASE}); vehicle k: PORT + k - 1")
    p.add_argument("--gcs-port", type=int, default=None, metavar="PORT",
                   help=f"UDP port every vehicle's GCS link goes to (default {GCS_PORT})")


def fleet_config(args: argparse.Namespace, config: StackConfig) -> StackConfig:
    """``config`` with the fleet and port options of ``canopy up`` applied.

    Raises:
        ValueError: a bad fleet size, start pose or port (the message says which).
    """
    ports: tuple[str, ...] = ()
    for name in ("api", "gcs"):
        port = getattr(args, f"{name}_port")
        if port is not None:
            last = port + args.vehicles - 1 if name == "api" else port
            if not 0 < port <= last < 65536:
                raise ValueError(f"--{name}-port {port}: the ports used must be in 1..65535")
            ports += (f"--{name}-port", str(port))
    extra = dict(config.extra_args)
    if ports:
        extra["ground_station"] = extra.get("ground_station", ()) + ports
    starts = tuple(tuple(p) for p in args.start) if args.start else None
    if starts is not None and args.spawn is not None:
        raise ValueError("give --start (every vehicle's pose) or --spawn (the first of a "
                         "row), not both")
    return dataclasses.replace(config, vehicles=args.vehicles, starts=starts,
                               extra_args=extra)


def _processes(text: str) -> tuple[str, ...]:
    """Validate ``--processes a,b``: names of the stack's processes."""
    from canopy.supervisor import check_processes

    try:
        return check_processes(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_hosts(p: argparse.ArgumentParser) -> None:
    """``canopy up``'s options for a stack spread over hosts (README "Across two hosts")."""
    p.add_argument("--processes", type=_processes, default=None, metavar="NAME,...",
                   help="run only these of sim_bridge, onboard, ground_station on this host "
                        "(default: all); the others run on another host")
    p.add_argument("--zenoh-listen", default=None, metavar="ENDPOINT",
                   help="where this host's Zenoh router listens, e.g. tcp/10.0.0.2:7447 "
                        "(default: --zenoh-endpoint); when it differs from --zenoh-endpoint "
                        "the router connects to that one, another host's router")
    p.add_argument("--insecure", action="store_true",
                   help="keep the open bus even when an address is not loopback (not "
                        "recommended: whoever reaches the port can fly the vehicle)")


def _hosts_config(args: argparse.Namespace) -> dict[str, Any]:
    """The :class:`~canopy.supervisor.StackConfig` fields of :func:`_add_hosts`'s options."""
    endpoint = args.zenoh_endpoint or args.zenoh_listen or DEFAULT_ENDPOINT
    return {"endpoint": endpoint, "listen": args.zenoh_listen,
            "processes_here": args.processes, "insecure": args.insecure}


def _check_hosts(args: argparse.Namespace) -> str | None:
    """What is wrong with :func:`_add_hosts`'s options (None: nothing)."""
    from protocol.session import ZenohConfig

    if args.insecure and (args.secure or args.certs is not None):
        return "--insecure contradicts --secure/--certs"
    for flag, endpoint in (("--zenoh-endpoint", args.zenoh_endpoint),
                           ("--zenoh-listen", args.zenoh_listen)):
        if endpoint is None:
            continue
        try:
            ZenohConfig(listen=(endpoint,))
        except ValueError as exc:
            return f"{flag}: {exc}"
        proto = endpoint.partition("/")[0]
        if proto not in ("tcp", "tls"):
            return f"{flag}: the stack's hub runs over tcp/ or tls/, got {endpoint!r}"
    return None


def up_config(args: argparse.Namespace) -> StackConfig:
    """The stack ``canopy up`` runs, from its parsed arguments (already validated)."""
    from canopy.supervisor import StackConfig

    gateway_args: tuple[str, ...] = ()
    for name in ("gcs", "api"):
        port = getattr(args, f"{name}_local_port")
        if port is not None:
            gateway_args += (f"--{name}-local-port", str(port))

    return StackConfig(**_hosts_config(args), namespace=args.namespace,
                       vehicle_id=args.vehicle_id, speed=args.speed, forest=args.forest,
                       controller=args.controller, log_level=args.log_level,
                       conditions=args.conditions, policy=args.policy,
                       restart=not args.no_restart, log_dir=args.log_dir,
                       backoff_initial_s=args.restart_backoff[0],
                       backoff_max_s=args.restart_backoff[1],
                       spawn=tuple(args.spawn) if args.spawn else None,
                       record_dir=args.record, state_dir=args.state_dir,
                       extra_args={"ground_station": gateway_args} if gateway_args else {},
                       secure=args.secure or args.certs is not None, certs_dir=args.certs,
                       ros2_domain=(args.ros_domain or 0) if args.ros2 else None,
                       foxglove_port=args.foxglove, lockstep_link=args.lockstep == "link")


def _cmd_up(args: argparse.Namespace) -> int:
    from canopy.supervisor import Supervisor, install_signal_handlers

    if args.forest is not None and not Path(args.forest).is_file():
        print(f"canopy up: forest file not found: {args.forest}", file=sys.stderr)
        return 2
    if not 0 < args.restart_backoff[0] <= args.restart_backoff[1]:
        print("canopy up: --restart-backoff needs 0 < FIRST_S <= MAX_S", file=sys.stderr)
        return 2
    if args.duration is not None and not args.duration > 0:
        print("canopy up: --duration must be > 0", file=sys.stderr)
        return 2
    if args.ros_domain is not None and not args.ros2:
        print("canopy up: --ros-domain needs --ros2", file=sys.stderr)
        return 2
    for name in ("gcs", "api"):
        port = getattr(args, f"{name}_local_port")
        if port is not None and not 0 < port < 65536:
            print(f"canopy up: --{name}-local-port must be in 1..65535", file=sys.stderr)
            return 2
    problem = _check_hosts(args)
    if problem is not None:
        print(f"canopy up: {problem}", file=sys.stderr)
        return 2
    try:
        config = fleet_config(args, up_config(args))
        config.child_endpoint  # noqa: B018 (an endpoint without a port fails here)
    except ValueError as exc:
        print(f"canopy up: {exc}", file=sys.stderr)
        return 2
    if config.is_secure and (args.ros2 or args.foxglove is not None):
        print("canopy up: the live views (--ros2, --foxglove) are not available on the secure "
              "bus yet", file=sys.stderr)
        return 2
    supervisor = Supervisor(config)
    install_signal_handlers(supervisor)
    try:
        supervisor.start()
    except Exception as exc:  # e.g. the endpoint is taken by another stack
        print(f"canopy up: cannot start the stack: {exc}", file=sys.stderr)
        supervisor.shutdown()
        return 1
    try:
        if not supervisor.wait_until_alive(timeout_s=30.0) and not supervisor.fatal_errors():
            logger.warning("not every process announced itself within 30 s")
        if not supervisor.fatal_errors():
            supervisor.run(duration_s=args.duration, status_period_s=args.status_period)
        lines = supervisor.summary_lines()
    finally:
        supervisor.shutdown()
    fatal = supervisor.fatal_errors()
    for line in fatal:
        print(f"canopy up: {line}", file=sys.stderr)
    print("canopy up: summary")
    for line in lines:
        print("  " + line)
    return 1 if fatal else 0


def _add_bench(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("bench", help="benchmarks: every scenario x controller, the sim, or "
                                     "the controllers' per-step cost",
                       description="`canopy bench` flies every scenario with every controller "
                                   "and writes bench.json, bench.md and bench.png; "
                                   "`canopy bench sim` measures the in-process physics floor "
                                   "and the `canopy up` lockstep loop per controller; "
                                   "`canopy bench controllers` the per-step compute cost of "
                                   "the RL and PID controllers (medians, µs; controllers.json "
                                   "in --out).")
    p.add_argument("what", nargs="?", default="scenarios",
                   choices=["scenarios", "sim", "controllers", "fleet"])
    p.add_argument("--scenarios", default=None,
                   help="comma-separated scenarios (default: all five)")
    p.add_argument("--controllers", default=",".join(CONTROLLERS),
                   help=f"comma-separated controllers (default {','.join(CONTROLLERS)})")
    p.add_argument("--out", type=Path, default=Path("runs/bench"), help="output folder")
    p.add_argument("--speed", type=_speed, default=None, help="speed factor (default max)")
    p.add_argument("--seeds", type=int, default=3,
                   help="seeds per scenario x controller x conditions (default 3)")
    p.add_argument("--conditions", type=_conditions_list, default=None,
                   metavar="NAME[,NAME|FILE.toml...]",
                   help="comma-separated flight conditions, a table each (default paper)")
    _add_policy(p)
    p.add_argument("--steps", type=int, default=5000, help="sim: control steps per measurement")
    p.add_argument("--repeats", type=int, default=3, help="sim: repeats (best is reported)")
    p.add_argument("--lockstep", default=None, metavar="link[,bus]",
                   help="where the stack runs its lockstep: sim: one measurement each (default "
                        "link,bus: the private link and the bus); scenarios: link (default) "
                        "or bus")
    p.add_argument("--disarmed", action="store_true",
                   help="sim: time the stack with the vehicle disarmed (no controller runs) "
                        "instead of armed and hovering at 1 m")
    p.add_argument("--calls", type=int, default=20000,
                   help="controllers: timed calls of each part (default 20000)")
    p.add_argument("--vehicles", default="1,2,4,8", metavar="N[,N...]",
                   help="fleet: the fleet sizes to measure (default 1,2,4,8)")


def _cmd_bench_fleet(args: argparse.Namespace) -> int:
    """``canopy bench fleet``: lockstep ticks/s of hovering fleets of each size."""
    from canopy.bench import bench_fleet
    from protocol.fleet import check_fleet_size

    try:
        sizes = tuple(check_fleet_size(int(v)) for v in args.vehicles.split(","))
    except ValueError as exc:
        print(f"canopy bench fleet: --vehicles {args.vehicles}: {exc}", file=sys.stderr)
        return 2
    # The fleet is timed with one controller: pid unless one is named (the lighter one, so
    # the table shows the lockstep's scaling more than a controller's compute).
    given = args.controllers if args.controllers != ",".join(CONTROLLERS) else "pid"
    controllers = given.split(",")
    if len(controllers) != 1 or controllers[0] not in CONTROLLERS:
        print(f"canopy bench fleet: --controllers must name one of {', '.join(CONTROLLERS)} "
              "(default pid)", file=sys.stderr)
        return 2
    if args.steps < 1 or args.repeats < 1:
        print("canopy bench: --steps and --repeats must be >= 1", file=sys.stderr)
        return 2
    bench_fleet(sizes, steps=args.steps, repeats=args.repeats, controller=controllers[0],
                out_dir=args.out)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "fleet":
        return _cmd_bench_fleet(args)
    if args.what == "sim":
        from canopy.bench import bench_sim

        if args.steps < 1 or args.repeats < 1:
            print("canopy bench: --steps and --repeats must be >= 1", file=sys.stderr)
            return 2
        controllers = tuple(args.controllers.split(","))
        bad = [c for c in controllers if c not in CONTROLLERS]
        if bad:
            print(f"canopy bench: unknown controller: {', '.join(bad)}", file=sys.stderr)
            return 2
        locksteps = _locksteps(args.lockstep or "link,bus")
        if locksteps is None:
            return 2
        bench_sim(steps=args.steps, repeats=args.repeats, hover=not args.disarmed,
                  controllers=controllers, locksteps=locksteps)
        return 0
    if args.what == "controllers":
        from canopy.bench import bench_controllers

        if args.calls < 1:
            print("canopy bench: --calls must be >= 1", file=sys.stderr)
            return 2
        bench_controllers(calls=args.calls, out_dir=args.out)
        return 0
    from canopy.bench import bench_scenarios
    from canopy.scenarios import SCENARIOS

    scenarios = args.scenarios.split(",") if args.scenarios else list(SCENARIOS)
    controllers = args.controllers.split(",")
    bad = [s for s in scenarios if s not in SCENARIOS] + \
        [c for c in controllers if c not in CONTROLLERS]
    if bad:
        print(f"canopy bench: unknown scenario/controller: {', '.join(bad)}", file=sys.stderr)
        return 2
    if args.seeds < 1:
        print("canopy bench: --seeds must be >= 1", file=sys.stderr)
        return 2
    locksteps = _locksteps(args.lockstep or "link")
    if locksteps is None:
        return 2
    if len(locksteps) != 1:
        print("canopy bench: --lockstep takes one of link and bus for the scenarios",
              file=sys.stderr)
        return 2
    return bench_scenarios(scenarios, controllers, args.out, speed=args.speed, seeds=args.seeds,
                           conditions=args.conditions, policy=args.policy,
                           lockstep_link=locksteps[0] == "link")


def _locksteps(text: str) -> tuple[str, ...] | None:
    """``--lockstep link,bus`` of ``canopy bench`` as a tuple (None, after an error message)."""
    locksteps = tuple(v.strip() for v in text.split(",") if v.strip())
    if not locksteps or any(v not in LOCKSTEPS for v in locksteps):
        print(f"canopy bench: --lockstep {text!r}: a comma-separated list of link and bus",
              file=sys.stderr)
        return None
    return locksteps


def _add_stack_target(p: argparse.ArgumentParser) -> None:
    from protocol.process import add_certs_arguments
    from protocol.security import ROLE_SUPERVISOR

    p.add_argument("--zenoh-endpoint", default=DEFAULT_ENDPOINT,
                   help=f"the stack's Zenoh endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument("--namespace", default=DEFAULT_NAMESPACE)
    p.add_argument("--vehicle-id", default=DEFAULT_VEHICLE_ID)
    add_certs_arguments(p, f"the client certificate in DIR: DIR/NAME.pem and DIR/NAME.key, "
                           f"e.g. one from `canopy certs issue NAME --role operator` (default "
                           f"{ROLE_SUPERVISOR}: the local stack's own)")


def _add_cruise_speed(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cruise-speed", type=float, default=None, metavar="M_S",
                   help="override the mission's cruise_speed_m_s along planned legs, m/s "
                        "(same bounds as the file's value)")


def _add_lockstep(p: argparse.ArgumentParser) -> None:
    p.add_argument("--lockstep", choices=LOCKSTEPS, default="link",
                   help="link (default): the simulator and the autopilot run their lockstep on "
                        "a private lowlatency Zenoh link (one vehicle, open bus, one host; "
                        "everything is still published on the bus); bus: over the bus")


def _add_via(p: argparse.ArgumentParser) -> None:
    from protocol.mission_api import VIA

    p.add_argument("--via", choices=VIA, default=VIA[0],
                   help="offboard (default): the ground station streams the planned reference "
                        "as offboard setpoints; mission: it uploads the plan as a MAVLink "
                        "mission (straight legs, view-pose holds) and the vehicle flies it in "
                        "AUTO.MISSION (orbits and scans need offboard)")


def _add_mission(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("mission", help="send, watch or abort a mission on the running stack")
    ops = p.add_subparsers(dest="op", required=True)
    send = ops.add_parser("send", help="submit a mission file; print the plan summary")
    send.add_argument("file", type=Path, help="mission TOML file")
    send.add_argument("--wait", action="store_true",
                      help="show progress until it ends; exit 1 if the stack stops answering "
                           "(within 5 s) or the mission is gone (the ground station restarted)")
    send.add_argument("--timeout", type=float, default=None, help="give up after N s")
    _add_cruise_speed(send)
    _add_via(send)
    _add_stack_target(send)
    for name, text in (("status", "print the mission status"), ("abort", "hold, then land")):
        _add_stack_target(ops.add_parser(name, help=text))


def _cmd_mission(args: argparse.Namespace) -> int:
    from canopy.mission_cli import (
        MissionClientError,
        print_plan_summary,
        progress_line,
        request,
        wait_for_mission,
    )
    from protocol.keys import Keys
    from protocol.process import security_from_args
    from protocol.security import ROLE_SUPERVISOR, secure_endpoint

    keys = Keys(namespace=args.namespace, vehicle_id=args.vehicle_id)
    try:
        security = security_from_args(args, ROLE_SUPERVISOR)
    except FileNotFoundError as exc:
        print(f"canopy mission {args.op}: {exc}", file=sys.stderr)
        return 2
    endpoint = args.zenoh_endpoint if security is None else secure_endpoint(args.zenoh_endpoint)
    try:
        if args.op == "send":
            if not args.file.is_file():
                print(f"canopy mission send: no such file: {args.file}", file=sys.stderr)
                return 2
            extra: dict[str, Any] = {"via": args.via}
            if args.cruise_speed is not None:
                extra["cruise_speed_m_s"] = args.cruise_speed
            reply = request(endpoint, keys, "submit", path=str(args.file.resolve()),
                            security=security, **extra)
            if not reply["ok"]:
                print(f"canopy mission send: refused: {reply['error']}", file=sys.stderr)
                return 2 if "invalid mission" in (reply["error"] or "") else 1
            name, mission_id = reply["status"]["mission"], reply["status"].get("mission_id")
            print(f"mission {name!r} accepted (via {args.via}); planning")
            if not args.wait:
                return 0
            status = wait_for_mission(endpoint, keys, timeout_s=args.timeout, security=security,
                                      mission_id=mission_id, mission=name)
            if status["failure"]:
                print(f"mission failed: {status['failure']}")
            return 0 if status["phase"] == "completed" else 1
        reply = request(endpoint, keys, args.op, security=security)
    except MissionClientError as exc:
        print(f"canopy mission {args.op}: {exc}", file=sys.stderr)
        return 1
    status = reply["status"]
    if args.op == "status":
        print_plan_summary(status)
        print(progress_line(status))
        for event in status.get("events", [])[-5:]:
            print(f"  {event}")
        return 0
    print("abort sent" if reply["ok"] else f"canopy mission abort: {reply['error']}")
    return 0 if reply["ok"] else 1


def _add_certs(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from protocol.security import CLIENT_ROLES

    p = sub.add_parser("certs", help="certificates of the secure bus (canopy up --secure)")
    ops = p.add_subparsers(dest="op", required=True)
    init = ops.add_parser("init", help="create a CA and one certificate per stack process",
                          description="Create DIR/ca.pem and DIR/ca.key, and DIR/<cn>.pem and "
                                      "DIR/<cn>.key for sim, onboard.<vid> (one per vehicle), "
                                      "ground, recorder and supervisor. An existing CA is kept "
                                      "and only missing certificates are added.")
    init.add_argument("dir", type=Path, help="certificate folder")
    init.add_argument("--vehicle-ids", default=DEFAULT_VEHICLE_ID,
                      help=f"comma-separated vehicle ids (default {DEFAULT_VEHICLE_ID})")
    init.add_argument("--force", action="store_true",
                      help="replace the CA (every certificate it signed stops working)")
    init.add_argument("--host", action="append", default=[], metavar="HOST",
                      help="another name or address the hub is reached by, added to the "
                           "certificates' SANs besides localhost and 127.0.0.1 (repeatable)")
    issue = ops.add_parser("issue", help="sign a certificate for an outside client",
                           description="Write OUT/NAME.pem, OUT/NAME.key and OUT/ca.pem; use "
                                       "them with --certs OUT --cert NAME.")
    issue.add_argument("name", help="file name of the certificate (the client's name)")
    issue.add_argument("--role", required=True, choices=CLIENT_ROLES,
                       help="observer: may only subscribe; operator: may also send mission "
                            "requests and MAVLink uplink")
    issue.add_argument("--certs", type=Path, required=True, metavar="DIR",
                       help="the folder made by `canopy certs init` (holds the CA)")
    issue.add_argument("--out", type=Path, required=True, help="output folder")


def _cmd_certs(args: argparse.Namespace) -> int:
    from canopy.certs import CertsError, init_certs, issue_client
    from protocol.keys import Keys

    try:
        if args.op == "init":
            vehicle_ids = [Keys(vehicle_id=v).vehicle_id for v in args.vehicle_ids.split(",")]
            written = init_certs(args.dir, vehicle_ids, force=args.force, hosts=args.host)
        else:
            written = issue_client(args.name, args.role, args.certs, args.out)
    except ValueError as exc:
        print(f"canopy certs {args.op}: {exc}", file=sys.stderr)
        return 2
    except (CertsError, OSError) as exc:
        print(f"canopy certs {args.op}: {exc}", file=sys.stderr)
        return 1
    for path in written:
        print(f"wrote {path}")
    if not written:
        print(f"{args.dir}: every certificate is already there")
    return 0


def _add_plan(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("plan", help="plan a mission only: plan.json and a top-view PNG")
    p.add_argument("file", type=Path, help="mission TOML file")
    p.add_argument("--out", type=Path, default=Path("plan"), help="output folder")
    p.add_argument("--leg-budget", type=float, default=1.0,
                   help="cap on the planning of each leg, s")
    p.add_argument("--seed", type=int, default=1, help="planner seed")
    p.add_argument("--convergence-checks", type=int, default=None, metavar="N",
                   help="a leg stops refining after N planner iterations without improvement "
                        "(default: the ground station's; 0: refine for the whole leg budget)")


def _cmd_plan(args: argparse.Namespace) -> int:
    from canopy.mission_cli import plan_to_dir

    if not args.file.is_file():
        print(f"canopy plan: no such file: {args.file}", file=sys.stderr)
        return 2
    if args.convergence_checks is not None and args.convergence_checks < 0:
        print("canopy plan: --convergence-checks must be >= 0", file=sys.stderr)
        return 2
    return plan_to_dir(args.file, args.out, args.leg_budget, args.seed, args.convergence_checks)


def _add_forest(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("forest", help="forest files")
    ops = p.add_subparsers(dest="op", required=True)
    gen = ops.add_parser("generate", help="generate a random forest by rejection sampling")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--count", type=int, default=200, help="trunks wanted")
    gen.add_argument("--size", type=float, default=20.0, help="side of the square, m")
    gen.add_argument("--radius", type=float, nargs=2, default=(0.15, 0.25),
                     metavar=("MIN_M", "MAX_M"), help="trunk radius range, m")
    gen.add_argument("--min-spacing", type=float, default=1.0, help="centre spacing, m")
    gen.add_argument("--max-spacing", type=float, default=None, help="optional, m")
    gen.add_argument("--height", type=float, default=2.0, help="trunk height, m")
    gen.add_argument("--clear", type=float, nargs=2, action="append", default=[],
                     metavar=("X_M", "Y_M"),
                     help="keep a disc around this point free of trunks (repeatable)")
    gen.add_argument("--clear-radius", type=float, default=1.0, help="keep-clear radius, m")
    gen.add_argument("--out", type=Path, required=True, help="forest TOML to write")


def _cmd_forest(args: argparse.Namespace) -> int:
    from ground_station.forest_gen import generate_forest
    from protocol.forest import dump_forest

    try:
        forest = generate_forest(args.seed, args.count, args.size, tuple(args.radius),
                                 args.min_spacing, args.height, args.max_spacing,
                                 clear_xy_m=[tuple(c) for c in args.clear],
                                 clear_radius_m=args.clear_radius)
    except ValueError as exc:
        print(f"canopy forest generate: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(dump_forest(forest))
    print(f"wrote {args.out}: {len(forest.trunks)} of {args.count} trunks placed "
          f"({args.size:g} x {args.size:g} m, spacing >= {args.min_spacing:g} m)")
    return 0


def _add_fly(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("fly", help="fly a scenario or mission end to end and write a report",
                       description="Start the stack, fly one mission, write report.json, the "
                                   "flight log and figures, stop. Exit 0 completed, 1 failed, "
                                   "2 bad input.")
    p.add_argument("target", nargs="?", default="forest",
                   help="a shipped scenario (see `canopy scenarios`) or a mission TOML file "
                        "(default: forest)")
    p.add_argument("--controller", default=DEFAULT_CONTROLLER, choices=CONTROLLERS,
                   help=f"onboard controller (default {DEFAULT_CONTROLLER})")
    p.add_argument("--speed", type=_speed, default=None,
                   help="speed factor, or 'max' (default max)")
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (default runs/<scenario>-<controller>-<time>/)")
    p.add_argument("--seed", type=int, default=0, help="seed of noise, gusts and the planner")
    _add_conditions(p)
    _add_policy(p)
    _add_cruise_speed(p)
    _add_via(p)
    _add_lockstep(p)
    p.add_argument("--timeout", type=float, default=900.0, help="give up after N s of wall time")
    p.add_argument("--zenoh-endpoint", default=DEFAULT_ENDPOINT,
                   help=f"the stack's Zenoh endpoint (default {DEFAULT_ENDPOINT})")
    _add_secure(p)
    p.add_argument("--log-level", default="warning",
                   choices=["debug", "info", "warning", "error"])


def _cmd_fly(args: argparse.Namespace) -> int:
    from canopy.fly import fly
    from canopy.scenarios import FLEET_SCENARIOS, SCENARIOS

    shipped = SCENARIOS + FLEET_SCENARIOS
    if args.target not in shipped and not Path(args.target).is_file():
        print(f"canopy fly: {args.target!r} is neither a scenario ({', '.join(shipped)}) nor "
              "a mission file", file=sys.stderr)
        return 2
    return fly(args.target, controller=args.controller, speed=args.speed, out_dir=args.out,
               seed=args.seed, endpoint=args.zenoh_endpoint, timeout_s=args.timeout,
               conditions=args.conditions, policy=args.policy, cruise_speed_m_s=args.cruise_speed,
               secure=args.secure or args.certs is not None, certs_dir=args.certs, via=args.via,
               lockstep_link=args.lockstep == "link")


def _add_campaign(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("campaign", help="fly a grid (or a random sample) of scenarios x "
                                        "conditions x controllers x policies x seeds in "
                                        "parallel; resumable",
                       description="Fly every run of a campaign file's [campaign] table, each "
                                   "in a stack of its own, on a local process pool or a Ray "
                                   "cluster; write results.parquet, summary.md and "
                                   "metrics.png. Re-running resumes: finished runs are not "
                                   "flown again. Exit 0 all runs finished, 1 some left no "
                                   "report, 2 bad input, 130 interrupted.")
    p.add_argument("file", type=Path, help="campaign TOML file")
    p.add_argument("--workers", type=int, default=None,
                   help="flights at once on the local pool (default: one per core); with "
                        "--ray local, the local instance's CPUs")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="fly on the Ray cluster at ADDRESS (e.g. ray://host:10001, auto), or "
                        "'local' for a private instance on 127.0.0.1; needs canopy-sil[ray]")
    p.add_argument("--out", type=Path, default=None, help="out folder (default: the file's "
                                                          "`out`, else runs/campaign-<name>)")
    p.add_argument("--log-level", default="warning",
                   choices=["debug", "info", "warning", "error"])


def _cmd_campaign(args: argparse.Namespace) -> int:
    import dataclasses

    from canopy.campaign import CampaignBusyError, CampaignFileError, load_campaign, run_campaign

    if args.workers is not None and args.workers < 1:
        print("canopy campaign: --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        campaign = load_campaign(args.file)
    except CampaignFileError as exc:
        print(f"canopy campaign: {exc}", file=sys.stderr)
        return 2
    if args.out is not None:
        campaign = dataclasses.replace(campaign, out_dir=args.out)
    if args.ray is not None:
        import importlib.util

        if importlib.util.find_spec("ray") is None:  # not imported here: see _run_ray
            print("canopy campaign: --ray needs Ray: pip install 'canopy-sil[ray]'",
                  file=sys.stderr)
            return 2
    try:
        return run_campaign(campaign, workers=args.workers, ray_address=args.ray)
    except CampaignBusyError as exc:
        print(f"canopy campaign: {exc}", file=sys.stderr)
        return 1


def _cmd_scenarios(_args: argparse.Namespace) -> int:
    from canopy.scenarios import SCENARIOS, scenario_path

    for name in SCENARIOS:
        path = scenario_path(name)
        first = next((line[2:] for line in path.read_text().splitlines()
                      if line.startswith("# ")), "")
        print(f"{name:<11} {path}\n            {first}")
    return 0


def _add_plot(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("plot", help="regenerate a flight's figures from its log folder")
    p.add_argument("log", type=Path, help="the flight log folder (a run's flight/)")
    p.add_argument("--out", type=Path, default=None, help="figure folder (default LOG/../figures)")


def _cmd_plot(args: argparse.Namespace) -> int:
    from canopy.figures import plot_flight

    if not args.log.is_dir():
        print(f"canopy plot: no flight log folder at {args.log}", file=sys.stderr)
        return 2
    try:
        paths = plot_flight(args.log, args.out or args.log.parent / "figures")
    except (ValueError, OSError) as exc:
        print(f"canopy plot: {exc}", file=sys.stderr)
        return 1
    for path in paths:
        print(f"wrote {path}")
    return 0


def _add_export(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("export", help="export a flight log for other tools (mcap: Foxglove)")
    ops = p.add_subparsers(dest="op", required=True)
    mcap = ops.add_parser("mcap", help="write a flight log as one MCAP file with Foxglove's "
                                       "schemas",
                          description="Write the flight log as MCAP: /tf, /<vid>/pose, "
                                      "/<vid>/odom, /<vid>/reference (Foxglove schemas), "
                                      "/<vid>/motors, /<vid>/errors (JSON), /forest (scene), "
                                      "/events (log); every timestamp is sim time.")
    mcap.add_argument("log", type=Path,
                      help="the flight log folder (a run's flight/, or the run folder)")
    mcap.add_argument("--out", type=Path, default=None,
                      help="MCAP file to write (default LOG.mcap, beside the folder)")
    mcap.add_argument("--vehicle-id", default=DEFAULT_VEHICLE_ID,
                      help=f"vehicle id in the topic names (default {DEFAULT_VEHICLE_ID})")


def _cmd_export(args: argparse.Namespace) -> int:
    from canopy.export_mcap import export_mcap
    from canopy.foxglove import layout_path

    log: Path = args.log
    if log.is_dir() and not any(log.glob("*.parquet")) and (log / "flight").is_dir():
        log = log / "flight"  # a run folder was given: its flight log
    if not log.is_dir():
        print(f"canopy export mcap: no flight log folder at {args.log}", file=sys.stderr)
        return 2
    out = args.out or log.parent / f"{log.resolve().name}.mcap"
    try:
        counts = export_mcap(log, out, vehicle_id=args.vehicle_id)
    except (ValueError, OSError) as exc:
        print(f"canopy export mcap: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    for topic, count in counts.items():
        print(f"  {topic:<20} {count:>7} messages")
    print(f"Foxglove layout (vehicle cf1): {layout_path()}")
    return 0


def _add_passthrough(sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str,
                     text: str) -> None:
    # Listed for `canopy --help`; main() hands these command lines to training/ directly.
    sub.add_parser(name, help=text)


def build_parser() -> argparse.ArgumentParser:
    """The ``canopy`` argument parser."""
    parser = argparse.ArgumentParser(prog="canopy", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_fly(sub)
    sub.add_parser("scenarios", help="list the shipped scenarios")
    _add_up(sub)
    _add_mission(sub)
    _add_certs(sub)
    _add_plan(sub)
    _add_forest(sub)
    _add_plot(sub)
    _add_export(sub)
    _add_passthrough(sub, "train", "train the paper's policy with PPO (--task hover|track, "
                                   "--seed, --minutes|--steps, --out)")
    _add_passthrough(sub, "eval", "fly a policy in the PyBullet vehicle and write eval.json "
                                  "(--task hover|track, --policy, --episodes, --out)")
    _add_bench(sub)
    _add_campaign(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``canopy`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("train", "eval"):
        # Hand the whole command line to the trainer's / evaluator's own parser.
        logging.basicConfig(level=logging.INFO,
                            format="%(asctime)s %(levelname)-7s [canopy] %(name)s: %(message)s")
        if argv[0] == "train":
            from training.ppo import main as train_main

            return int(train_main(argv[1:]))
        from training.evaluate import main as eval_main

        return int(eval_main(argv[1:]))
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, getattr(args, "log_level", "info").upper()),
                        format="%(asctime)s %(levelname)-7s [canopy] %(name)s: %(message)s")
    handlers = {"fly": _cmd_fly,
                "scenarios": _cmd_scenarios, "plot": _cmd_plot, "up": _cmd_up,
                "mission": _cmd_mission, "certs": _cmd_certs, "plan": _cmd_plan,
                "forest": _cmd_forest, "bench": _cmd_bench, "export": _cmd_export,
                "campaign": _cmd_campaign}
    return handlers[args.command](args)
