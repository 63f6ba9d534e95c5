"""A planned inspection flown as a MAVLink mission (``--via mission``) through the real stack.

`canopy mission send FILE --via mission --wait` against a running stack (the Supervisor in this
process: PID controller, the 50-trunk forest, the recorder): the ground station plans (TSP,
RRT*), uploads the legs as mission items, starts AUTO.MISSION and follows it to the landing.
`canopy fly FILE --via mission` the same end to end, with its report.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from canopy.fly import REPORT_KEYS
from canopy.mission_cli import request
from canopy.recorder import read_flight_log
from canopy.supervisor import StackConfig, Supervisor
from protocol.keys import Keys

pytestmark = pytest.mark.system


def _send(mission: Path, endpoint: str, namespace: str, *extra: str,
          timeout_s: float = 360.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "canopy", "mission", "send", str(mission), "--via", "mission",
         "--zenoh-endpoint", endpoint, "--namespace", namespace, *extra],
        capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL, check=False)


def test_that_canopy_mission_send_via_mission_flies_four_targets_without_collision(
        tmp_path: Path, forest_mission: Path, mission_stack: Callable[..., StackConfig],
        zenoh_endpoint: str, namespace: str) -> None:
    orbit = tmp_path / "orbit.toml"
    orbit.write_text(forest_mission.read_text() + '\n[[task]]\nkind = "circle"\ntrunk = 0\n'
                     'altitude_m = 1.0\n')
    keys = Keys(namespace=namespace)
    with Supervisor(mission_stack()) as supervisor:
        assert supervisor.wait_until_alive(30.0)
        refused = _send(orbit, zenoh_endpoint, namespace, timeout_s=60.0)
        assert refused.returncode == 1, refused.stdout + refused.stderr
        assert "task 1 (circle)" in refused.stderr and "need --via offboard" in refused.stderr
        assert request(zenoh_endpoint, keys, "status")["status"]["phase"] == "idle"
        sent = _send(forest_mission, zenoh_endpoint, namespace, "--wait", "--timeout", "300")
        status = request(zenoh_endpoint, keys, "status")["status"]
        time.sleep(1.5)  # let the recorder flush its last chunk
    assert sent.returncode == 0, sent.stdout[-3000:] + sent.stderr[-3000:]
    assert "accepted (via mission)" in sent.stdout
    assert status["phase"] == "completed", status
    assert status["via"] == "mission"
    assert status["targets_inspected"] == status["targets_total"] == 4
    events = status["events"]
    assert any(e.startswith("mission of ") and e.endswith(" items accepted; arming")
               for e in events), events
    log = read_flight_log(tmp_path / "flight")
    truth = log["truth"]
    assert max(truth["collision_count"].to_pylist()) == 0
    assert max(truth["z_m"].to_pylist()) > 0.7  # it flew
    assert truth["z_m"].to_pylist()[-1] < 0.05  # and landed
    assert log["setpoints"].num_rows == 0  # nothing was streamed: the vehicle flew itself
    assert log["reference"].num_rows == 0
    modes = [e["text"] for e in log["events"].to_pylist() if e["kind"] == "mode"]
    assert "px4 main 4 sub 4" in modes  # AUTO.MISSION
    armed = {e["text"] for e in log["events"].to_pylist() if e["kind"] == "armed"}
    assert armed == {"armed", "disarmed"}
    print(f"via mission: {status['plan']['targets_total']} targets, "
          f"{len(status['plan']['legs'])} legs, t_sim {status['t_sim_s']:.1f} s")


def test_that_canopy_fly_via_mission_reports_metrics_against_the_uploaded_items(
        tmp_path: Path, forest_mission: Path, zenoh_endpoint: str) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "canopy", "fly", str(forest_mission), "--via", "mission",
         "--controller", "pid", "--speed", "max", "--out", str(out), "--zenoh-endpoint",
         zenoh_endpoint, "--timeout", "300"],
        capture_output=True, text=True, timeout=360, stdin=subprocess.DEVNULL, check=False)
    report = json.loads((out / "report.json").read_text())
    assert set(report) == set(REPORT_KEYS)
    assert proc.returncode == 0, report
    assert report["completed"] is True and report["failure"] is None
    assert report["via"] == "mission" and report["schema_version"] == 3
    assert report["collisions"] == 0
    assert report["targets_inspected"] == report["targets_total"] == 4
    assert report["end_on_ground"] is True
    for key in ("tracking_err_rmse_m", "tracking_err_p95_m", "tracking_err_max_m",
                "yaw_tracking_err_rmse_deg"):
        assert report[key] is None, key
    assert "MAVLink mission" in report["metrics_null_reason"]
    assert report["min_clearance_m"] > 0.0
    assert report["cross_track_rmse_m"] < 0.10
    assert len(report["view_pose_err_m"]) == 4
    assert all(e is not None and e < 0.10 for e in report["view_pose_err_m"]), report
    assert all(e is not None and e < 5.0 for e in report["view_pose_err_deg"]), report
    plan = json.loads((out / "flight" / "plan.json").read_text())
    assert plan["via"] == "mission"
    items = plan["mission_items"]
    assert items[0]["command"] == "NAV_TAKEOFF" and items[-1]["command"] == "NAV_LAND"
    assert sorted(it["target"] for it in items if it["target"] >= 0) == [0, 1, 2, 3]
    print(f"via mission report: cross-track {report['cross_track_rmse_m']:.3f} m rmse, "
          f"view poses {report['view_pose_err_m']} m, clearance "
          f"{report['min_clearance_m']:.3f} m, {report['duration_sim_s']} s sim, "
          f"{len(items)} items, wall {report['wall_s']} s")
