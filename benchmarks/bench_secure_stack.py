"""The whole stack's lockstep rate on the open bus and on the secure bus, in one run.

Usage::

    .venv/bin/python benchmarks/bench_secure_stack.py [--rounds 3] [--window 5]

Each round starts ``canopy up``'s supervisor (sim_bridge, onboard with the PID controller,
disarmed, ground_station; no recorder) at ``--speed max`` on a private loopback port, once
open and once with ``secure=True`` (mutual TLS on every link, every session enforcing the
access control; certificates in a temporary folder), and once open with the lockstep over the
bus (``lockstep_link=False``: the secure bus always runs it there, so this is the secure bus's
like-for-like), alternating so that the load of the shared machine falls on all alike. An
outside client (on the secure bus: an ``observer`` certificate) keeps only the newest
``vehicle/state`` (a ring of one, so it costs the loop next to nothing) and reads the
``step_id`` advance over ``--window`` seconds of wall time after a 2 s warm-up: control
steps/s. Prints every round, the best of each mode and their ratios.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from canopy.certs import init_certs, issue_client
from canopy.supervisor import StackConfig, Supervisor
from protocol.codec import decode_vehicle_state
from protocol.keys import Keys
from protocol.security import Security, TlsIdentity
from protocol.session import ZenohConfig, free_loopback_port, open_session

logger = logging.getLogger("bench")


def _latest_step(sub: zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]]) -> int:
    """The ``step_id`` of the newest state held (blocks until there is one)."""
    sample = sub.recv()
    return decode_vehicle_state(sample.payload.to_bytes()).step_id


MODES = ("open", "open_bus", "secure")
"""The open stack (the lockstep on its link), the open stack with the lockstep over the bus,
the secure stack (the lockstep over the bus, every link mutual TLS)."""


def measure(secure: bool, certs: Path, window_s: float, run: int, *,
            lockstep_link: bool = True) -> float:
    """Control steps/s of one stack, open or secure, seen from an outside client."""
    namespace = f"bsec{os.getpid()}r{run}"
    config = StackConfig(endpoint=f"tcp/127.0.0.1:{free_loopback_port()}", namespace=namespace,
                         speed=None, controller="pid", log_level="warning",
                         log_dir=certs.parent / f"logs-{run}", secure=secure, certs_dir=certs,
                         lockstep_link=lockstep_link,
                         extra_args={"ground_station": ("--no-gateway",)})
    security = Security(TlsIdentity.from_dir(certs.parent / "clients", "watcher"), namespace,
                        (config.vehicle_id,)) if secure else None
    with Supervisor(config) as supervisor:
        if not supervisor.wait_until_alive(30.0):
            raise RuntimeError("the stack did not come up")
        client = open_session(ZenohConfig.for_client(config.bus_endpoint).secured(security))
        try:
            sub = client.declare_subscriber(Keys(namespace=namespace).vehicle_state,
                                            zenoh.handlers.RingChannel(1))
            _latest_step(sub)
            time.sleep(2.0)
            t0, s0 = time.perf_counter(), _latest_step(sub)
            time.sleep(window_s)
            t1, s1 = time.perf_counter(), _latest_step(sub)
            sub.undeclare()
        finally:
            client.close()
    return (s1 - s0) / (t1 - t0)


def main(argv: list[str] | None = None) -> int:
    """Alternate open and secure stacks; print the rates and their ratio."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3, help="open + secure pairs")
    parser.add_argument("--window", type=float, default=5.0, help="measurement window, s")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    rates: dict[str, list[float]] = {mode: [] for mode in MODES}
    with tempfile.TemporaryDirectory(prefix="canopy-bench-secure-") as tmp:
        certs = Path(tmp) / "certs"
        init_certs(certs)
        issue_client("watcher", "observer", certs, Path(tmp) / "clients")
        for run in range(args.rounds):
            for mode in MODES:
                rate = measure(mode == "secure", certs, args.window, run,
                               lockstep_link=mode == "open")
                rates[mode].append(rate)
                print(f"round {run + 1} {mode:<6} {rate:8.0f} control steps/s", flush=True)
    best = {mode: max(v) for mode, v in rates.items()}
    for mode in MODES:
        print(f"best {mode:<8} {best[mode]:8.0f} control steps/s ({best[mode] / 100:.0f}x real "
              "time)")
    print(f"secure / open: {best['secure'] / best['open']:.3f}; secure / open over the bus: "
          f"{best['secure'] / best['open_bus']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
