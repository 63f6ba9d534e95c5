"""`canopy fly` on the shipped scenarios, the flight log's crash safety, `canopy plot`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from canopy.fly import REPORT_KEYS
from canopy.recorder import read_flight_log
from protocol.codec import decode_vehicle_state
from protocol.keys import Keys
from protocol.session import ZenohConfig, open_session

pytestmark = pytest.mark.system


# The shipped circle scenario's task (trunk 8 of the grove, 0.5 m radius, 0.25 m/s) as half a
# lap from a start 0.6 m off the circle: ~20 s of flight instead of ~50 s, the same metrics.
SHORT_CIRCLE = f"""
name = "short-circle"
forest = "{Path(__file__).resolve().parents[2] / 'canopy' / 'scenarios' / 'grove.toml'}"

[start]
position_m = [2.4, 5.8]
yaw_deg = 0.0

[[task]]
kind = "circle"
trunk = 8
radius_m = 0.5
altitude_m = 1.0
speed_m_s = 0.25
laps = 0.5
"""


def _fly(tmp_path: Path, scenario: str, endpoint: str,
         controller: str = "pid") -> tuple[int, dict[str, object]]:
    """Fly a scenario (a shipped name or a file) into ``tmp_path/<its stem>``."""
    out = tmp_path / Path(scenario).stem
    proc = subprocess.run(
        # --speed 4, not max: at max the ground station (paced by the wall clock) can starve on a
        # loaded machine and the vehicle drops out of offboard; the metrics here judge the
        # controllers, and test_that_a_scenario_at_speed_1_and_at_max_… covers max.
        [sys.executable, "-m", "canopy", "fly", scenario, "--controller", controller,
         "--speed", "4", "--out", str(out), "--zenoh-endpoint", endpoint, "--timeout", "240"],
        capture_output=True, text=True, timeout=300, check=False)
    report = json.loads((out / "report.json").read_text())
    return proc.returncode, report


@pytest.mark.parametrize(("scenario", "controller"), [("circle", "rl"), ("scan", "pid")])
def test_that_a_shipped_scenario_flies_and_reports(tmp_path: Path, zenoh_endpoint: str,
                                                   scenario: str, controller: str) -> None:
    code, report = _fly(tmp_path, scenario, zenoh_endpoint, controller)
    assert set(report) == set(REPORT_KEYS)
    assert code == 0, report
    assert report["completed"] is True and report["failure"] is None
    assert report["scenario"] == scenario and report["controller"] == controller
    assert report["conditions"]["name"] == "paper"  # the default
    assert report["collisions"] == 0
    assert report["fallback_engaged"] is False
    assert report["time_on_primary_s"] > 20.0
    assert report["min_clearance_m"] > 0.05
    assert report["cross_track_rmse_m"] < 0.10
    if scenario == "circle":
        # The default tracking policy with feed-forward setpoints, no lead (issue 11's circle
        # targets: radial <= 0.03 m, pointing <= 2 deg); measured 0.013 m / 0.004 m / 0.46 deg.
        assert report["policy"]["file"] == "paper_track.pt"
        assert report["tracking_err_rmse_m"] < 0.05
        assert report["radial_err_rmse_m"] < 0.03
        assert report["pointing_err_rmse_deg"] < 2.0
        assert report["altitude_err_max_m"] is None
    else:
        # the classical controller with the velocity/acceleration feed-forward (measured
        # 0.008 m; 0.18 m before the feed-forward)
        assert report["tracking_err_rmse_m"] < 0.05
        assert report["altitude_err_max_m"] < 0.05
        assert report["yaw_coverage_deg"] >= 350.0
        assert report["radial_err_rmse_m"] is None
    figures = tmp_path / scenario / "figures"
    for name in ("top_view.png", "timeseries.png"):
        image = np.asarray(Image.open(figures / name).convert("L"), dtype=float)
        assert image.shape[0] > 400 and image.shape[1] > 400
        assert image.std() > 10.0  # not blank


def test_that_canopy_plot_regenerates_the_figures_from_the_log_alone(tmp_path: Path,
                                                                    zenoh_endpoint: str) -> None:
    scenario = tmp_path / "short-circle.toml"
    scenario.write_text(SHORT_CIRCLE)
    code, _report = _fly(tmp_path, str(scenario), zenoh_endpoint)
    assert code == 0
    flight = tmp_path / "short-circle" / "flight"
    out = tmp_path / "replot"
    proc = subprocess.run([sys.executable, "-m", "canopy", "plot", str(flight), "--out",
                           str(out)], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    for name in ("top_view.png", "timeseries.png"):
        a = np.asarray(Image.open(out / name).convert("L"), dtype=float)
        b = np.asarray(Image.open(tmp_path / "short-circle" / "figures" / name).convert("L"),
                       dtype=float)
        assert a.shape == b.shape and a.std() > 10.0
        assert np.mean(np.abs(a - b)) < 1.0  # the same picture


def test_that_killing_the_recorder_mid_flight_keeps_the_log_whole(tmp_path: Path,
                                                                 zenoh_endpoint: str) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "canopy", "fly", "circle", "--controller", "pid", "--speed", "2",
         "--out", str(out), "--zenoh-endpoint", zenoh_endpoint, "--timeout", "200"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        flight = out / "flight"
        deadline = time.monotonic() + 60
        while len(list(flight.glob("states-*.parquet"))) < 8:
            assert time.monotonic() < deadline, "the recorder never wrote"
            time.sleep(0.2)
        recorder = int(subprocess.run(["pgrep", "-f", f"canopy.recorder.*{out}"],
                                      capture_output=True, text=True, check=False)
                       .stdout.split()[0])
        watcher = open_session(ZenohConfig.for_client(zenoh_endpoint))
        try:
            sub = watcher.declare_subscriber(Keys().vehicle_state)
            step_at_kill = decode_vehicle_state(sub.recv().payload.to_bytes()).step_id
            os.kill(recorder, signal.SIGKILL)
            sub.undeclare()
        finally:
            watcher.close()
        time.sleep(1.0)
        log = read_flight_log(flight)  # every file on disk is whole
        steps = np.asarray(log["states"]["step_id"])
        assert len(steps) > 200
        assert np.all(np.diff(steps) == 1), "the log has a gap"
        # Everything up to the kill but the last chunk (1 s of wall time at --speed 2, i.e.
        # 200 ticks; allow one more chunk of slack for a loaded machine).
        assert steps[-1] >= step_at_kill - 400, (steps[-1], step_at_kill)
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=60)


def test_that_a_scenario_at_speed_1_and_at_max_gives_the_same_metrics(
        tmp_path: Path, zenoh_endpoint: str) -> None:
    scenario = tmp_path / "short-circle.toml"
    scenario.write_text(SHORT_CIRCLE)
    reports = {}
    for speed in ("1", "max"):
        out = tmp_path / f"circle-{speed}"
        proc = subprocess.run(
            [sys.executable, "-m", "canopy", "fly", str(scenario), "--controller", "pid",
             "--speed", speed, "--out", str(out), "--zenoh-endpoint", zenoh_endpoint,
             "--timeout", "240"],
            capture_output=True, text=True, timeout=300, check=False)
        assert proc.returncode == 0, proc.stdout[-2000:]
        reports[speed] = json.loads((out / "report.json").read_text())
    assert reports["max"]["realtime_factor"] > 1.5 * reports["1"]["realtime_factor"]
    for key in ("duration_sim_s", "tracking_err_rmse_m", "cross_track_rmse_m",
                "radial_err_rmse_m", "pointing_err_rmse_deg", "min_clearance_m"):
        a, b = reports["1"][key], reports["max"][key]
        print(f"{key}: speed 1 {a:.4f}, max {b:.4f}")
        # 10 % relative, with a floor in the metric's own unit: setpoint arrival at --speed 1
        # depends on the wall clock, so sub-millimetre / sub-0.1 degree differences are timing,
        # not behaviour (a CI run saw pointing 0.304 vs 0.347 deg).
        floor = 0.1 if key.endswith("_deg") else 0.2 if key.endswith("_s") else 2e-3
        assert abs(a - b) <= 0.10 * max(abs(a), abs(b)) + floor, key


def test_that_sigterm_to_canopy_fly_lands_the_vehicle_before_the_stack_stops(
        tmp_path: Path, zenoh_endpoint: str) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "canopy", "fly", "circle", "--controller", "pid", "--speed", "4",
         "--out", str(out), "--zenoh-endpoint", zenoh_endpoint, "--timeout", "200"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        watcher = open_session(ZenohConfig.for_client(zenoh_endpoint))
        try:
            sub = watcher.declare_subscriber(Keys().vehicle_state)
            while True:  # airborne, on the circle
                assert time.monotonic() < deadline, "never airborne"
                sample = sub.recv()
                state = decode_vehicle_state(sample.payload.to_bytes())
                if state.pos_world_m[2] > 0.9 and state.t_sim_s > 20.0:
                    break
            sub.undeclare()
        finally:
            watcher.close()
        os.kill(proc.pid, signal.SIGTERM)  # the supervisor alone, as a terminal's Ctrl-C is now
        assert proc.wait(timeout=120) == 130  # interrupted (after landing)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    report = json.loads((out / "report.json").read_text())
    assert report["failure"] == "interrupted by the operator"
    assert report["collisions"] == 0
    assert report["end_on_ground"] is True, report["end_pos_world_m"]
    assert report["end_pos_world_m"][2] < 0.05

def test_that_a_flight_goes_on_when_the_recorder_disk_is_full_and_the_report_says_so(
        tmp_path: Path, zenoh_endpoint: str) -> None:
    """Mid-flight, the recorder gets a 16 kB file-size limit (``prlimit``: as if its disk
    filled up; a chunk of more than a few hundred rows no longer fits)."""
    import resource

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "canopy", "fly", "scan", "--controller", "pid", "--speed", "max",
         "--out", str(out), "--zenoh-endpoint", zenoh_endpoint, "--timeout", "240"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        flight = out / "flight"
        deadline = time.monotonic() + 120
        # The first chunk (1 s of wall time): at --speed max on the lockstep link three chunks
        # could already be most of the scan's 70 s of sim, leaving too little flight to drop.
        while len(list(flight.glob("truth-*.parquet"))) < 1:
            assert time.monotonic() < deadline and proc.poll() is None, "the recorder never wrote"
            time.sleep(0.1)
        recorder = int(subprocess.run(["pgrep", "-f", f"canopy.recorder.*{out}"],
                                      capture_output=True, text=True, check=False)
                       .stdout.split()[0])
        resource.prlimit(recorder, resource.RLIMIT_FSIZE, (16_000, 16_000))
        stdout, _ = proc.communicate(timeout=280)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=60)
    report = json.loads((out / "report.json").read_text())
    assert set(report) == set(REPORT_KEYS)
    assert proc.returncode == 0 and report["completed"] is True, (report, stdout[-2000:])
    assert report["log_complete"] is False and report["log_rows_dropped"] > 1000
    assert "File too large" in report["log_error"]
    t0 = report["log_incomplete_from_sim_s"]
    truth = read_flight_log(flight)["truth"]
    steps = np.asarray(truth["step_id"].to_pylist())
    times = np.asarray(truth["t_sim_s"].to_pylist())
    # Nothing before t0 was lost: every tick before it is in the log, without a gap.
    before = steps[times < t0]
    assert len(before) > 100 and np.all(np.diff(np.sort(before)) == 1)
    assert before.min() == steps.min()
    assert t0 - times[times < t0].max() <= 0.01 + 1e-9  # ... up to the tick before t0
    assert "the flight log is incomplete from t_sim" in stdout
    recorder_log = (out / "logs" / "canopy.recorder.log").read_text()
    assert "the log is incomplete from t_sim" in recorder_log  # it ran to the end
    print(f"log incomplete from t_sim {t0} s; {report['log_rows_dropped']} rows lost; "
          f"{len(steps)} truth rows kept ({len(before)} before it)")
