"""The ``canopy`` command: one entry point for everything a user runs.

Sub-commands: ``up`` (run the three-process stack) and ``bench`` (benchmarks). Later issues
add ``fly``, ``mission``, ``plan``, ``scenarios``, ``train``, ``eval``, ``forest``, ``plot``.
Exit codes: 0 success, 1 failure, 2 bad input.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from protocol.keys import DEFAULT_NAMESPACE, DEFAULT_VEHICLE_ID
from protocol.session import DEFAULT_ENDPOINT

logger = logging.getLogger("canopy")


def _speed(text: str) -> float | None:
    from sim_bridge.__main__ import parse_speed

    return parse_speed(text)


def _add_up(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("up", help="start the three processes and keep them running",
                       description="Start sim_bridge, onboard and ground_station as separate "
                                   "processes, watch and restart them, stop all on Ctrl-C.")
    p.add_argument("--speed", type=_speed, default=1.0,
                   help="speed factor against the wall clock, or 'max' (default 1.0)")
    p.add_argument("--vehicle-id", default=DEFAULT_VEHICLE_ID)
    p.add_argument("--namespace", default=DEFAULT_NAMESPACE)
    p.add_argument("--forest", default=None, help="forest TOML file (default: no trunks)")
    p.add_argument("--zenoh-endpoint", default=DEFAULT_ENDPOINT,
                   help=f"the stack's Zenoh endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument("--duration", type=float, default=None,
                   help="run this many seconds of wall time, then shut down cleanly")
    p.add_argument("--controller", default="hover", choices=["hover"],
                   help="onboard controller (default hover)")
    p.add_argument("--no-restart", action="store_true", help="do not restart crashed children")
    p.add_argument("--restart-backoff", type=float, nargs=2, default=(0.5, 8.0),
                   metavar=("FIRST_S", "MAX_S"),
                   help="restart delay: first, doubling up to max (default 0.5 8.0)")
    p.add_argument("--status-period", type=float, default=10.0,
                   help="log the health lines every N s (0: only at the end)")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="write each process's output to DIR/<process>.log")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def _cmd_up(args: argparse.Namespace) -> int:
    from canopy.supervisor import StackConfig, Supervisor, install_signal_handlers

    if args.forest is not None and not Path(args.forest).is_file():
        print(f"canopy up: forest file not found: {args.forest}", file=sys.stderr)
        return 2
    if not 0 < args.restart_backoff[0] <= args.restart_backoff[1]:
        print("canopy up: --restart-backoff needs 0 < FIRST_S <= MAX_S", file=sys.stderr)
        return 2
    if args.duration is not None and not args.duration > 0:
        print("canopy up: --duration must be > 0", file=sys.stderr)
        return 2
    config = StackConfig(endpoint=args.zenoh_endpoint, namespace=args.namespace,
                         vehicle_id=args.vehicle_id, speed=args.speed, forest=args.forest,
                         controller=args.controller, log_level=args.log_level,
                         restart=not args.no_restart, log_dir=args.log_dir,
                         backoff_initial_s=args.restart_backoff[0],
                         backoff_max_s=args.restart_backoff[1])
    supervisor = Supervisor(config)
    install_signal_handlers(supervisor)
    try:
        supervisor.start()
    except Exception as exc:  # e.g. the endpoint is taken by another stack
        print(f"canopy up: cannot start the stack: {exc}", file=sys.stderr)
        supervisor.shutdown()
        return 1
    try:
        if not supervisor.wait_until_alive(timeout_s=30.0):
            logger.warning("not every process announced itself within 30 s")
        supervisor.run(duration_s=args.duration, status_period_s=args.status_period)
        lines = supervisor.summary_lines()
    finally:
        supervisor.shutdown()
    print("canopy up: summary")
    for line in lines:
        print("  " + line)
    return 0


def _add_bench(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("bench", help="benchmarks")
    what = p.add_subparsers(dest="what", required=True)
    sim = what.add_parser("sim", help="PyBullet stepping vs the lockstep loop over Zenoh")
    sim.add_argument("--steps", type=int, default=5000, help="control steps per measurement")
    sim.add_argument("--repeats", type=int, default=3, help="repeats (best is reported)")


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "sim":
        from canopy.bench import bench_sim

        bench_sim(steps=args.steps, repeats=args.repeats)
        return 0
    return 2


def build_parser() -> argparse.ArgumentParser:
    """The ``canopy`` argument parser."""
    parser = argparse.ArgumentParser(prog="canopy", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_up(sub)
    _add_bench(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``canopy`` console script."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, getattr(args, "log_level", "info").upper()),
                        format="%(asctime)s %(levelname)-7s [canopy] %(name)s: %(message)s")
    handlers = {"up": _cmd_up, "bench": _cmd_bench}
    return handlers[args.command](args)
