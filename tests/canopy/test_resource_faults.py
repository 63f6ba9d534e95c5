"""Resource faults: the recorder on a full disk (a file-size limit), a MAVLink UDP port taken."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from canopy.fly import REPORT_KEYS, build_report
from canopy.recorder import (
    STATUS_FILE,
    read_flight_log,
    read_recorder_status,
    state_row,
    write_chunk,
)
from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import VehicleState
from protocol.session import ZenohConfig, open_session

FILE_SIZE_LIMIT = 16_000
"""Bytes: a chunk of a few hundred states fits (~7-9 kB), one of 3000 does not (~50 kB)."""


def _state(step: int) -> VehicleState:
    return VehicleState(step_id=step, t_sim_s=step * 0.01, pos_world_m=(0.0, 0.0, 0.001 * step),
                        vel_world_m_s=(0.0, 0.0, 0.0), quat_world_xyzw=(0.0, 0.0, 0.0, 1.0),
                        omega_body_rad_s=(0.0, 0.0, 0.0), motor_rpm=(1.0, 2.0, 3.0, 4.0))


LIMITED = (
    "import os, resource, sys\n"
    f"resource.setrlimit(resource.RLIMIT_FSIZE, ({FILE_SIZE_LIMIT}, {FILE_SIZE_LIMIT}))\n"
    "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])\n")
"""``python -c LIMITED python-args...``: run Python under the file-size limit (the limit only:
the recorder must itself ignore SIGXFSZ, else the kernel kills it at the first big write)."""


def _wait(predicate: object, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_that_the_recorder_survives_a_file_size_limit_and_says_from_when_the_log_is_incomplete(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    keys = Keys(namespace=namespace)
    out = tmp_path / "flight"
    session = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    recorder = subprocess.Popen(
        [sys.executable, "-c", LIMITED, "-m", "canopy.recorder", "--out", str(out),
         "--zenoh-endpoint", zenoh_endpoint, "--namespace", namespace, "--flush-period", "1.0"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # BLOCK, as the simulator publishes the state stream: Zenoh's default (DROP) may shed
        # part of a burst of 3000 puts at the publisher on a loaded machine, and those never
        # reach the recorder to be counted.
        pub = session.declare_publisher(
            keys.vehicle_state, congestion_control=zenoh.CongestionControl.BLOCK)
        _wait(lambda: pub.matching_status.matching, 30, "the recorder's subscriber")
        published: list[int] = []

        def publish(steps: range) -> None:
            for step in steps:
                pub.put(encode(_state(step)))
                published.append(step)

        def chunks() -> int:
            return len(list(out.glob("states-*.parquet")))

        publish(range(0, 20))  # a small chunk: written
        _wait(lambda: chunks() >= 1, 30, "the first chunk")
        publish(range(20, 3020))  # too big for the limit: lost, and counted
        _wait(lambda: read_recorder_status(out)["rows_dropped"], 30, "the failed write")
        written_before = chunks()
        publish(range(3020, 3040))  # small again: recording went on
        _wait(lambda: chunks() > written_before, 30, "a chunk after the failure")
        pub.undeclare()
        recorder.send_signal(signal.SIGTERM)
        output, _ = recorder.communicate(timeout=30)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
        session.close()
    assert recorder.returncode == 0, output  # neither SIGXFSZ nor EFBIG killed it
    status = read_recorder_status(out)
    logged = read_flight_log(out)["states"]["step_id"].to_pylist()
    lost = sorted(set(published) - set(logged))
    assert status["finished"] is True and status["complete"] is False
    assert status["rows_dropped"] == len(lost) >= 2000
    assert status["rows_written"] == len(logged)
    assert status["incomplete_from_sim_s"] == pytest.approx(lost[0] * 0.01)
    assert "File too large" in status["last_error"]
    assert set(range(3020, 3040)) <= set(logged)
    assert "the log is incomplete from t_sim" in output
    assert not list(out.glob("*.tmp"))  # no half-written file left behind


def _scan_run(tmp_path: Path) -> tuple[object, Path]:
    from canopy.scenarios import scenario_path
    from ground_station.mission import load_mission

    run = tmp_path / "run"
    (run / "flight").mkdir(parents=True)
    write_chunk(run / "flight", 1, {"truth": [state_row(_state(i)) for i in range(300)],
                                    "states": [state_row(_state(i)) for i in range(300)]})
    return load_mission(scenario_path("scan")), run


def test_that_the_report_says_whether_the_flight_log_is_complete_and_from_when_not(
        tmp_path: Path) -> None:
    mission, run = _scan_run(tmp_path)
    status = {"phase": "completed", "targets_total": 1, "targets_inspected": 1}

    def report() -> dict[str, object]:
        return build_report(mission, run, controller="pid", status=status,  # type: ignore[arg-type]
                            failure=None, wall_s=3.0)

    status_file = run / "flight" / STATUS_FILE
    body = {"v": 1, "complete": True, "incomplete_from_sim_s": None, "rows_written": 600,
            "rows_dropped": 0, "write_errors": 0, "last_error": None, "finished": True}
    status_file.write_text(json.dumps(body))
    complete = report()
    assert set(complete) == set(REPORT_KEYS)
    assert complete["log_complete"] is True and complete["log_incomplete_from_sim_s"] is None
    status_file.write_text(json.dumps(dict(
        body, complete=False, incomplete_from_sim_s=1.5, rows_dropped=412, write_errors=2,
        last_error="truth-000003.parquet: [Errno 27] File too large")))
    lossy = report()
    assert (lossy["log_complete"], lossy["log_incomplete_from_sim_s"],
            lossy["log_rows_dropped"]) == (False, 1.5, 412)
    assert "File too large" in str(lossy["log_error"])
    assert lossy["completed"] is True  # the flight itself completed
    # A recorder that never finished (killed): incomplete from the last row it wrote.
    status_file.write_text(json.dumps(dict(body, finished=False)))
    killed = report()
    assert killed["log_complete"] is False and killed["log_incomplete_from_sim_s"] == 2.99
    status_file.unlink()
    assert report()["log_complete"] is False


@pytest.mark.system
def test_that_canopy_up_stops_with_a_message_naming_a_taken_mavlink_port(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    busy = holder.getsockname()[1]
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "canopy", "up", "--controller", "pid", "--zenoh-endpoint",
             zenoh_endpoint, "--namespace", namespace, "--gcs-local-port", str(busy),
             "--duration", "60", "--log-dir", str(tmp_path / "logs"), "--status-period", "0"],
            capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL,
            env=dict(os.environ, PYTHONUNBUFFERED="1"), check=False)
    finally:
        holder.close()
    err = proc.stderr
    assert proc.returncode == 1, (proc.stdout, err)
    assert f"canopy up: ground_station: cannot start: MAVLink UDP gateway: the gcs link's port " \
           f"udp 127.0.0.1:{busy} is already in use" in err, err
    assert "restarting in" not in err  # no restart loop
    assert err.count("started ground_station") == 1
    assert "ground_station" in proc.stdout and "restarts 0" in proc.stdout
