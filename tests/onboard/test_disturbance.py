"""The horizontal acceleration disturbance observer (:mod:`onboard.disturbance`).

The vehicle here is a point mass integrated in 20 substeps per control tick, its rotors a
first-order lag of the commands (so the observer's one-step model is an approximation of it,
not a copy), pushed by a known external acceleration.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.disturbance import DOB_FILTER_TAU_S, DOB_LIMIT_M_S2, DisturbanceObserver
from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21

P = CRAZYFLIE_21
SUBSTEPS = 20


def _tilted_quat(roll_rad: float, pitch_rad: float) -> tuple[float, float, float, float]:
    """Body FLU → world ENU for roll then pitch (yaw 0), x y z w."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    return (sr * cp, cr * sp, -sr * sp, cr * cp)


def _fly(sut: DisturbanceObserver, external_m_s2: tuple[float, float], seconds: float,
         quat: tuple[float, float, float, float], rpm_cmd: float, *,
         vel_noise_m_s: float = 0.0, seed: int = 0) -> list[tuple[float, float]]:
    """Fly the point mass; the observer's estimate after each tick."""
    rng = np.random.default_rng(seed)
    qx, qy, qz, qw = quat
    body_z = np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx),
                       1 - 2 * (qx * qx + qy * qy)])
    vel = np.zeros(3)
    rotor = rpm_cmd
    out = []
    h = CONTROL_DT_S / SUBSTEPS
    for k in range(round(seconds / CONTROL_DT_S)):
        measured = vel + rng.normal(scale=vel_noise_m_s, size=3) if vel_noise_m_s else vel
        out.append(sut.update(k * CONTROL_DT_S, tuple(measured.tolist()), quat))
        sut.commanded((rpm_cmd,) * 4)
        for _ in range(SUBSTEPS):
            rotor += (rpm_cmd - rotor) * (1.0 - math.exp(-h / P.motor_tau_s))
            acc = body_z * 4 * P.kf_n_per_rpm2 * rotor ** 2 / P.mass_kg
            acc += np.array([external_m_s2[0], external_m_s2[1], -P.gravity_m_s2])
            vel = vel + acc * h
    return out


def test_that_a_steady_push_is_estimated_level_and_tilted() -> None:
    for quat in ((0.0, 0.0, 0.0, 1.0), _tilted_quat(0.15, -0.1)):
        sut = DisturbanceObserver(P)
        estimates = _fly(sut, (0.30, -0.20), 2.0, quat, P.hover_rpm)
        np.testing.assert_allclose(estimates[-1], (0.30, -0.20), atol=2e-3)
        # first-order: 63 % of the way after one filter time constant (the model's one-tick
        # delay aside)
        k = round(DOB_FILTER_TAU_S / CONTROL_DT_S) + 1
        assert 0.55 * 0.30 < estimates[k][0] < 0.72 * 0.30


def test_that_thrust_the_model_explains_is_no_disturbance() -> None:
    # tilted 0.2 rad in pitch and roll, accelerating sideways with no external push at all,
    # the rotors commanded above hover (their lag included)
    sut = DisturbanceObserver(P)
    estimates = _fly(sut, (0.0, 0.0), 1.0, _tilted_quat(0.2, 0.2), 1.05 * P.hover_rpm)
    assert max(abs(c) for e in estimates for c in e) < 5e-3


def test_that_odometry_noise_stays_small_in_the_estimate() -> None:
    sut = DisturbanceObserver(P)
    estimates = np.array(_fly(sut, (0.0, 0.0), 4.0, (0.0, 0.0, 0.0, 1.0), P.hover_rpm,
                              vel_noise_m_s=1e-3))  # the paper's velocity noise
    assert float(np.std(estimates[100:])) < 0.05  # m/s², against the breeze's ~0.3


def test_that_a_gap_a_non_finite_sample_and_reset_do_not_make_a_spike() -> None:
    sut = DisturbanceObserver(P)
    _fly(sut, (0.30, 0.0), 2.0, (0.0, 0.0, 0.0, 1.0), P.hover_rpm)
    before = sut.estimate_m_s2
    # ticks flown by another controller: 0.5 s later, the velocity 1 m/s different
    assert sut.update(2.5, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) == before
    assert sut.update(2.51, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) == before
    sut.commanded((math.nan,) * 4)  # not modelled
    sut.reset()
    assert sut.estimate_m_s2 == (0.0, 0.0)
    assert sut.update(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) == (0.0, 0.0)


def test_that_the_estimate_is_clamped_and_the_filter_checked() -> None:
    sut = DisturbanceObserver(P)
    estimates = _fly(sut, (30.0, -30.0), 2.0, (0.0, 0.0, 0.0, 1.0), P.hover_rpm)  # a crash
    assert estimates[-1] == (DOB_LIMIT_M_S2, -DOB_LIMIT_M_S2)
    with pytest.raises(ValueError, match="filter_tau_s"):
        DisturbanceObserver(P, filter_tau_s=0.0)
