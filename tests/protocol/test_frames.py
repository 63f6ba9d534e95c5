"""Tests of protocol.frames: the ENU/FLU ↔ NED/FRD conversions of reference/mavlink.md §1.7."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from protocol import frames

DEG = math.pi / 180.0


def _same_rotation_wxyz(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(abs(abs(float(np.dot(a, b))) - 1.0) < 1e-9)


@pytest.mark.parametrize(
    ("angle_rad", "expected_rad"),
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi, math.pi),
        (-3 * math.pi, math.pi),
        (2 * math.pi, 0.0),
        (1.5 * math.pi, -0.5 * math.pi),
        (-1.5 * math.pi, 0.5 * math.pi),
        (0.25, 0.25),
    ],
)
def test_that_wrap_angle_maps_into_the_half_open_interval(
    angle_rad: float, expected_rad: float
) -> None:
    sut = frames.wrap_angle_rad(angle_rad)
    assert isinstance(sut, float)
    assert sut == pytest.approx(expected_rad, abs=1e-12)
    assert -math.pi < sut <= math.pi


def test_that_wrap_angle_is_vectorised() -> None:
    sut = frames.wrap_angle_rad(np.array([4.0, -4.0, math.pi]))
    np.testing.assert_allclose(sut, [4.0 - 2 * math.pi, -4.0 + 2 * math.pi, math.pi])


@pytest.mark.parametrize(
    ("yaw_enu_deg", "yaw_ned_deg"),
    [
        (0.0, 90.0),  # East
        (30.0, 60.0),
        (90.0, 0.0),  # North
        (180.0, -90.0),  # West
        (-90.0, 180.0),  # South: π/2 + π/2 = π, kept at +π
        (-170.0, -100.0),  # 260° wraps
    ],
)
def test_that_yaw_converts_between_enu_and_ned(yaw_enu_deg: float, yaw_ned_deg: float) -> None:
    assert frames.yaw_enu_to_ned_rad(yaw_enu_deg * DEG) == pytest.approx(
        yaw_ned_deg * DEG, abs=1e-12
    )
    back = frames.yaw_ned_to_enu_rad(yaw_ned_deg * DEG)
    assert float(frames.wrap_angle_rad(back - yaw_enu_deg * DEG)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    ("enu", "ned"),
    [
        ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),  # east
        ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0)),  # north
        ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0)),  # up
        ((1.5, -2.0, 3.0), (-2.0, 1.5, -3.0)),
    ],
)
def test_that_world_vectors_swap_between_enu_and_ned(enu: tuple, ned: tuple) -> None:
    np.testing.assert_allclose(frames.enu_to_ned(enu), ned)
    np.testing.assert_allclose(frames.ned_to_enu(ned), enu)


def test_that_world_vector_conversion_is_batched() -> None:
    enu = np.arange(12.0).reshape(4, 3)
    sut = frames.enu_to_ned(enu)
    assert sut.shape == (4, 3)
    np.testing.assert_allclose(sut[2], [enu[2, 1], enu[2, 0], -enu[2, 2]])
    np.testing.assert_allclose(frames.ned_to_enu(sut), enu)


def test_that_body_rates_flip_y_and_z_between_flu_and_frd() -> None:
    np.testing.assert_allclose(frames.flu_to_frd((0.1, 0.2, 0.3)), (0.1, -0.2, -0.3))
    np.testing.assert_allclose(frames.frd_to_flu((0.1, -0.2, -0.3)), (0.1, 0.2, 0.3))


def test_that_a_wrong_vector_size_is_rejected() -> None:
    with pytest.raises(ValueError, match="size 3"):
        frames.enu_to_ned((1.0, 2.0))


@pytest.mark.parametrize(
    ("enu_flu_deg", "ned_frd_deg"),
    [
        ((10.0, 20.0, -70.0), (10.0, -20.0, 160.0)),  # the §1.7 check
        ((0.0, 0.0, 0.0), (0.0, 0.0, 90.0)),
        ((-5.0, -15.0, 90.0), (-5.0, 15.0, 0.0)),
    ],
)
def test_that_euler_angles_convert(enu_flu_deg: tuple, ned_frd_deg: tuple) -> None:
    sut = frames.euler_enu_flu_to_ned_frd_rad(*(a * DEG for a in enu_flu_deg))
    np.testing.assert_allclose(np.array(sut) / DEG, ned_frd_deg, atol=1e-9)
    back = frames.euler_ned_frd_to_enu_flu_rad(*(a * DEG for a in ned_frd_deg))
    np.testing.assert_allclose(np.array(back) / DEG, enu_flu_deg, atol=1e-9)


def test_that_quaternion_reordering_round_trips() -> None:
    q_xyzw = np.array([0.1, 0.2, 0.3, 0.9])
    np.testing.assert_allclose(frames.quat_xyzw_to_wxyz(q_xyzw), [0.9, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(frames.quat_wxyz_to_xyzw(frames.quat_xyzw_to_wxyz(q_xyzw)), q_xyzw)


def test_that_quaternion_product_composes_rotations() -> None:
    # Two 90° yaws are a 180° yaw; rotating x by it gives -x.
    q90 = frames.quat_xyzw_from_yaw_rad(math.pi / 2)
    sut = frames.quat_multiply_xyzw(q90, q90)
    np.testing.assert_allclose(sut, [0.0, 0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(
        frames.rotate_vector_xyzw(sut, (1.0, 0.0, 0.0)), (-1.0, 0, 0), atol=1e-12
    )
    # R(a ⊗ b) = R(a) R(b)
    a = frames.quat_xyzw_from_euler_rad(0.3, -0.2, 1.1)
    b = frames.quat_xyzw_from_euler_rad(-0.7, 0.4, -2.0)
    np.testing.assert_allclose(
        frames.rotation_matrix_from_quat_xyzw(frames.quat_multiply_xyzw(a, b)),
        frames.rotation_matrix_from_quat_xyzw(a) @ frames.rotation_matrix_from_quat_xyzw(b),
        atol=1e-12,
    )


def test_that_euler_to_quaternion_matches_the_zyx_rotation_matrix() -> None:
    roll, pitch, yaw = 0.3, -0.4, 2.5
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    q = frames.quat_xyzw_from_euler_rad(roll, pitch, yaw)
    np.testing.assert_allclose(frames.rotation_matrix_from_quat_xyzw(q), Rz @ Ry @ Rx, atol=1e-12)
    np.testing.assert_allclose(frames.euler_rad_from_quat_xyzw(q), (roll, pitch, yaw), atol=1e-12)
    assert frames.yaw_rad_from_quat_xyzw(q) == pytest.approx(yaw)


def test_that_inverse_rotation_undoes_rotation() -> None:
    q = frames.quat_xyzw_from_euler_rad(0.5, 0.2, -1.0)
    v = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(
        frames.rotate_vector_inverse_xyzw(q, frames.rotate_vector_xyzw(q, v)), v
    )
    np.testing.assert_allclose(
        frames.quat_multiply_xyzw(q, frames.quat_conjugate_xyzw(q)), [0, 0, 0, 1], atol=1e-12
    )


@pytest.mark.parametrize(
    ("enu_flu_deg", "ned_frd_deg"),
    [
        ((10.0, 20.0, -70.0), (10.0, -20.0, 160.0)),
        ((0.0, 0.0, 0.0), (0.0, 0.0, 90.0)),
        ((0.0, 0.0, 30.0), (0.0, 0.0, 60.0)),
        ((-30.0, 45.0, 135.0), (-30.0, -45.0, -45.0)),
    ],
)
def test_that_the_quaternion_composition_agrees_with_the_euler_rule(
    enu_flu_deg: tuple, ned_frd_deg: tuple
) -> None:
    q_enu_flu_xyzw = frames.quat_xyzw_from_euler_rad(*(a * DEG for a in enu_flu_deg))
    sut = frames.quat_xyzw_enu_flu_to_wxyz_ned_frd(q_enu_flu_xyzw)
    expected_wxyz = frames.quat_xyzw_to_wxyz(
        frames.quat_xyzw_from_euler_rad(*(a * DEG for a in ned_frd_deg))
    )
    assert _same_rotation_wxyz(sut, expected_wxyz)
    assert sut[0] >= 0.0
    back = frames.quat_wxyz_ned_frd_to_xyzw_enu_flu(sut)
    assert abs(abs(float(np.dot(back, q_enu_flu_xyzw))) - 1.0) < 1e-9


def test_that_a_level_east_facing_body_is_ned_yaw_90() -> None:
    sut = frames.quat_xyzw_enu_flu_to_wxyz_ned_frd([0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(sut, [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], atol=1e-12)


def test_that_the_quaternion_conversion_maps_body_vectors_consistently() -> None:
    # A body vector v_flu seen in ENU, converted to NED, equals R_ned_frd @ flu_to_frd(v_flu).
    q_enu_flu = frames.quat_xyzw_from_euler_rad(0.4, -0.3, 2.2)
    v_flu = np.array([0.7, -0.1, 0.5])
    v_enu = frames.rotate_vector_xyzw(q_enu_flu, v_flu)
    q_ned_frd_xyzw = frames.quat_wxyz_to_xyzw(frames.quat_xyzw_enu_flu_to_wxyz_ned_frd(q_enu_flu))
    sut = frames.rotate_vector_xyzw(q_ned_frd_xyzw, frames.flu_to_frd(v_flu))
    np.testing.assert_allclose(sut, frames.enu_to_ned(v_enu), atol=1e-12)


def test_that_quaternion_conversion_round_trips_a_random_batch() -> None:
    rng = np.random.default_rng(7)
    q = frames.quat_canonical_xyzw(frames.quat_normalize_xyzw(rng.normal(size=(50, 4))))
    sut = frames.quat_wxyz_ned_frd_to_xyzw_enu_flu(frames.quat_xyzw_enu_flu_to_wxyz_ned_frd(q))
    assert sut.shape == (50, 4)
    np.testing.assert_allclose(sut, q, atol=1e-12)


def test_that_normalising_a_zero_quaternion_is_rejected() -> None:
    with pytest.raises(ValueError, match="zero"):
        frames.quat_normalize_xyzw([0.0, 0.0, 0.0, 0.0])


def test_that_protocol_frames_imports_nothing_else_of_the_project() -> None:
    import ast
    import pathlib

    tree = ast.parse(pathlib.Path(frames.__file__).read_text())
    imported = {
        alias.name.split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.Import)
        for alias in node.names
    } | {
        (node.module or "").split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom)
    }
    assert imported <= {"__future__", "collections", "math", "numpy"}


# ------------------------------------------------------------------ scalar twins (hot paths)

def _random_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_that_each_scalar_twin_equals_its_array_version() -> None:
    from protocol import frames as fr

    qs = _random_quats(200, 1)
    for a, b in itertools.pairwise(qs):
        np.testing.assert_allclose(fr.quat_multiply_xyzw_scalar(a, b), fr.quat_multiply_xyzw(a, b),
                                   atol=1e-15)
        np.testing.assert_allclose(fr.rotation_matrix_from_quat_xyzw_scalar(a),
                                   fr.rotation_matrix_from_quat_xyzw(a), atol=1e-15)
        assert fr.yaw_rad_from_quat_xyzw_scalar(a) == pytest.approx(
            float(fr.yaw_rad_from_quat_xyzw(a)), abs=1e-12)
        np.testing.assert_allclose(fr.body_z_axis_world_from_quat_xyzw(a),
                                   fr.rotation_matrix_from_quat_xyzw(a)[:, 2], atol=1e-15)
        np.testing.assert_allclose(fr.body_z_axis_world_from_quat_xyzw_scalar(a),
                                   fr.body_z_axis_world_from_quat_xyzw(a), atol=1e-15)
        np.testing.assert_allclose(fr.rotate_vector_inverse_xyzw_scalar(a, b[:3]),
                                   fr.rotate_vector_inverse_xyzw(a, b[:3]), atol=1e-15)
        np.testing.assert_array_equal(fr.quat_canonical_xyzw_scalar(a), fr.quat_canonical_xyzw(a))
        np.testing.assert_allclose(fr.euler_rad_from_quat_xyzw_scalar(a),
                                   fr.euler_rad_from_quat_xyzw(a), atol=1e-12)
        np.testing.assert_allclose(fr.quat_xyzw_enu_flu_to_wxyz_ned_frd_scalar(a),
                                   fr.quat_xyzw_enu_flu_to_wxyz_ned_frd(a), atol=1e-15)
        np.testing.assert_array_equal(fr.enu_to_ned_scalar(b[:3]), fr.enu_to_ned(b[:3]))
        np.testing.assert_array_equal(fr.flu_to_frd_scalar(b[:3]), fr.flu_to_frd(b[:3]))
    for yaw in np.linspace(-7.0, 7.0, 57):
        assert fr.yaw_enu_to_ned_rad_scalar(yaw) == pytest.approx(
            float(fr.yaw_enu_to_ned_rad(yaw)), abs=1e-12)
        np.testing.assert_allclose(fr.quat_xyzw_from_yaw_rad_scalar(yaw),
                                   fr.quat_xyzw_from_yaw_rad(yaw), atol=1e-15)
        assert fr.wrap_angle_rad_scalar(yaw) == pytest.approx(float(fr.wrap_angle_rad(yaw)),
                                                              abs=1e-12)
        assert fr.wrap_angle_deg(np.degrees(yaw)) == pytest.approx(
            np.degrees(float(fr.wrap_angle_rad(yaw))), abs=1e-9)


def test_that_the_wrap_convention_is_minus_pi_open_pi_closed() -> None:
    from protocol import frames as fr

    assert fr.wrap_angle_rad_scalar(math.pi) == pytest.approx(math.pi)
    assert fr.wrap_angle_rad_scalar(-math.pi) == pytest.approx(math.pi)
    assert fr.wrap_angle_deg(-180.0) == 180.0
    assert fr.wrap_angle_deg(180.0) == 180.0


def test_that_the_geodesic_angle_is_the_same_for_q_and_minus_q() -> None:
    from protocol import frames as fr

    a, b = _random_quats(2, 5)
    theta = fr.quat_geodesic_angle_rad(a, b)
    assert fr.quat_geodesic_angle_rad(-a, b) == pytest.approx(theta)
    assert fr.quat_geodesic_angle_rad(a, a) == pytest.approx(0.0, abs=1e-7)
    yaw90 = fr.quat_xyzw_from_yaw_rad(math.pi / 2)
    assert fr.quat_geodesic_angle_rad(yaw90, np.array([0, 0, 0, 1.0])) == pytest.approx(math.pi / 2)
