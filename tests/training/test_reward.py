"""The paper's reward terms against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.frames import quat_geodesic_angle_rad
from training.reward import REWARD_WEIGHTS, reward, reward_terms

IDENTITY = np.array([[0.0, 0.0, 0.0, 1.0]])
ZERO3 = np.zeros((1, 3))
ZERO4 = np.zeros((1, 4))


def _yaw_quat(yaw_rad: float) -> np.ndarray:
    return np.array([[0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2)]])


def test_that_a_perfect_hover_earns_every_term_at_its_peak() -> None:
    sut = reward_terms(ZERO3, ZERO3, IDENTITY, ZERO3, IDENTITY, ZERO4, ZERO4)

    assert set(sut) == {"survival", "pos_xy", "pos_z", "velocity", "geodesic", "smoothness"}
    # the 150-bandwidth exponentials peak at zero error: 0.6·1 + 0.4·1 = 1
    for key in ("survival", "pos_xy", "pos_z", "velocity", "geodesic"):
        assert sut[key] == pytest.approx([1.0])
    assert sut["smoothness"] == pytest.approx([0.0])
    assert reward(ZERO3, ZERO3, IDENTITY, ZERO3, IDENTITY, ZERO4, ZERO4) == pytest.approx(
        [0.01 + 0.25 + 0.25 + 0.15 + 0.2]
    )


def test_that_position_terms_match_hand_computed_values() -> None:
    pos = np.array([[0.3, 0.4, 1.1]])  # d_xy = 0.5 m
    target = np.array([[0.0, 0.0, 1.0]])  # d_z = 0.1 m

    sut = reward_terms(pos, ZERO3, IDENTITY, target, IDENTITY, ZERO4, ZERO4)

    assert sut["pos_xy"][0] == pytest.approx(0.6 * math.exp(-1.0) + 0.4 * math.exp(-37.5))
    assert sut["pos_z"][0] == pytest.approx(0.6 * math.exp(-0.04) + 0.4 * math.exp(-1.5))


def test_that_the_narrow_bandwidth_dominates_the_slope_near_zero_error() -> None:
    target = np.zeros((1, 3))
    sut = reward_terms(np.array([[0.0, 0.0, 0.05]]), ZERO3, IDENTITY, target, IDENTITY,
                       ZERO4, ZERO4)

    # 5 cm: the wide part barely moves (0.6·e^-0.01), the narrow part has lost ~31 %
    assert sut["pos_z"][0] == pytest.approx(0.6 * math.exp(-0.01) + 0.4 * math.exp(-0.375))


def test_that_velocity_term_uses_the_world_speed() -> None:
    vel = np.array([[1.0, 0.0, -1.0]])

    sut = reward_terms(ZERO3, vel, IDENTITY, ZERO3, IDENTITY, ZERO4, ZERO4)

    assert sut["velocity"][0] == pytest.approx(math.exp(-3.0))


def test_that_the_geodesic_angle_is_the_same_for_q_and_minus_q() -> None:
    q = _yaw_quat(0.5)

    theta = quat_geodesic_angle_rad(np.vstack([q, -q]), np.vstack([IDENTITY, IDENTITY]))

    assert theta == pytest.approx([0.5, 0.5])


def test_that_the_geodesic_angle_takes_the_shorter_rotation() -> None:
    # a 300° yaw is a 60° rotation the other way round
    theta = quat_geodesic_angle_rad(_yaw_quat(math.radians(300)), IDENTITY)

    assert theta == pytest.approx([math.radians(60)])


def test_that_the_geodesic_term_matches_hand_computed_values_against_a_yawed_target() -> None:
    target = _yaw_quat(1.0)
    q = _yaw_quat(1.2)  # θ = 0.2 rad

    sut = reward_terms(ZERO3, ZERO3, q, ZERO3, target, ZERO4, ZERO4)
    sut_neg = reward_terms(ZERO3, ZERO3, -q, ZERO3, target, ZERO4, ZERO4)

    expected = 0.6 * math.exp(-0.5 * 0.04) + 0.4 * math.exp(-150 * 0.04)
    assert sut["geodesic"][0] == pytest.approx(expected)
    assert sut_neg["geodesic"][0] == pytest.approx(expected)


def test_that_the_smoothness_penalty_is_the_squared_action_change() -> None:
    action = np.array([[0.5, -0.5, 0.0, 1.0]])
    last = np.array([[0.0, 0.0, 0.0, 0.0]])

    sut = reward_terms(ZERO3, ZERO3, IDENTITY, ZERO3, IDENTITY, action, last)
    total = reward(ZERO3, ZERO3, IDENTITY, ZERO3, IDENTITY, action, last)

    assert sut["smoothness"][0] == pytest.approx(1.5)
    assert total[0] == pytest.approx(0.86 - 0.02 * 1.5)


def test_that_the_reward_is_the_weighted_sum_over_a_batch() -> None:
    rng = np.random.default_rng(3)
    n = 16
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    args = (rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), q, rng.normal(size=(n, 3)),
            np.repeat(IDENTITY, n, axis=0), rng.uniform(-1, 1, (n, 4)), rng.uniform(-1, 1, (n, 4)))

    terms = reward_terms(*args)
    total = reward(*args)

    assert total.shape == (n,)
    expected = sum(REWARD_WEIGHTS[k] * terms[k] for k in REWARD_WEIGHTS)
    np.testing.assert_allclose(total, expected)
    assert all(terms[k].shape == (n,) for k in terms)


def test_that_a_mis_shaped_input_is_rejected() -> None:
    with pytest.raises(ValueError, match="pos_world_m"):
        reward_terms(np.zeros(3), ZERO3, IDENTITY, ZERO3, IDENTITY, ZERO4, ZERO4)
