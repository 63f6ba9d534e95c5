"""The batched training dynamics against the PyBullet vehicle, closed loop, randomisation off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.controllers.base import Reference
from onboard.controllers.pid import CascadedPidController
from protocol.airframe import CONTROL_RATE_HZ, CRAZYFLIE_21
from protocol.frames import quat_geodesic_angle_rad
from sim_bridge.physics import VehicleSim
from training.env import BatchedQuadrotor

DURATION_S = 5.0


def _angle_between_deg(q_a: np.ndarray, q_b: np.ndarray) -> float:
    return math.degrees(float(quat_geodesic_angle_rad(q_a, q_b)))


@pytest.mark.parametrize(
    ("start", "reference"),
    [
        (((0.8, -0.6, 1.2), 0.0, (0.2, -0.1, 0.3)), Reference((0.0, 0.0, 1.5), 2.5)),
        (((0.0, 0.0, 1.0), 1.0, (0.0, 0.0, 0.0)), Reference((1.0, 1.0, 1.0), -2.0)),
    ],
)
def test_that_batched_model_tracks_pybullet_under_the_same_closed_loop_controller(
    start: tuple[tuple[float, float, float], float, tuple[float, float, float]],
    reference: Reference,
) -> None:
    # Fixture
    pos, yaw, omega = start
    quat = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    hover = (CRAZYFLIE_21.hover_rpm,) * 4
    sim = VehicleSim(CRAZYFLIE_21)
    sut = BatchedQuadrotor(1, CRAZYFLIE_21)
    ctrl_bullet = CascadedPidController(params=CRAZYFLIE_21)
    ctrl_batched = CascadedPidController(params=CRAZYFLIE_21)
    state_bullet = sim.reset(pos, quat_world_xyzw=quat, vel_world_m_s=(0.3, 0.0, -0.2),
                             omega_body_rad_s=omega, motor_rpm=hover)
    sut.reset(pos_world_m=[pos], quat_world_xyzw=[quat], vel_world_m_s=[(0.3, 0.0, -0.2)],
              omega_body_rad_s=[omega], motor_rpm=[hover])
    worst_pos_m, worst_att_deg = 0.0, 0.0

    # Test
    try:
        for step in range(int(DURATION_S * CONTROL_RATE_HZ)):
            t = step / CONTROL_RATE_HZ
            state_batched = sut.state(0, step)
            state_bullet = sim.step(ctrl_bullet.compute(state_bullet, reference, t))
            sut.step(np.asarray([ctrl_batched.compute(state_batched, reference, t)]))
            worst_pos_m = max(worst_pos_m, float(np.linalg.norm(
                np.asarray(state_bullet.pos_world_m) - sut.pos_world_m[0])))
            worst_att_deg = max(worst_att_deg, _angle_between_deg(
                np.asarray(state_bullet.quat_world_xyzw), sut.quat_world_xyzw[0]))
    finally:
        sim.close()

    # Assert: the flight went somewhere (the reference is ≥ 0.9 m away) and both agree to
    # what they measure (~1e-10 m / ~1e-6°; the bars leave room for float summation order)
    print(f"worst position difference {worst_pos_m:.2e} m, attitude {worst_att_deg:.2e} deg")
    assert np.linalg.norm(sut.pos_world_m[0] - np.asarray(reference.pos_world_m)) < 0.2
    assert worst_pos_m < 1e-6
    assert worst_att_deg < 1e-4
