"""Tests of the cascaded PID controller against a small pure rigid-body model.

The model (below, test-only) is a rigid body with the Crazyflie's mass and inertia, the
mixer of :mod:`protocol.airframe` and the first-order rotor lag (exact discretisation),
integrated at 500 Hz with 5 substeps per 100 Hz control tick — the same structure as the
PyBullet vehicle, without PyBullet. The ground is a plane at z = rest height.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from onboard.controllers import Controller, Reference
from onboard.controllers.pid import CascadedPidController, PidGains, param_name
from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21, VehicleParams
from protocol.frames import (
    quat_multiply_xyzw,
    rotation_matrix_from_quat_xyzw,
    yaw_rad_from_quat_xyzw,
)
from protocol.messages import VehicleState
from sim_bridge.params import PHYSICS_SUBSTEPS

REST_Z_M = CRAZYFLIE_21.collision_height_m / 2


class RigidBodyQuad:
    """Rigid-body quadrotor + first-order rotor lag, 500 Hz, 5 substeps per control tick."""

    def __init__(self, params: VehicleParams = CRAZYFLIE_21) -> None:
        self.params = params
        self.dt = CONTROL_DT_S / PHYSICS_SUBSTEPS
        self.alpha = 1.0 - math.exp(-self.dt / params.motor_tau_s)
        self.J = np.array(params.inertia_kg_m2)
        self.reset()

    def reset(self, pos=(0.0, 0.0, REST_Z_M), yaw_rad=0.0, rpm=(0.0,) * 4, quat=None):
        self.p = np.array(pos, dtype=float)
        self.v = np.zeros(3)
        self.q = (
            np.array(quat, dtype=float)
            if quat is not None
            else np.array([0, 0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2)])
        )
        self.w = np.zeros(3)
        self.rpm = np.array(rpm, dtype=float)
        self.step_id = 0
        return self.state()

    def state(self) -> VehicleState:
        return VehicleState(
            step_id=self.step_id,
            t_sim_s=self.step_id * CONTROL_DT_S,
            pos_world_m=tuple(self.p),
            vel_world_m_s=tuple(self.v),
            quat_world_xyzw=tuple(self.q),
            omega_body_rad_s=tuple(self.w),
            motor_rpm=tuple(self.rpm),
            in_contact=bool(self.p[2] <= REST_Z_M + 1e-9),
        )

    def step(self, cmd) -> VehicleState:
        cmd = np.clip(np.asarray(cmd, dtype=float), 0.0, self.params.max_rpm)
        mixer = self.params.mixer
        g = self.params.gravity_m_s2
        for _ in range(PHYSICS_SUBSTEPS):
            self.rpm += (cmd - self.rpm) * self.alpha
            thrust, tx, ty, tz = mixer @ (self.rpm**2)
            R = rotation_matrix_from_quat_xyzw(self.q)
            acc = R[:, 2] * thrust / self.params.mass_kg - np.array([0.0, 0.0, g])
            tau = np.array([tx, ty, tz])
            wdot = (tau - np.cross(self.w, self.J * self.w)) / self.J
            self.v += acc * self.dt
            self.p += self.v * self.dt
            self.w += wdot * self.dt
            angle = np.linalg.norm(self.w) * self.dt
            if angle > 0:
                axis = self.w / np.linalg.norm(self.w)
                dq = np.concatenate([axis * math.sin(angle / 2), [math.cos(angle / 2)]])
                self.q = quat_multiply_xyzw(self.q, dq)
                self.q /= np.linalg.norm(self.q)
            if self.p[2] < REST_Z_M:  # ground: stop, keep level-ish
                self.p[2] = REST_Z_M
                self.v[:] = 0.0
                self.w[:] = 0.0
        self.step_id += 1
        return self.state()


def fly(sut: Controller, plant: RigidBodyQuad, reference_at, seconds: float, state=None):
    """Close the loop for ``seconds``; returns (times, positions, yaws, states)."""
    state = state if state is not None else plant.state()
    log_t, log_p, log_yaw, log_rpm = [], [], [], []
    for _ in range(round(seconds / CONTROL_DT_S)):
        t = state.t_sim_s
        rpm = sut.compute(state, reference_at(t), t)
        log_rpm.append(rpm)
        state = plant.step(rpm)
        log_t.append(state.t_sim_s)
        log_p.append(state.pos_world_m)
        log_yaw.append(float(yaw_rad_from_quat_xyzw(state.quat_world_xyzw)))
    return np.array(log_t), np.array(log_p), np.array(log_yaw), state, np.array(log_rpm)


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def test_that_the_pid_controller_implements_the_controller_interface() -> None:
    sut = CascadedPidController()
    assert isinstance(sut, Controller)
    assert sut.name == "pid"


def test_that_hover_at_the_reference_commands_hover_rpm() -> None:
    sut = CascadedPidController()
    hover = CRAZYFLIE_21.hover_rpm
    state = VehicleState(
        step_id=0,
        t_sim_s=0.0,
        pos_world_m=(0.0, 0.0, 1.0),
        vel_world_m_s=(0.0, 0.0, 0.0),
        quat_world_xyzw=(0.0, 0.0, 0.0, 1.0),
        omega_body_rad_s=(0.0, 0.0, 0.0),
        motor_rpm=(hover,) * 4,
    )
    rpm = sut.compute(state, Reference((0.0, 0.0, 1.0), 0.0), 0.0)
    np.testing.assert_allclose(rpm, hover, rtol=1e-9)


@pytest.mark.parametrize(
    ("offset", "expect"),
    [
        # Reference 10 cm north (+y): tilt towards +y = negative roll → raise the right pair (0, 1).
        ((0.0, 0.1, 0.0), "right_up"),
        # Reference 10 cm east (+x): pitch nose down (+pitch) → raise the rear pair (1, 2).
        ((0.1, 0.0, 0.0), "rear_up"),
        ((0.0, 0.0, 0.1), "all_up"),
    ],
)
def test_that_the_first_reaction_to_an_offset_has_the_right_sign(offset, expect) -> None:
    sut = CascadedPidController()
    hover = CRAZYFLIE_21.hover_rpm
    state = VehicleState(
        step_id=0,
        t_sim_s=0.0,
        pos_world_m=(0.0, 0.0, 1.0),
        vel_world_m_s=(0.0, 0.0, 0.0),
        quat_world_xyzw=(0.0, 0.0, 0.0, 1.0),
        omega_body_rad_s=(0.0, 0.0, 0.0),
        motor_rpm=(hover,) * 4,
    )
    r0, r1, r2, r3 = sut.compute(state, Reference(tuple(np.add((0, 0, 1), offset)), 0.0), 0.0)
    if expect == "right_up":
        assert r0 + r1 > r2 + r3
    elif expect == "rear_up":
        assert r1 + r2 > r0 + r3
    else:
        assert min(r0, r1, r2, r3) > hover


def test_that_a_yaw_reference_yaws_the_right_way() -> None:
    plant = RigidBodyQuad()
    hover = CRAZYFLIE_21.hover_rpm
    state = plant.reset(pos=(0, 0, 1), rpm=(hover,) * 4)
    _, _, yaws, _, _ = fly(
        CascadedPidController(), plant, lambda t: Reference((0, 0, 1), 0.5), 0.3, state
    )
    assert yaws[-1] > 0.05  # counter-clockwise, towards +0.5 rad


def test_that_the_controller_hovers_within_a_centimetre() -> None:
    plant = RigidBodyQuad()
    state = plant.reset(pos=(0.3, -0.2, 0.8), yaw_rad=0.4, rpm=(CRAZYFLIE_21.hover_rpm,) * 4)
    sut = CascadedPidController()
    _, pos, yaws, _, _ = fly(sut, plant, lambda t: Reference((0.0, 0.0, 1.0), 0.0), 8.0, state)
    err = np.linalg.norm(pos[-300:] - (0.0, 0.0, 1.0), axis=1)  # the last 3 s
    assert err.max() < 0.01
    assert np.abs(_wrap(yaws[-300:])).max() < math.radians(1.0)


def test_that_take_off_step_and_yaw_are_tracked() -> None:
    plant = RigidBodyQuad()
    state = plant.reset()
    sut = CascadedPidController()

    def climb(t: float) -> Reference:  # 0.5 m/s take-off ramp to 1 m
        z = min(1.0, REST_Z_M + 0.5 * t)
        return Reference((0.0, 0.0, z), 0.0, (0.0, 0.0, 0.5 if z < 1.0 else 0.0))

    _, pos, _, state, _ = fly(sut, plant, climb, 4.0, state)
    assert abs(pos[-1, 2] - 1.0) < 0.02
    target = (1.5, 0.0, 1.0)
    step = Reference(target, math.pi / 2)
    times, pos, yaws, state, rpm = fly(sut, plant, lambda t: step, 6.0, state)
    err = np.linalg.norm(pos - target, axis=1)
    assert pos[:, 0].max() < 1.5 + 0.10  # overshoot < 10 cm
    assert np.abs(pos[:, 2] - 1.0).max() < 0.10  # altitude held within 10 cm during the step
    settled = times - times[0] > 4.0
    assert err[settled].max() < 0.05
    assert np.abs(_wrap(yaws[settled] - math.pi / 2)).max() < math.radians(3.0)
    assert np.isfinite(rpm).all() and rpm.min() >= 0.0 and rpm.max() <= CRAZYFLIE_21.max_rpm


def test_that_it_recovers_from_a_tilted_spinning_start() -> None:
    plant = RigidBodyQuad()
    q = (math.sin(0.25), 0.0, 0.0, math.cos(0.25))  # 30° roll
    plant.reset(pos=(0, 0, 1.5), quat=q, rpm=(CRAZYFLIE_21.hover_rpm,) * 4)
    plant.w[:] = (3.0, -2.0, 1.0)
    _, pos, _, _, _ = fly(
        CascadedPidController(),
        plant,
        lambda t: Reference((0.0, 0.0, 1.5), 0.0),
        5.0,
        plant.state(),
    )
    assert np.linalg.norm(pos[-1] - (0, 0, 1.5)) < 0.02
    assert pos[:, 2].min() > 1.0


def test_that_integrators_reset_and_the_output_is_reproducible() -> None:
    plant = RigidBodyQuad()
    sut = CascadedPidController()
    ref = lambda t: Reference((0.5, 0.5, 1.0), 1.0)  # noqa: E731
    a = fly(sut, plant, ref, 1.0, plant.reset(pos=(0, 0, 1), rpm=(15000,) * 4))[4]
    sut.reset()
    b = fly(sut, plant, ref, 1.0, plant.reset(pos=(0, 0, 1), rpm=(15000,) * 4))[4]
    np.testing.assert_array_equal(a, b)


def test_that_gains_round_trip_through_mavlink_parameters() -> None:
    gains = PidGains()
    params = gains.to_params()
    assert all(len(k) <= 16 and k.startswith("CP_") for k in params)
    assert len(set(params)) == len(params)
    assert params[param_name("pos_kp_xy")] == gains.pos_kp_xy
    changed = gains.with_params({param_name("att_kp_yaw"): 2.5})
    assert changed.att_kp_yaw == 2.5 and changed.pos_kp_xy == gains.pos_kp_xy
    with pytest.raises(ValueError, match="rate_kp_rp"):
        gains.with_params({param_name("rate_kp_rp"): -1.0})
    with pytest.raises(KeyError):
        gains.with_params({"CP_NOPE": 1.0})


def test_that_the_controller_step_is_fast() -> None:
    sut = CascadedPidController()
    state = RigidBodyQuad().reset(pos=(0.1, 0.2, 0.9), rpm=(16000,) * 4)
    ref = Reference((0.0, 0.0, 1.0), 0.3)
    n = 2000
    start = time.perf_counter()
    for k in range(n):
        sut.compute(state, ref, k * CONTROL_DT_S)
    per_step_us = (time.perf_counter() - start) / n * 1e6
    assert per_step_us < 200.0  # measured ~15–25 µs; generous for a shared 2-core machine
