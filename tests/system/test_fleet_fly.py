"""`canopy fly fleet-gap`: two vehicles through one narrow gap, end to end at --speed max, on
the secure bus (mutual TLS, each autopilot with its own ``onboard.cf<k>`` certificate, the
access rules of both vehicles)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from canopy.fly import FLEET_REPORT_KEYS, REPORT_KEYS
from canopy.recorder import read_flight_log

pytestmark = pytest.mark.system


def test_that_fleet_gap_flies_both_vehicles_through_the_gap_apart(tmp_path: Path,
                                                                  zenoh_endpoint: str) -> None:
    out, certs = tmp_path / "fleet-gap", tmp_path / "certs"
    proc = subprocess.run(
        [sys.executable, "-m", "canopy", "fly", "fleet-gap", "--controller", "pid",
         "--speed", "max", "--out", str(out), "--zenoh-endpoint", zenoh_endpoint,
         "--timeout", "420", "--secure", "--certs", str(certs)],
        capture_output=True, text=True, timeout=600, check=False)
    report = json.loads((out / "report.json").read_text())
    assert proc.returncode == 0, (report["failure"], proc.stderr[-2000:])
    assert {p.name for p in certs.glob("onboard.*.pem")} == {"onboard.cf1.pem",
                                                             "onboard.cf2.pem"}
    # Each autopilot linked over TLS with its own certificate; the hub admits its liveliness
    # token and motor commands only under that role, so a flight that completed had both.
    for vid in ("cf1", "cf2"):
        assert f"mutual TLS as onboard.{vid})" in (out / "logs" / f"onboard@{vid}.log").read_text()
    assert "mutual TLS as sim)" in (out / "logs" / "sim_bridge.log").read_text()
    assert set(report) == {*REPORT_KEYS, *FLEET_REPORT_KEYS}
    assert report["completed"] is True and report["failure"] is None
    assert report["collisions"] == 0
    assert report["targets_inspected"] == report["targets_total"] == 2
    assert [v["vehicle"] for v in report["vehicles"]] == ["cf1", "cf2"]
    for vehicle in report["vehicles"]:
        assert vehicle["completed"] is True and vehicle["collisions"] == 0
        assert vehicle["targets_inspected"] == vehicle["targets_total"] == 1
        assert vehicle["end_on_ground"] is True
        assert vehicle["log_complete"] is True
        # metrics on each vehicle's truth against its own planned reference
        assert vehicle["tracking_err_rmse_m"] is not None
        assert vehicle["tracking_err_rmse_m"] < 0.10
    # The separation from the truth, on the sim steps both logs share (planned: 0.606 m).
    assert report["min_separation_m"] >= 0.5
    assert report["planned_min_separation_m"] >= 0.5
    # One common start: both vehicles' references begin at the release (within a tick).
    release = report["release_sim_s"]
    for vid in ("cf1", "cf2"):
        log = read_flight_log(out / "flight" / vid)
        t_ref = np.asarray(log["reference"]["t_sim_s"])
        assert t_ref.min() >= release and t_ref.min() - release < 0.1
        assert (out / "flight" / vid / "plan.json").is_file()
    # The flown makespan is the longest vehicle's, near the planned one (the references run
    # on sim time; the carrot stalls while a vehicle lags; the last sample logged is just
    # before the end). Measured 43.67 s flown, 43.70 s planned.
    times = [v["mission_time_s"] for v in report["vehicles"]]
    assert all(v["planned_time_s"] > 0 for v in report["vehicles"])
    assert report["makespan_s"] == max(times)
    assert report["planned_makespan_s"] - 1.0 <= report["makespan_s"] \
        <= report["planned_makespan_s"] + 15.0
    assert report["baseline_makespan_s"] > 0
    image = np.asarray(Image.open(out / "figures" / "top_view.png").convert("L"), dtype=float)
    assert image.shape[0] > 400 and image.std() > 10.0
