"""The cascaded PID controller flying the real PyBullet vehicle (sim_bridge.physics.VehicleSim).

Take-off from the ground to 1 m along a 0.5 m/s ramp, hold, a 1.5 m step with a 90° yaw
step, hold. The later acceptance (issue 3, MAVSDK scenario) asks for 5 cm and 3°.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.controllers import Reference
from onboard.controllers.pid import CascadedPidController
from protocol.frames import wrap_angle_rad, yaw_rad_from_quat_xyzw

physics = pytest.importorskip("sim_bridge.physics")


@pytest.fixture
def sim():
    vehicle = physics.VehicleSim()
    yield vehicle
    vehicle.close()


def _fly(sut, sim, state, reference_at, seconds):
    pos, yaw = [], []
    for _ in range(round(seconds * 100)):
        rpm = sut.compute(state, reference_at(state.t_sim_s), state.t_sim_s)
        state = sim.step(rpm)
        assert not state.collision
        pos.append(state.pos_world_m)
        yaw.append(float(yaw_rad_from_quat_xyzw(state.quat_world_xyzw)))
    return state, np.array(pos), np.array(yaw)


def test_that_pid_takes_off_steps_and_holds_in_pybullet(sim) -> None:
    state = sim.reset()
    z0 = state.pos_world_m[2]
    sut = CascadedPidController()

    def climb(t: float) -> Reference:
        z = min(1.0, z0 + 0.5 * t)
        return Reference((0.0, 0.0, z), 0.0, (0.0, 0.0, 0.5 if z < 1.0 else 0.0))

    state, pos, _ = _fly(sut, sim, state, climb, 5.0)
    hover_err = np.linalg.norm(pos[-100:] - (0.0, 0.0, 1.0), axis=1)
    assert hover_err.max() < 0.01

    target = (1.5, 0.0, 1.0)
    state, pos, yaw = _fly(sut, sim, state, lambda t: Reference(target, math.pi / 2), 6.0)
    err = np.linalg.norm(pos - target, axis=1)
    yaw_err = np.abs(wrap_angle_rad(yaw - math.pi / 2))
    assert pos[:, 0].max() < 1.5 + 0.10
    assert np.abs(pos[:, 2] - 1.0).max() < 0.10
    assert err[-300:].max() < 0.05  # holds within 5 cm from t = 3 s after the step
    assert yaw_err[-300:].max() < math.radians(3.0)
    assert err[-100:].max() < 0.01
