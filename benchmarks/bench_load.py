"""The stack under outside load: a mission flown while others watch and ask (issue 14, item 6).

Usage::

    .venv/bin/python benchmarks/bench_load.py [--scenario view-poses] [--out runs/load]

Flies ``canopy fly SCENARIO --controller rl`` four times on a private loopback port: at
``--speed 10`` and at ``--speed max``, each without and with the load. The load, started as
soon as the stack answers: an outside Zenoh client subscribed to ``<ns>/**`` (counting every
sample), 10 mission-status queries per second, and a MAVProxy session (``mavproxy.py
--master=udpin:…``, non-interactive) on the ground station's GCS link. Prints, per run,
whether the mission completed, its ``realtime_factor`` (sim time over wall time of the flown
part, from report.json), the samples the watcher saw and the status queries answered; then
the ratio of the loaded to the unloaded real-time factor at each speed. At ``--speed 10``
"keeps pace" means a real-time factor near 10 with the load as without it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from canopy.mission_cli import MissionClientError, request
from protocol.keys import Keys
from protocol.session import ZenohConfig, free_loopback_port, open_session

GCS_PORT = 14550
"""The ground station's GCS link (its gateway's default, PX4's)."""


class Load:
    """The outside load on one stack: a ``<ns>/**`` watcher, status queries at 10 Hz and
    MAVProxy on the GCS link. Call :meth:`start` once the stack answers, then :meth:`stop`."""

    def __init__(self, endpoint: str, out: Path) -> None:
        self.endpoint = endpoint
        self.out = out
        self.samples = 0
        self.queries_answered = 0
        self.queries_failed = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._mavproxy: subprocess.Popen[bytes] | None = None

    def _count(self, _sample: object) -> None:
        self.samples += 1

    def _query_loop(self) -> None:
        keys = Keys()
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                request(self.endpoint, keys, "status", timeout_s=1.0)
                self.queries_answered += 1
            except MissionClientError:
                self.queries_failed += 1
            self._stop.wait(max(0.0, 0.1 - (time.monotonic() - t0)))

    def start(self) -> None:
        """Attach the watcher, the query loop and MAVProxy."""
        self.session = open_session(ZenohConfig.for_client(self.endpoint))
        self.sub = self.session.declare_subscriber("canopy/**", self._count)
        thread = threading.Thread(target=self._query_loop, daemon=True)
        thread.start()
        self._threads.append(thread)
        mavproxy = Path(sys.executable).with_name("mavproxy.py")
        exe = str(mavproxy) if mavproxy.exists() else shutil.which("mavproxy.py")
        if exe is not None:
            home = self.out / "mavproxy-home"
            home.mkdir(parents=True, exist_ok=True)
            self._mavproxy = subprocess.Popen(
                [sys.executable, exe, f"--master=udpin:127.0.0.1:{GCS_PORT}",
                 "--non-interactive", "--no-state"], cwd=home, env=dict(os.environ, HOME=str(home)),
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def stop(self) -> dict[str, Any]:
        """Detach everything; what the load saw."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=5)
        if self._mavproxy is not None:
            self._mavproxy.terminate()
            self._mavproxy.wait(timeout=10)
        self.sub.undeclare()
        self.session.close()
        return {"samples_seen": self.samples, "status_queries_answered": self.queries_answered,
                "status_queries_failed": self.queries_failed,
                "mavproxy": self._mavproxy is not None}


def fly_once(scenario: str, speed: str, loaded: bool, out: Path) -> dict[str, Any]:
    """One ``canopy fly``; its report's headline and, loaded, what the load saw."""
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    run = out / f"{scenario}-{speed}-{'loaded' if loaded else 'quiet'}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "canopy", "fly", scenario, "--controller", "rl", "--speed", speed,
         "--out", str(run), "--zenoh-endpoint", endpoint, "--timeout", "600"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    load = Load(endpoint, run) if loaded else None
    seen: dict[str, Any] = {}
    try:
        if load is not None:
            deadline = time.monotonic() + 60
            while True:  # the stack is up once its ground station answers
                try:
                    request(endpoint, Keys(), "status", timeout_s=1.0)
                    break
                except MissionClientError:
                    if time.monotonic() > deadline or proc.poll() is not None:
                        raise RuntimeError("the stack never answered") from None
            load.start()
        proc.wait(timeout=900)
    finally:
        if load is not None:
            seen = load.stop()
        if proc.poll() is None:
            proc.kill()
    report = json.loads((run / "report.json").read_text())
    return {"scenario": scenario, "speed": speed, "loaded": loaded,
            "completed": report["completed"], "failure": report["failure"],
            "realtime_factor": report["realtime_factor"], "duration_sim_s":
            report["duration_sim_s"], "tracking_err_rmse_m": report["tracking_err_rmse_m"],
            **seen}


def main() -> int:
    """Fly the four runs; print and write ``load.json``."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="view-poses")
    parser.add_argument("--out", type=Path, default=Path("runs/load"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [fly_once(args.scenario, speed, loaded, args.out)
            for speed in ("10", "max") for loaded in (False, True)]
    for r in rows:
        print(json.dumps(r))
    for speed in ("10", "max"):
        quiet, loaded = (next(r for r in rows if r["speed"] == speed and r["loaded"] == flag)
                         for flag in (False, True))
        print(f"--speed {speed}: real-time factor {quiet['realtime_factor']} quiet, "
              f"{loaded['realtime_factor']} loaded (ratio "
              f"{loaded['realtime_factor'] / quiet['realtime_factor']:.2f}); completed "
              f"{quiet['completed']} / {loaded['completed']}")
    (args.out / "load.json").write_text(json.dumps(rows, indent=1))
    return 0 if all(r["completed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
