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
from protocol.airframe import CRAZYFLIE_21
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


def _circle(t: float, *, feed_forward: bool) -> Reference:
    """A 0.5 m-radius horizontal circle at 0.4 m/s around (0, 0, 1), from (0.5, 0, 1)."""
    r, w = 0.5, 0.4 / 0.5
    c, s = math.cos(w * t), math.sin(w * t)
    pos = (r * c, r * s, 1.0)
    if not feed_forward:
        return Reference(pos, 0.0)
    return Reference(pos, 0.0, (-r * w * s, r * w * c, 0.0), (-r * w * w * c, -r * w * w * s, 0.0))


def _circle_rms_error_m(sim, *, feed_forward: bool) -> float:
    hover = CRAZYFLIE_21.hover_rpm
    state = sim.reset((0.5, 0.0, 1.0), motor_rpm=(hover, hover, hover, hover))
    sut = CascadedPidController()
    hold = Reference((0.5, 0.0, 1.0), 0.0)
    state, _, _ = _fly(sut, sim, state, lambda t: hold, 2.0)
    t0 = state.t_sim_s
    ref = []

    def circle(t: float) -> Reference:
        r = _circle(t - t0, feed_forward=feed_forward)
        ref.append(r.pos_world_m)
        return r

    _, pos, _ = _fly(sut, sim, state, circle, 2 * math.pi / 0.8 * 1.5)
    # pos[k] is the state after flying ref[k]: compare the next state with the reference
    err = np.linalg.norm(pos[:-1] - np.array(ref[1:]), axis=1)
    return float(np.sqrt(np.mean(err[100:] ** 2)))  # after the first second


def test_that_velocity_and_acceleration_feed_forward_cut_the_tracking_lag(sim) -> None:
    without = _circle_rms_error_m(sim, feed_forward=False)
    with_ff = _circle_rms_error_m(sim, feed_forward=True)
    print(f"circle r=0.5 m at 0.4 m/s: RMS error without FF {without * 100:.2f} cm, "
          f"with velocity+acceleration FF {with_ff * 100:.2f} cm")
    assert with_ff * 3.0 < without


def test_that_the_yaw_rate_feed_forward_cuts_the_yaw_lag(sim) -> None:
    rate = 0.5  # rad/s

    def lag_rad(feed_forward: bool) -> float:
        hover = CRAZYFLIE_21.hover_rpm
        state = sim.reset((0.0, 0.0, 1.0), motor_rpm=(hover, hover, hover, hover))
        sut = CascadedPidController()
        ff = rate if feed_forward else None
        _, _, yaw = _fly(sut, sim, state,
                         lambda t: Reference((0.0, 0.0, 1.0), rate * t, yaw_rate_enu_rad_s=ff), 4.0)
        t = np.arange(1, len(yaw) + 1) * 0.01
        return float(np.abs(wrap_angle_rad(yaw - rate * t))[200:].mean())

    without, with_ff = lag_rad(False), lag_rad(True)
    print(f"yaw ramp 0.5 rad/s: mean lag without FF {math.degrees(without):.2f}°, "
          f"with yaw-rate FF {math.degrees(with_ff):.2f}°")
    assert with_ff * 3.0 < without
