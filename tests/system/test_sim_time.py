"""Sim-time correctness: the same flight at --speed 1 and --speed max tracks the same way.

Take-off, then an offboard 1.5 m step with a 90° yaw (a `goto` mission flown by the ground
station's sim-time-indexed reference), with the classical controller, recorded by the flight
recorder. The two position traces (sim-stamped states), aligned at the start of the planned
reference (its first sample, stamped by the ground station in sim time), agree within 1 cm RMS.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from canopy.mission_cli import request, wait_for_mission
from canopy.recorder import read_flight_log
from canopy.supervisor import StackConfig, Supervisor
from protocol.forest import Bounds, Forest, dump_forest
from protocol.keys import Keys

pytestmark = pytest.mark.system

MISSION = """
name = "step"
forest = "forest.toml"
land = false
[start]
position_m = [1.0, 1.0]
[[task]]
kind = "goto"
position_m = [2.5, 1.0, 1.0]
yaw_deg = 90.0
"""


def _fly(tmp: Path, endpoint: str, namespace: str, speed: float | None) -> np.ndarray:
    tmp.mkdir()
    forest = Forest(bounds_m=Bounds(x_m=(0.0, 5.0), y_m=(0.0, 5.0), z_m=(0.0, 3.0)), trunks=())
    (tmp / "forest.toml").write_text(dump_forest(forest))
    (tmp / "mission.toml").write_text(MISSION)
    config = StackConfig(endpoint=endpoint, namespace=namespace, speed=speed,
                         forest=str(tmp / "forest.toml"), controller="pid",
                         spawn=(1.0, 1.0, 0.0), log_dir=tmp / "logs", record_dir=tmp / "log",
                         extra_args={"ground_station": ("--leg-budget", "0.2", "--no-gateway")})
    keys = Keys(namespace=namespace)
    with Supervisor(config) as supervisor:
        assert supervisor.wait_until_alive(30.0)
        assert request(endpoint, keys, "submit", path=str(tmp / "mission.toml"))["ok"]
        status = wait_for_mission(endpoint, keys, timeout_s=120, show=False)
        assert status["phase"] == "completed", status
        # Hold the final pose a while, then stop.
        t_end = status["t_sim_s"] + 4.0
        while (s := supervisor.latest_state()) is None or s.t_sim_s < t_end:
            time.sleep(0.05)
        time.sleep(1.5)
    log = read_flight_log(tmp / "log")
    # Aligned at the reference's start: the first planned-reference sample, stamped by the
    # ground station in the vehicle's sim time (its clock starts there, tau = 0): the step
    # response is the response to that reference. Not at the OFFBOARD switch: the reference
    # starts at the ground station's telemetry time when it sees the switch plus the preview,
    # and that telemetry (20 Hz of sim time) can be up to 0.05 s older than the switch. (Until
    # 2026-12-25 the recorder also stamped the switch with its newest state's time, late by the
    # skew between the downlink and the state stream: 0.01 s at speed 1, 0.03 s at max under
    # load; now it is the sim time of the tick that sent it, from the sample's attachment.)
    t0 = float(log["reference"]["t_sim_s"][0].as_py())
    events = log["events"].to_pylist()
    switch = next(e["t_sim_s"] for e in events
                  if e["kind"] == "statustext" and "-> OFFBOARD" in e["text"])
    setpoints = log["setpoints"]
    stamp, received = np.asarray(setpoints["t_sim_s"]), np.asarray(setpoints["rx_t_sim_s"])
    flown = (stamp >= t0) & (stamp <= t0 + 10.0)
    print(f"speed {speed or 'max'}: OFFBOARD logged {switch - t0:+.3f} s from the reference's "
          f"start; setpoints received >= {np.min(stamp[flown] - received[flown]):.3f} s ahead "
          f"of their stamps (recorder's clock)")
    st = log["states"]
    t = np.asarray(st["t_sim_s"]) - t0
    xyz = np.column_stack([st["x_m"], st["y_m"], st["z_m"]])
    window = (t >= 0.0) & (t <= 10.0)
    grid = np.arange(0.0, 10.0, 0.01)
    return np.column_stack([np.interp(grid, t[window], xyz[window, k]) for k in range(3)])


def test_that_speed_1_and_speed_max_fly_the_same_step_response(
        tmp_path: Path, zenoh_endpoint: str, namespace: str) -> None:
    real_time = _fly(tmp_path / "x1", zenoh_endpoint, f"{namespace}a", 1.0)
    fast = _fly(tmp_path / "max", zenoh_endpoint, f"{namespace}b", None)
    assert np.ptp(real_time[:, 0]) > 1.0  # the step was flown
    rms = float(np.sqrt(np.mean(np.sum((real_time - fast) ** 2, axis=1))))
    print(f"speed 1 vs max: RMS difference {rms * 100:.2f} cm over 10 s of the step response")
    assert rms < 0.01, f"RMS difference {rms:.4f} m"
