"""What every stack process shares at its command line: the common options, logging, stop signals.

The supervisor starts each process as ``python -m <package> --zenoh-endpoint ... --namespace ...
--vehicle-id ... --log-level ...`` (and ``--certs DIR --cert NAME`` on the secure bus); these
options are defined once here so the supervisor and the process shells cannot drift apart.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import NoReturn

from protocol.fleet import fleet_vehicle_ids
from protocol.keys import DEFAULT_NAMESPACE, DEFAULT_VEHICLE_ID, Keys
from protocol.security import (
    Security,
    TlsIdentity,
    default_certs_dir,
    needs_security,
    process_common_name,
)
from protocol.session import DEFAULT_ENDPOINT, LOOPBACK_ANY_PORT, ZenohConfig
from protocol.state_dir import VehicleStateDir, default_state_dir

LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Add --zenoh-endpoint, --listen, --namespace, --vehicle-id, --certs, --cert, --log-level."""
    parser.add_argument("--zenoh-endpoint", default=DEFAULT_ENDPOINT,
                        help=f"Zenoh endpoint to connect to (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--listen", default=LOOPBACK_ANY_PORT,
                        help="Zenoh endpoint this process listens on (default: a free "
                             "loopback port); 'none' for no listener")
    parser.add_argument("--namespace", default=DEFAULT_NAMESPACE, help="key namespace")
    parser.add_argument("--vehicle-id", default=DEFAULT_VEHICLE_ID, help="vehicle id")
    parser.add_argument("--log-level", default="info",
                        choices=["debug", "info", "warning", "error"], help="log level")
    add_certs_arguments(parser, "this process's certificate name in DIR (default: its role's, "
                                "e.g. sim or onboard.<vid>)")


def add_lockstep_argument(parser: argparse.ArgumentParser, role: str) -> None:
    """Add --lockstep-endpoint (the simulator listens there, the autopilot connects)."""
    parser.add_argument("--lockstep-endpoint", default=None, metavar="ENDPOINT",
                        help=f"the private lockstep link with the {role} (Zenoh lowlatency, "
                             "e.g. unixsock-stream//run/canopy-cf1.sock; both processes must "
                             "be given the same one; default: the lockstep runs over the bus). "
                             "Open bus, one vehicle only")


def lockstep_link_config(args: argparse.Namespace, *, listen: bool) -> ZenohConfig | None:
    """The lockstep link session --lockstep-endpoint asks for (None: the lockstep is on the bus).

    Raises:
        SystemExit: the link was asked for on the secure bus or for a fleet (the message
            says why).
    """
    endpoint = args.lockstep_endpoint
    if endpoint is None:
        return None
    if args.certs is not None or needs_security([args.zenoh_endpoint, args.listen]):
        raise SystemExit("--lockstep-endpoint is for the open bus: on the secure bus the "
                         "lockstep stays on the bus, where every link is mutual TLS")
    if getattr(args, "vehicles", 1) != 1:
        raise SystemExit("--lockstep-endpoint is for one vehicle; a fleet's lockstep runs "
                         "over the bus")
    try:
        return ZenohConfig.for_lockstep_link(endpoint, listen=listen)
    except ValueError as exc:
        raise SystemExit(f"--lockstep-endpoint: {exc}") from None


def add_state_dir_argument(parser: argparse.ArgumentParser) -> None:
    """Add --state-dir (the stack's state directory, :mod:`protocol.state_dir`)."""
    parser.add_argument("--state-dir", type=Path, default=None,
                        help="the stack's state directory: what a vehicle keeps across "
                             "restarts (default $XDG_STATE_HOME/canopy, else "
                             "~/.local/state/canopy)")


def vehicle_state_dir_from_args(args: argparse.Namespace) -> VehicleStateDir:
    """This vehicle's state folder, from --state-dir (or the default) and the keys."""
    root = args.state_dir if args.state_dir is not None else default_state_dir()
    return VehicleStateDir(root, args.namespace, args.vehicle_id)


def view_vehicle_ids(args: argparse.Namespace) -> tuple[str, ...]:
    """The vehicles a live view shows: ``cf1`` … ``cfN`` with ``--vehicles N`` > 1, else the
    one ``--vehicle-id``.

    Raises:
        ValueError: ``--vehicles`` out of range, or a fleet with another ``--vehicle-id``.
    """
    if args.vehicles == 1:
        return (args.vehicle_id,)
    ids = fleet_vehicle_ids(args.vehicles)
    if args.vehicle_id not in (DEFAULT_VEHICLE_ID, ids[0]):
        raise ValueError(f"a fleet's vehicles are {ids[0]} … {ids[-1]}, not --vehicle-id "
                         f"{args.vehicle_id}")
    return ids


def add_view_vehicles_argument(parser: argparse.ArgumentParser) -> None:
    """Add --vehicles N (a live view of a whole fleet, :func:`view_vehicle_ids`)."""
    parser.add_argument("--vehicles", type=int, default=1, metavar="N",
                        help="show the fleet cf1 … cfN (default 1: the one --vehicle-id)")


def add_certs_arguments(parser: argparse.ArgumentParser, cert_help: str) -> None:
    """Add --certs DIR and --cert NAME (the secure bus: mutual TLS and access control)."""
    parser.add_argument("--certs", type=Path, default=None, metavar="DIR",
                        help="run the Zenoh links over mutual TLS with the certificates in DIR "
                             "(made by `canopy certs init`); on by default, with "
                             f"{default_certs_dir()}, when an endpoint is not loopback")
    parser.add_argument("--cert", default=None, metavar="NAME", help=cert_help)


def security_from_args(args: argparse.Namespace, default_cert: str) -> Security | None:
    """The session's :class:`Security` from --certs/--cert, or None for the open bus.

    Secure when --certs is given, or when --zenoh-endpoint or --listen is not loopback (or
    already ``tls/``): then with the default folder. ``default_cert``: the certificate name
    used without --cert.

    Raises:
        FileNotFoundError: a certificate file is missing.
    """
    endpoints = [args.zenoh_endpoint, getattr(args, "listen", "none")]
    certs = args.certs
    if certs is None and needs_security(endpoints):
        certs = default_certs_dir()
    if certs is None:
        return None
    return Security(TlsIdentity.from_dir(certs, args.cert or default_cert),
                    namespace=args.namespace, vehicle_ids=_vehicle_ids(args))


def _vehicle_ids(args: argparse.Namespace) -> tuple[str, ...]:
    """The vehicles whose rules a session enforces: a fleet's every vehicle for the processes
    that serve them all (``--vehicles N``: the simulator, the ground station), else its own."""
    vehicles = getattr(args, "vehicles", 1)
    return fleet_vehicle_ids(vehicles) if vehicles > 1 else (args.vehicle_id,)


def zenoh_config_from_args(args: argparse.Namespace, process: str) -> ZenohConfig:
    """The peer session configuration the common options describe, for one stack process.

    ``process``: ``sim_bridge``, ``onboard``, ``ground_station`` or ``recorder`` (names its
    certificate when --cert is not given).

    Raises:
        SystemExit: a certificate file is missing (the message names it).
    """
    listen = () if args.listen == "none" else (args.listen,)
    connect = () if args.zenoh_endpoint == "none" else (args.zenoh_endpoint,)
    try:
        common_name = process_common_name(process, args.vehicle_id)
    except ValueError:  # a process with no role of its own (the live views): open bus only
        if args.certs is not None or needs_security([args.zenoh_endpoint, args.listen]):
            raise SystemExit(f"{process}: not available on the secure bus yet (it has no "
                             "certificate role)") from None
        return ZenohConfig(mode="peer", listen=listen, connect=connect)
    try:
        security = security_from_args(args, common_name)
    except FileNotFoundError as exc:
        raise SystemExit(f"{process}: {exc}") from None
    return ZenohConfig(mode="peer", listen=listen, connect=connect).secured(security)


def keys_from_args(args: argparse.Namespace) -> Keys:
    """The key table the common options describe."""
    return Keys(namespace=args.namespace, vehicle_id=args.vehicle_id)


def setup_logging(level: str, process: str) -> None:
    """Configure root logging for a process shell (stderr, one line per record)."""
    logging.basicConfig(level=getattr(logging, level.upper()),
                        format=f"%(asctime)s %(levelname)-7s [{process}] %(name)s: %(message)s")


def install_stop_handlers(on_stop: Callable[[], None]) -> None:
    """Call ``on_stop`` once on SIGTERM or SIGINT (a second signal is ignored)."""
    stopped = False

    def handler(signum: int, _frame: FrameType | None) -> None:
        nonlocal stopped
        if not stopped:
            stopped = True
            logging.getLogger(__name__).info("received %s, stopping",
                                             signal.Signals(signum).name)
            on_stop()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def exit_process(code: int) -> NoReturn:
    """End a process shell whose ``main`` has returned ``code`` (its sessions closed, its files
    written): flush logging and the standard streams, then leave with ``os._exit``.

    This skips the interpreter's teardown, which after importing torch (the onboard process)
    or pyarrow (the recorder) is the slowest part of a stop — long enough on a loaded machine
    to break the promise that a stopped stack's children are gone within 2 s (ARCHITECTURE.md,
    "Failure semantics"). Call it only where nothing is left to run at exit.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed or broken pipe: nothing left to say
            stream.flush()
    os._exit(code)


EXIT_CONFIG = 78
"""Exit status of a process that cannot run as configured (sysexits ``EX_CONFIG``: a port it
must bind is taken, a file it needs is unusable). Its last error line says why; the
supervisor does not restart it (the same configuration would fail again) but reports it."""

SUPERVISOR_PID_ENV = "CANOPY_SUPERVISOR_PID"
"""Environment variable through which the supervisor gives its children its pid."""

NICE_ENV = "CANOPY_NICE"
"""Environment variable through which the supervisor asks a child to lower its own CPU
priority (a ``nice`` increment, 0 … 19)."""

_PR_SET_PDEATHSIG = 1


def die_with_supervisor() -> None:
    """If started by the supervisor, get SIGTERM when it dies (Linux), so no child is orphaned,
    and take the CPU priority it asks for (:data:`NICE_ENV`).

    The child sets both itself (rather than through ``preexec_fn``, which is unsafe in a
    parent that runs threads, as Zenoh's runtime does), before it starts any thread, so every
    thread inherits the priority. If the supervisor is already gone, exit.
    """
    import os

    expected = os.environ.get(SUPERVISOR_PID_ENV)
    if expected:
        die_with_parent(int(expected))
        nice = os.environ.get(NICE_ENV, "0")
        try:
            increment = int(nice)
        except ValueError:
            logging.getLogger(__name__).warning("%s=%r is not an integer: ignored", NICE_ENV, nice)
            return
        if 0 < increment <= 19:
            os.nice(increment)


def die_with_parent(parent_pid: int) -> None:
    """Get SIGTERM when the parent process dies (Linux ``PR_SET_PDEATHSIG``); exit at once if
    ``parent_pid`` is no longer the parent. Used by the supervisor's children and by helper
    processes such as the ground station's planning worker (a ``ProcessPoolExecutor``
    initializer), so that a ``kill -9`` orphans nothing."""
    import ctypes
    import os
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no prctl on this platform
        return
    if os.getppid() != parent_pid:
        raise SystemExit("parent process already gone; exiting")
