"""Tests of onboard.observation (the paper's 17-vector) and onboard.action (action → rpm)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard import observation as obs_mod
from onboard.action import action_to_rpm, action_to_rpm_scalar, rpm_to_action
from onboard.observation import (
    ANG_VEL,
    LAST_ACT,
    LIN_VEL,
    OBS_DIM,
    OBS_SLICES,
    PAPER_NOISE,
    POS_ERR,
    QUAT_ERR,
    ObservationNoise,
    observation_from_state,
    target_quat_from_yaw,
)
from protocol.airframe import CRAZYFLIE_21
from protocol.messages import VehicleState

IDENTITY = (0.0, 0.0, 0.0, 1.0)
_ARG_NAMES = (
    "pos_world_m",
    "vel_world_m_s",
    "quat_world_xyzw",
    "omega_body_rad_s",
    "target_pos_world_m",
    "target_quat_world_xyzw",
    "last_action",
)


def build_observation(*args: object, **kwargs: object) -> np.ndarray:
    """The builder with the seven arrays given positionally, in signature order."""
    return obs_mod.build_observation(**dict(zip(_ARG_NAMES, args, strict=True)), **kwargs)


def _yaw_quat(yaw_rad: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2))


def test_that_the_slices_tile_the_observation_in_the_papers_order() -> None:
    covered = []
    for s in OBS_SLICES.values():
        covered.extend(range(OBS_DIM)[s])
    assert covered == list(range(OBS_DIM))
    assert list(OBS_SLICES) == ["pos_err", "quat_err", "lin_vel", "ang_vel", "last_act"]
    assert (POS_ERR.stop - POS_ERR.start, QUAT_ERR.stop - QUAT_ERR.start) == (3, 4)


def test_that_a_level_vehicle_at_the_target_observes_zeros_and_identity() -> None:
    sut = build_observation(
        (1, 2, 3), (0, 0, 0), IDENTITY, (0, 0, 0), (1, 2, 3), IDENTITY, (0,) * 4
    )
    assert sut.shape == (OBS_DIM,)
    np.testing.assert_allclose(sut[POS_ERR], 0.0)
    np.testing.assert_allclose(sut[QUAT_ERR], IDENTITY)
    np.testing.assert_allclose(sut[LIN_VEL], 0.0)


def test_that_position_error_and_velocity_are_rotated_into_the_body_frame() -> None:
    # Vehicle yawed +90° (nose north), 1 m east of the target, flying north at 2 m/s.
    # Body x = north, body y = west: p − p* = +east = −body y; v = +north = +body x.
    sut = build_observation(
        (1.0, 0.0, 1.0),
        (0.0, 2.0, 0.0),
        _yaw_quat(math.pi / 2),
        (0.1, 0.2, 0.3),
        (0.0, 0.0, 1.0),
        _yaw_quat(math.pi / 2),
        (0.5, -0.5, 0.25, 0.0),
    )
    np.testing.assert_allclose(sut[POS_ERR], (0.0, -1.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(sut[LIN_VEL], (2.0, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(sut[ANG_VEL], (0.1, 0.2, 0.3))  # already body frame
    np.testing.assert_allclose(sut[LAST_ACT], (0.5, -0.5, 0.25, 0.0))
    np.testing.assert_allclose(sut[QUAT_ERR], IDENTITY, atol=1e-12)


def test_that_a_pitched_vehicle_sees_world_z_error_along_body_axes() -> None:
    # Pitched +90° about body y: body x points world down (−z). 1 m above the target
    # → error (0, 0, +1) world = −1 along body x.
    q = (0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4))
    sut = build_observation((0, 0, 2), (0, 0, 0), q, (0, 0, 0), (0, 0, 1), IDENTITY, (0,) * 4)
    np.testing.assert_allclose(sut[POS_ERR], (-1.0, 0.0, 0.0), atol=1e-12)


def test_that_the_error_quaternion_is_the_yaw_difference() -> None:
    # q = yaw 30°, q* = yaw 90° → q*⁻¹ ⊗ q = yaw −60°.
    sut = build_observation(
        (0,) * 3,
        (0,) * 3,
        _yaw_quat(math.radians(30)),
        (0,) * 3,
        (0,) * 3,
        _yaw_quat(math.radians(90)),
        (0,) * 4,
    )
    np.testing.assert_allclose(sut[QUAT_ERR], _yaw_quat(math.radians(-60)), atol=1e-12)


def test_that_the_error_quaternion_sign_is_chosen_with_w_non_negative() -> None:
    # q = yaw 170°, q* = yaw −170°: q*⁻¹ ⊗ q is a +340° yaw, whose raw quaternion has
    # w = cos(170°) < 0; the builder returns the shorter representative, a −20° yaw.
    q = _yaw_quat(math.radians(170))
    neg_q = tuple(-c for c in q)
    target = _yaw_quat(math.radians(-170))
    sut_a = build_observation((0,) * 3, (0,) * 3, q, (0,) * 3, (0,) * 3, target, (0,) * 4)
    sut_b = build_observation((0,) * 3, (0,) * 3, neg_q, (0,) * 3, (0,) * 3, target, (0,) * 4)
    assert sut_a[QUAT_ERR][3] >= 0.0
    np.testing.assert_allclose(sut_a[QUAT_ERR], _yaw_quat(math.radians(-20)), atol=1e-12)
    np.testing.assert_allclose(sut_b[QUAT_ERR], sut_a[QUAT_ERR], atol=1e-12)


def test_that_a_batch_gives_the_same_rows_as_single_calls() -> None:
    rng = np.random.default_rng(3)
    n = 8
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q_t = target_quat_from_yaw(rng.uniform(-math.pi, math.pi, n))
    args = (
        rng.normal(size=(n, 3)),
        rng.normal(size=(n, 3)),
        q,
        rng.normal(size=(n, 3)),
        rng.normal(size=(n, 3)),
        q_t,
        rng.uniform(-1, 1, (n, 4)),
    )
    sut = build_observation(*args)
    assert sut.shape == (n, OBS_DIM)
    for i in range(n):
        np.testing.assert_allclose(sut[i], build_observation(*(a[i] for a in args)), atol=1e-12)


def test_that_a_single_target_broadcasts_over_a_batch() -> None:
    pos = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    sut = build_observation(
        pos,
        np.zeros((2, 3)),
        np.tile(IDENTITY, (2, 1)),
        np.zeros((2, 3)),
        np.array([[0.0, 0.0, 1.0]]),
        np.array([IDENTITY]),
        np.zeros((2, 4)),
    )
    np.testing.assert_allclose(sut[:, POS_ERR], [[1, 0, 0], [0, 1, 0]], atol=1e-12)


def test_that_mismatched_batch_sizes_are_rejected() -> None:
    with pytest.raises(ValueError, match="batch size"):
        build_observation(
            np.zeros((2, 3)), np.zeros((3, 3)), IDENTITY, (0,) * 3, (0,) * 3, IDENTITY, (0,) * 4
        )
    with pytest.raises(ValueError, match="shape"):
        build_observation((0, 0), (0,) * 3, IDENTITY, (0,) * 3, (0,) * 3, IDENTITY, (0,) * 4)


def test_that_noise_has_the_papers_sigma_and_spares_the_last_action() -> None:
    n = 20000
    rng = np.random.default_rng(11)
    clean = build_observation(
        np.zeros((n, 3)),
        np.zeros((n, 3)),
        np.tile(IDENTITY, (n, 1)),
        np.zeros((n, 3)),
        np.zeros((n, 3)),
        np.tile(IDENTITY, (n, 1)),
        np.full((n, 4), 0.3),
    )
    noisy = build_observation(
        np.zeros((n, 3)),
        np.zeros((n, 3)),
        np.tile(IDENTITY, (n, 1)),
        np.zeros((n, 3)),
        np.zeros((n, 3)),
        np.tile(IDENTITY, (n, 1)),
        np.full((n, 4), 0.3),
        noise=PAPER_NOISE,
        rng=rng,
    )
    std = (noisy - clean).std(axis=0)
    np.testing.assert_allclose(std[POS_ERR], 1e-3, rtol=0.05)
    np.testing.assert_allclose(std[QUAT_ERR], 2e-3, rtol=0.05)
    np.testing.assert_allclose(std[LIN_VEL], 1e-3, rtol=0.05)
    np.testing.assert_allclose(std[ANG_VEL], 2e-3, rtol=0.05)
    np.testing.assert_array_equal(noisy[:, LAST_ACT], 0.3)


def test_that_noise_is_reproducible_with_the_same_seed_and_needs_a_generator() -> None:
    args = ((0,) * 3, (0,) * 3, IDENTITY, (0,) * 3, (0,) * 3, IDENTITY, (0,) * 4)
    a = build_observation(*args, noise=PAPER_NOISE, rng=np.random.default_rng(5))
    b = build_observation(*args, noise=PAPER_NOISE, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="Generator"):
        build_observation(*args, noise=PAPER_NOISE)
    with pytest.raises(ValueError, match="quat_err"):
        ObservationNoise(quat_err=-1.0)


def test_that_observation_from_state_uses_the_state_fields() -> None:
    state = VehicleState(
        step_id=3,
        t_sim_s=0.03,
        pos_world_m=(1.0, 0.0, 1.0),
        vel_world_m_s=(0.0, 2.0, 0.0),
        quat_world_xyzw=_yaw_quat(math.pi / 2),
        omega_body_rad_s=(0.1, 0.2, 0.3),
        motor_rpm=(0.0,) * 4,
    )
    sut = observation_from_state(state, (0.0, 0.0, 1.0), math.pi / 2, (0.0,) * 4)
    np.testing.assert_allclose(sut[POS_ERR], (0.0, -1.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(sut[LIN_VEL], (2.0, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(sut[QUAT_ERR], IDENTITY, atol=1e-12)
    assert obs_mod.ACT_DIM == 4


@pytest.mark.parametrize(
    ("action", "factor"),
    [(0.0, 1.0), (1.0, 1.5), (-1.0, 0.5), (0.5, 1.25), (3.0, 1.5), (-7.0, 0.5)],
)
def test_that_action_to_rpm_follows_the_papers_mapping(action: float, factor: float) -> None:
    sut = action_to_rpm(np.full(4, action), CRAZYFLIE_21)
    np.testing.assert_allclose(sut, CRAZYFLIE_21.hover_rpm * factor)


def test_that_action_to_rpm_is_batched_and_inverts() -> None:
    a = np.array([[0.0, 0.5, -0.5, 1.0], [0.1, 0.2, 0.3, 0.4]])
    sut = action_to_rpm(a)
    assert sut.shape == (2, 4)
    assert sut[0, 3] == pytest.approx(CRAZYFLIE_21.max_rpm)  # 1.5 × hover = top speed
    np.testing.assert_allclose(rpm_to_action(sut), a)
    with pytest.raises(ValueError, match="shape"):
        action_to_rpm(np.zeros(3))


def test_that_action_to_rpm_keeps_nan_visible() -> None:
    assert np.isnan(action_to_rpm([np.nan, 0, 0, 0])[0])


# ------------------------------------------------------------------ the track observation
def _random_states(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    quat = rng.standard_normal((n, 4))
    return {
        "pos_world_m": rng.uniform(-2.0, 2.0, (n, 3)),
        "vel_world_m_s": rng.uniform(-1.0, 1.0, (n, 3)),
        "quat_world_xyzw": quat / np.linalg.norm(quat, axis=1, keepdims=True),
        "omega_body_rad_s": rng.uniform(-2.0, 2.0, (n, 3)),
        "target_pos_world_m": rng.uniform(-2.0, 2.0, (n, 3)),
        "target_quat_world_xyzw": target_quat_from_yaw(rng.uniform(-math.pi, math.pi, n)),
        "last_action": rng.uniform(-1.0, 1.0, (n, 4)),
    }


def test_that_the_track_observation_equals_the_paper_one_for_a_still_reference() -> None:
    states = _random_states(np.random.default_rng(0), 64)
    still = {"target_vel_world_m_s": np.zeros((64, 3)), "target_yaw_rate_rad_s": np.zeros(64),
             "target_acc_world_m_s2": np.zeros((64, 3))}

    paper = obs_mod.build_observation(**states)
    track = obs_mod.build_observation(**states, **still)
    paper_noisy = obs_mod.build_observation(**states, noise=PAPER_NOISE,
                                            rng=np.random.default_rng(1))
    track_noisy = obs_mod.build_observation(**states, **still, noise=PAPER_NOISE,
                                            rng=np.random.default_rng(1))

    np.testing.assert_allclose(track, paper, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(track_noisy, paper_noisy, rtol=0.0, atol=1e-12)


def test_that_the_track_slots_are_the_velocity_and_rate_errors_to_the_reference() -> None:
    yaw = 0.7
    quat = target_quat_from_yaw(yaw)
    v_ref, a_ref, yaw_rate = np.array([0.3, -0.2, 0.1]), np.array([0.5, 0.0, -0.4]), 0.6

    sut = obs_mod.build_observation(
        pos_world_m=(1.0, 2.0, 1.5), vel_world_m_s=(0.5, 0.5, 0.0), quat_world_xyzw=quat,
        omega_body_rad_s=(0.1, -0.1, 0.8), target_pos_world_m=(1.0, 2.0, 1.5),
        target_quat_world_xyzw=quat, last_action=np.zeros(4), target_vel_world_m_s=v_ref,
        target_yaw_rate_rad_s=yaw_rate, target_acc_world_m_s2=a_ref)

    err_world = np.array([0.5, 0.5, 0.0]) - v_ref - obs_mod.TRACK_ACC_LEAD_S * a_ref
    c, s = math.cos(yaw), math.sin(yaw)
    err_body = np.array([c * err_world[0] + s * err_world[1],
                         -s * err_world[0] + c * err_world[1], err_world[2]])
    np.testing.assert_allclose(sut[LIN_VEL], err_body, atol=1e-12)
    # level vehicle: the reference rate (0, 0, ψ̇*) is the same in body axes
    np.testing.assert_allclose(sut[ANG_VEL], [0.1, -0.1, 0.8 - yaw_rate], atol=1e-12)


def test_that_the_track_rate_reference_is_world_z_in_body_axes() -> None:
    quat = target_quat_from_yaw(0.0)
    tilted = np.array([math.sin(0.25), 0.0, 0.0, math.cos(0.25)])  # roll 0.5 rad

    sut = obs_mod.build_observation(
        pos_world_m=np.zeros(3), vel_world_m_s=np.zeros(3), quat_world_xyzw=tilted,
        omega_body_rad_s=np.zeros(3), target_pos_world_m=np.zeros(3),
        target_quat_world_xyzw=quat, last_action=np.zeros(4),
        target_vel_world_m_s=np.zeros(3), target_yaw_rate_rad_s=1.0)

    # world z in a body rolled by 0.5 rad: (0, sin 0.5, cos 0.5)
    np.testing.assert_allclose(sut[ANG_VEL], [0.0, -math.sin(0.5), -math.cos(0.5)], atol=1e-12)


def test_that_an_observation_spec_names_only_what_is_built() -> None:
    assert obs_mod.ObservationSpec.from_metadata({}) == obs_mod.PAPER_OBSERVATION
    assert obs_mod.ObservationSpec.from_metadata(
        {"observation": {"kind": "track", "version": 1}}) == obs_mod.TRACK_OBSERVATION
    assert obs_mod.TRACK_OBSERVATION.to_dict() == {"kind": "track", "version": 1}
    with pytest.raises(ValueError, match="'track' v2 is not built"):
        obs_mod.ObservationSpec.from_metadata({"observation": {"kind": "track", "version": 2}})
    with pytest.raises(ValueError, match="'lidar' v1 is not built"):
        obs_mod.ObservationSpec("lidar", 1)
    with pytest.raises(ValueError, match="must be"):
        obs_mod.ObservationSpec.from_metadata({"observation": "track"})


# ------------------------------------------------------------------ the scalar (flight) twins
def _scalar_args(states: dict[str, np.ndarray], yaw: np.ndarray, i: int) -> dict[str, object]:
    keys = ("pos_world_m", "vel_world_m_s", "quat_world_xyzw", "omega_body_rad_s",
            "target_pos_world_m", "last_action")
    return {**{k: tuple(states[k][i].tolist()) for k in keys},
            "target_yaw_enu_rad": float(yaw[i])}


@pytest.mark.parametrize("kind", ["paper", "track"])
@pytest.mark.parametrize("noisy", [False, True])
def test_that_the_scalar_builder_equals_the_batched_one_for_random_states(
    kind: str, noisy: bool
) -> None:
    rng = np.random.default_rng(11)
    n = 200
    states = _random_states(rng, n)
    yaw = rng.uniform(-4.0, 4.0, n)  # past ±π too: the builder must not care
    states["target_quat_world_xyzw"] = target_quat_from_yaw(yaw)
    track = {"target_vel_world_m_s": rng.uniform(-1.0, 1.0, (n, 3)),
             "target_yaw_rate_rad_s": rng.uniform(-2.0, 2.0, n),
             "target_acc_world_m_s2": rng.uniform(-2.0, 2.0, (n, 3))}
    noise = PAPER_NOISE if noisy else None
    rng_batched, rng_scalar = np.random.default_rng(3), np.random.default_rng(3)

    for i in range(n):
        feed_forward = {k: v[i] for k, v in track.items()} if kind == "track" else {}
        expected = obs_mod.build_observation(
            **{k: v[i] for k, v in states.items()}, **feed_forward, noise=noise, rng=rng_batched)
        sut = obs_mod.build_observation_scalar(
            **_scalar_args(states, yaw, i),  # type: ignore[arg-type]
            **{k: (float(v) if np.ndim(v) == 0 else tuple(v.tolist()))
               for k, v in feed_forward.items()},  # type: ignore[arg-type]
            noise=noise, rng=rng_scalar)

        assert isinstance(sut, list) and len(sut) == OBS_DIM
        assert all(type(x) is float for x in sut)
        np.testing.assert_allclose(sut, expected, rtol=0.0, atol=1e-12)


def test_that_the_scalar_builder_takes_the_acceleration_lead_alone_and_checks_its_inputs() -> None:
    states = _random_states(np.random.default_rng(4), 1)
    yaw = np.array([0.4])
    states["target_quat_world_xyzw"] = target_quat_from_yaw(yaw)
    acc = (0.5, -1.0, 2.0)

    sut = obs_mod.build_observation_scalar(**_scalar_args(states, yaw, 0),  # type: ignore[arg-type]
                                           target_acc_world_m_s2=acc)

    expected = obs_mod.build_observation(**{k: v[0] for k, v in states.items()},
                                         target_acc_world_m_s2=acc)
    np.testing.assert_allclose(sut, expected, rtol=0.0, atol=1e-12)
    with pytest.raises(ValueError, match="Generator"):
        obs_mod.build_observation_scalar(**_scalar_args(states, yaw, 0),  # type: ignore[arg-type]
                                         noise=PAPER_NOISE)
    args = _scalar_args(states, yaw, 0) | {"last_action": (0.0,) * 3}
    with pytest.raises(ValueError, match="last_action"):
        obs_mod.build_observation_scalar(**args)  # type: ignore[arg-type]


def test_that_the_scalar_action_mapping_equals_the_array_one_nan_included() -> None:
    actions = np.random.default_rng(2).uniform(-3.0, 3.0, (100, 4))
    actions[7, 2] = np.nan

    for a in actions:
        sut = action_to_rpm_scalar(tuple(a.tolist()), CRAZYFLIE_21)

        np.testing.assert_array_equal(sut, action_to_rpm(a, CRAZYFLIE_21))
    assert math.isnan(action_to_rpm_scalar((0.0, 0.0, np.nan, 0.0))[2])
