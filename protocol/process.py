"""What every stack process shares at its command line: the common options, logging, stop signals.

The supervisor starts each process as ``python -m <package> --zenoh-endpoint ... --namespace ...
--vehicle-id ... --log-level ...``; these options are defined once here so the supervisor and
the three process shells cannot drift apart.
"""

from __future__ import annotations

import argparse
import logging
import signal
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from protocol.keys import DEFAULT_NAMESPACE, DEFAULT_VEHICLE_ID, Keys
from protocol.session import DEFAULT_ENDPOINT, LOOPBACK_ANY_PORT, ZenohConfig
from protocol.state_dir import VehicleStateDir, default_state_dir

LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Add --zenoh-endpoint, --listen, --namespace, --vehicle-id and --log-level."""
    parser.add_argument("--zenoh-endpoint", default=DEFAULT_ENDPOINT,
                        help=f"Zenoh endpoint to connect to (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--listen", default=LOOPBACK_ANY_PORT,
                        help="Zenoh endpoint this process listens on (default: a free "
                             "loopback port); 'none' for no listener")
    parser.add_argument("--namespace", default=DEFAULT_NAMESPACE, help="key namespace")
    parser.add_argument("--vehicle-id", default=DEFAULT_VEHICLE_ID, help="vehicle id")
    parser.add_argument("--log-level", default="info",
                        choices=["debug", "info", "warning", "error"], help="log level")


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


def zenoh_config_from_args(args: argparse.Namespace) -> ZenohConfig:
    """The peer session configuration the common options describe."""
    listen = () if args.listen == "none" else (args.listen,)
    connect = () if args.zenoh_endpoint == "none" else (args.zenoh_endpoint,)
    return ZenohConfig(mode="peer", listen=listen, connect=connect)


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


EXIT_CONFIG = 78
"""Exit status of a process that cannot run as configured (sysexits ``EX_CONFIG``: a port it
must bind is taken, a file it needs is unusable). Its last error line says why; the
supervisor does not restart it (the same configuration would fail again) but reports it."""

SUPERVISOR_PID_ENV = "CANOPY_SUPERVISOR_PID"
"""Environment variable through which the supervisor gives its children its pid."""

_PR_SET_PDEATHSIG = 1


def die_with_supervisor() -> None:
    """If started by the supervisor, get SIGTERM when it dies (Linux), so no child is orphaned.

    The child sets this itself (rather than through ``preexec_fn``, which is unsafe in a
    parent that runs threads, as Zenoh's runtime does). If the supervisor is already gone, exit.
    """
    import ctypes
    import os
    import sys

    expected = os.environ.get(SUPERVISOR_PID_ENV)
    if not expected or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no prctl on this platform
        return
    if str(os.getppid()) != expected:
        raise SystemExit("supervisor already gone; exiting")
