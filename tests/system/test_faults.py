"""The fault matrix in flight: a process of the stack killed (-9) mid-leg of a forest mission.

`canopy up` (the Supervisor, in this process, restarting children) with the RL controller,
the 50-trunk forest of test_mission.py and the flight recorder; each test kills one process
once the vehicle follows its first leg above 0.8 m and checks what ARCHITECTURE.md's
"Failure behaviour" promises: no collision, no uncontrolled fall in the truth the simulator
published, and the mission either completes or ends aborted with the vehicle on the ground.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from canopy.mission_cli import MissionClientError, request
from canopy.recorder import read_flight_log
from canopy.supervisor import StackConfig, Supervisor
from protocol.keys import Keys

pytestmark = pytest.mark.system

FREE_FALL_M_S = 1.0
"""A descent faster than this, m/s, counts as an uncontrolled fall (landing is ≤ 0.3 m/s)."""


KILL_CLOCK: list[tuple[float, float]] = []
"""(wall s, sim s) pairs seen while waiting to kill, the last one at the kill."""


def _kill_mid_leg(mission: Path, config: StackConfig, endpoint: str, namespace: str,
                  victim: str, *, ready: Callable[[], bool] = lambda: True
                  ) -> tuple[dict, Supervisor]:
    """Fly ``mission``, kill ``victim`` (-9) once the vehicle follows its first leg above 0.8 m
    after 15 s of sim and ``ready()`` holds, and wait for the mission's end; return its last
    status and the supervisor."""
    keys = Keys(namespace=namespace)
    KILL_CLOCK.clear()
    supervisor = Supervisor(config)
    with supervisor:
        assert supervisor.wait_until_alive(30.0)
        assert request(endpoint, keys, "submit", path=str(mission))["ok"]
        deadline = time.monotonic() + 120
        while True:
            status = request(endpoint, keys, "status")["status"]
            state = supervisor.latest_state()
            if state is not None:
                KILL_CLOCK.append((time.monotonic(), state.t_sim_s))
            if status["phase"] == "following" and state is not None and \
                    state.pos_world_m[2] > 0.8 and status["t_sim_s"] > 15.0 and ready():
                break
            assert time.monotonic() < deadline, "never reached the first leg"
            time.sleep(0.05)
        process = supervisor.children[victim].process
        assert process is not None
        os.kill(process.pid, signal.SIGKILL)
        deadline = time.monotonic() + 240
        while True:  # the supervisor's own loop restarts the child; the test plays it here
            supervisor.poll()
            try:
                status = request(endpoint, keys, "status", timeout_s=1.0)["status"]
            except MissionClientError:  # the ground station itself is being restarted
                status = {"phase": "unknown"}
            if status["phase"] in ("completed", "aborted", "failed"):
                break
            assert time.monotonic() < deadline, f"the mission never ended: {status}"
            time.sleep(0.1)
        time.sleep(1.0)  # the recorder's last chunk
        assert supervisor.children[victim].restarts >= 1
    return status, supervisor


def _truth(tmp_path: Path) -> dict[str, np.ndarray]:
    log = read_flight_log(tmp_path / "flight")
    truth = log["truth"]
    return {name: np.asarray(truth[name].to_pylist(), dtype=float)
            for name in ("t_sim_s", "step_id", "z_m", "vz_m_s", "collision_count", "x_m", "y_m")}


def test_that_a_killed_onboard_comes_back_holding_in_the_air_and_the_mission_goes_on(
        tmp_path: Path, forest_mission: Path, mission_stack: Callable[..., StackConfig],
        zenoh_endpoint: str, namespace: str) -> None:
    status, _ = _kill_mid_leg(forest_mission, mission_stack(controller="rl",
                                                            backoff_initial_s=0.2),
                              zenoh_endpoint, namespace, "onboard")
    truth = _truth(tmp_path)
    assert truth["collision_count"].max() == 0
    assert truth["vz_m_s"].min() > -FREE_FALL_M_S, "an uncontrolled fall"
    assert status["phase"] in ("completed", "aborted"), status
    if status["phase"] == "completed":
        assert status["targets_inspected"] == status["targets_total"]
    assert truth["z_m"][-1] < 0.05  # on the ground at the end either way


def test_that_a_killed_simulator_puts_the_vehicle_back_on_the_ground_and_aborts(
        tmp_path: Path, forest_mission: Path, mission_stack: Callable[..., StackConfig],
        zenoh_endpoint: str, namespace: str) -> None:
    status, _ = _kill_mid_leg(forest_mission, mission_stack(controller="rl",
                                                            backoff_initial_s=0.2),
                              zenoh_endpoint, namespace, "sim_bridge")
    assert status["phase"] == "aborted", status
    assert "simulator restarted" in (status["failure"] or ""), status
    truth = _truth(tmp_path)
    assert np.hypot(truth["x_m"][-1] - 1.0, truth["y_m"][-1] - 1.0) < 0.05  # at the spawn
    restart = int(np.flatnonzero(np.diff(truth["step_id"]) < 0)[0]) + 1
    before, after = slice(0, restart), slice(restart, None)
    assert truth["collision_count"][before].max() == 0
    assert truth["collision_count"][after].max() == 0
    assert truth["vz_m_s"][before].min() > -FREE_FALL_M_S
    assert truth["z_m"][after].max() < 0.05, "the restarted simulator's vehicle flew"



def test_that_a_killed_ground_station_lands_the_vehicle_and_reports_the_lost_mission(
        tmp_path: Path, forest_mission: Path, mission_stack: Callable[..., StackConfig],
        zenoh_endpoint: str, namespace: str) -> None:
    status, _ = _kill_mid_leg(forest_mission, mission_stack(controller="rl",
                                                            backoff_initial_s=0.2),
                              zenoh_endpoint, namespace, "ground_station")
    assert status["phase"] == "aborted", status
    assert "mission was lost" in (status["failure"] or ""), status
    truth = _truth(tmp_path)
    assert truth["collision_count"].max() == 0
    assert truth["vz_m_s"].min() > -FREE_FALL_M_S, "an uncontrolled fall"


def test_that_a_killed_recorder_restarts_a_new_segment_and_marks_the_gap(
        tmp_path: Path, forest_mission: Path, mission_stack: Callable[..., StackConfig],
        zenoh_endpoint: str, namespace: str) -> None:
    # Killed in its steady state, after its third chunk: the promise is about a recorder that
    # keeps up. Killed ~3 s after its start (the kill at 15 s of sim comes that early at
    # `--speed max`), one fresh-clone run of 2026-12-25 had lost 2.0 s of wall time (17 s of
    # sim), four reruns 1.3-1.6 s: a recorder that has just started is still catching up
    # with the streams.
    flight = tmp_path / "flight"
    status, _ = _kill_mid_leg(forest_mission, mission_stack(controller="rl",
                                                            backoff_initial_s=0.2),
                              zenoh_endpoint, namespace, "canopy.recorder",
                              ready=lambda: len(list(flight.glob("states-*.parquet"))) >= 3)
    assert status["phase"] == "completed", status  # the flight does not depend on its log
    log = read_flight_log(tmp_path / "flight")
    gaps = [e for e in log["events"].to_pylist() if e["kind"] == "recorder"]
    assert len(gaps) == 1 and gaps[0]["text"].startswith("recorder restarted"), gaps
    steps = np.sort(np.asarray(log["truth"]["step_id"].to_pylist()))
    jumps = np.diff(steps)
    assert np.all(jumps >= 1), "a tick logged twice: a chunk was overwritten or repeated"
    gap_from_s = float(gaps[0]["text"].split("between t_sim ")[1].split(" and")[0])
    wall_kill, sim_kill = KILL_CLOCK[-1]
    # What was logged before the kill is intact up to its last chunk period (1 s of wall
    # time) and a little slack: the sim time the stack had 2 s of wall before the kill.
    sim_2s_before = min((sim for wall, sim in KILL_CLOCK if wall >= wall_kill - 2.0),
                        default=sim_kill)
    print(f"recorder kill at t_sim {sim_kill:.2f} s: logged up to {gap_from_s:.2f} s, "
          f"{(jumps.max() - 1) * 0.01:.2f} s of sim time not logged across the restart")
    assert gap_from_s >= sim_2s_before, (gap_from_s, sim_2s_before, sim_kill)
    assert truth_ok(_truth(tmp_path))


def truth_ok(truth: dict[str, np.ndarray]) -> bool:
    """No collision and no uncontrolled fall in the logged truth."""
    return bool(truth["collision_count"].max() == 0 and truth["vz_m_s"].min() > -FREE_FALL_M_S)
