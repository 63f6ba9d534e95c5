"""Tests for the sim-time reference generator (ground_station.reference)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from ground_station.reference import (
    DEFAULT_ACCEL_LIMIT_M_S2,
    DEFAULT_JERK_LIMIT_M_S3,
    DEFAULT_YAW_ACCEL_LIMIT_RAD_S2,
    DEFAULT_YAW_JERK_LIMIT_RAD_S3,
    DEFAULT_YAW_RATE_RAD_S,
    Limits,
    ReferenceFollower,
    ReferenceSample,
    Segment,
    concatenate_check,
    hold_segment,
    orbit_segment,
    path_segment,
    scan_segment,
    turn_segment,
)
from tests.ground_station.conftest import ReferenceChecker

YAW_RATE = DEFAULT_YAW_RATE_RAD_S
ACC, JERK = DEFAULT_ACCEL_LIMIT_M_S2, DEFAULT_JERK_LIMIT_M_S3
YAW_ACC, YAW_JERK = DEFAULT_YAW_ACCEL_LIMIT_RAD_S2, DEFAULT_YAW_JERK_LIMIT_RAD_S3


def _samples(seg: Segment, dt: float = 0.005) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(0.0, seg.duration_s + dt, dt)
    t[-1] = seg.duration_s
    pos, yaw = zip(*(seg.at(float(x)) for x in t), strict=True)
    return t, np.array(pos), np.array(yaw)


def _rest_to_rest_s(distance: float, v: float, a: float, j: float) -> float:
    """Duration of a rest-to-rest S-curve that reaches v (and a): D/v + v/a + a/j."""
    assert v * j >= a * a and distance >= v * (v / a + a / j)
    return distance / v + v / a + a / j


def _distance_to_polyline(p: np.ndarray, w: np.ndarray) -> float:
    a, b = w[:-1], w[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                                1e-300), 0.0, 1.0)
    return float(np.linalg.norm(a + t[:, None] * ab - p, axis=1).min())


def test_that_a_path_leg_stays_on_its_polyline_within_every_limit_and_stops_at_corners(
        check_reference: ReferenceChecker) -> None:
    w = np.array([[0, 0, 1], [1, 0, 1], [2, 0, 1], [2, 0.1, 1], [2, 2, 1.5], [0, 2, 1.5]], float)
    yaw = np.array([0.0, 0.0, 0.0, math.pi / 2, math.pi / 2, math.pi])

    sut = path_segment(w, yaw, speed_m_s=0.5)

    maxima = check_reference(sut, speed_m_s=0.5, yaw_rate_rad_s=YAW_RATE)
    assert maxima["speed"] == pytest.approx(0.5)  # the cruise speed is reached, not exceeded
    assert maxima["yaw_rate"] == pytest.approx(YAW_RATE)
    t, pos, _ = _samples(sut)
    assert max(_distance_to_polyline(p, w) for p in pos) < 1e-9  # on the polyline
    np.testing.assert_array_equal(sut.start[0], w[0])
    np.testing.assert_array_equal(sut.end[0], w[-1])
    assert sut.end[1] == pytest.approx(math.pi)
    # Four runs (the two collinear metres merge), each from rest to rest. The 0.1 m hop
    # with a 90° turn keeps its 2 s base timing (yaw-limited) and ramps at the yaw limits.
    hop = _rest_to_rest_s(math.pi / 2, YAW_RATE, YAW_ACC, YAW_JERK)
    expected = (_rest_to_rest_s(2.0, 0.5, ACC, JERK) + hop
                + _rest_to_rest_s(math.hypot(1.9, 0.5), 0.5, ACC, JERK)
                + _rest_to_rest_s(2.0, 0.5, ACC, JERK))
    assert sut.duration_s == pytest.approx(expected, rel=1e-9)
    for corner in (w[2], w[3], w[4]):  # the vehicle is at rest at every corner
        k = int(np.argmin(np.linalg.norm(pos - corner, axis=1)))
        assert np.linalg.norm(sut.sample_full(float(t[k])).vel) < 0.02


def test_that_a_long_straight_leg_cruises_at_the_speed_between_jerk_limited_ramps(
        check_reference: ReferenceChecker) -> None:
    sut = path_segment([[0, 0, 1], [2, 0, 1], [4, 0, 1], [6, 0, 1]], [0.0] * 4, speed_m_s=0.5)

    assert sut.duration_s == pytest.approx(6.0 / 0.5 + 0.5 / ACC + ACC / JERK)
    maxima = check_reference(sut, speed_m_s=0.5, yaw_rate_rad_s=YAW_RATE)
    assert maxima["accel"] == pytest.approx(ACC)
    assert maxima["jerk"] == pytest.approx(JERK, rel=1e-3)
    mid = sut.sample_full(sut.duration_s / 2)
    np.testing.assert_allclose(mid.vel, [0.5, 0, 0], atol=1e-12)
    np.testing.assert_allclose(mid.pos, [3.0, 0, 1], atol=1e-12)


def test_that_tighter_limits_are_held(check_reference: ReferenceChecker) -> None:
    soft = Limits(accel_m_s2=0.3, jerk_m_s3=0.5, yaw_accel_rad_s2=0.2, yaw_jerk_rad_s3=0.4)
    w = [[0, 0, 1], [3, 0, 1], [3, 3, 2]]
    segs = [path_segment(w, [0, 0, math.pi / 2], speed_m_s=1.0, limits=soft),
            turn_segment((0, 0, 1), 0.0, 2.5, limits=soft),
            orbit_segment((0, 0), 2.0, z_start_m=1.0, z_end_m=2.0, turns=1.5, speed_m_s=1.0,
                          limits=soft)]
    for seg in segs:
        check_reference(seg, speed_m_s=1.0, yaw_rate_rad_s=YAW_RATE, limits=soft)


@pytest.mark.parametrize(
    ("z_end", "turns", "clockwise"),
    [(None, 2.0, False), (2.0, 3.0, False), (0.5, 1.5, True)],
)
def test_that_circle_and_helix_point_plus_x_at_the_axis_within_1_degree(
    z_end: float | None, turns: float, clockwise: bool, check_reference: ReferenceChecker
) -> None:
    center = np.array([4.0, -2.0])

    sut = orbit_segment(center, 0.5, z_start_m=1.0, z_end_m=z_end, turns=turns, speed_m_s=0.5,
                        start_bearing_rad=0.3, clockwise=clockwise)  # fmt: skip

    _, pos, psi = _samples(sut)
    to_axis = np.arctan2(center[1] - pos[:, 1], center[0] - pos[:, 0])
    err = np.abs((psi - to_axis + np.pi) % (2 * np.pi) - np.pi)
    assert np.degrees(err).max() < 1.0
    np.testing.assert_allclose(np.linalg.norm(pos[:, :2] - center, axis=1), 0.5, atol=1e-12)
    # The same helix as before: z linear in the swept bearing, from z_start to z_end.
    z1 = 1.0 if z_end is None else z_end
    np.testing.assert_allclose(pos[:, 2], 1.0 + (z1 - 1.0) * np.abs(psi - psi[0])
                               / (2 * math.pi * turns), atol=1e-12)
    check_reference(sut, speed_m_s=0.5, yaw_rate_rad_s=YAW_RATE)
    assert pos[-1, 2] == pytest.approx(z1)
    assert abs(psi[-1] - psi[0]) == pytest.approx(2 * math.pi * turns)
    assert np.all(np.diff(psi) <= 0) if clockwise else np.all(np.diff(psi) >= 0)


def test_that_a_tight_circle_cruises_at_the_yaw_rate_limit_between_ramps(
        check_reference: ReferenceChecker) -> None:
    # With 1 m/s² the centripetal budget (a/2) allows 1 rad/s on r = 0.5 m, so the yaw rate
    # binds; with the default 0.5 m/s² the budget binds first (next test).
    limits = Limits(accel_m_s2=1.0, jerk_m_s3=5.0)
    sut = orbit_segment((0, 0), 0.5, z_start_m=1.0, speed_m_s=0.5, limits=limits)
    # 0.5 m/s on r = 0.5 m would be 57°/s; the limit makes it 45°/s (8 s per lap) + the ramps.
    maxima = check_reference(sut, speed_m_s=0.5, yaw_rate_rad_s=YAW_RATE, limits=limits)
    assert maxima["yaw_rate"] == pytest.approx(YAW_RATE)
    lap_s = 2 * math.pi / YAW_RATE
    assert lap_s < sut.duration_s < lap_s + 1.5
    mid = sut.sample_full(sut.duration_s / 2)
    assert np.linalg.norm(mid.acc) == pytest.approx(0.5 * YAW_RATE ** 2)  # centripetal only


def test_that_a_tight_circle_keeps_its_centripetal_acceleration_within_half_the_limit(
        check_reference: ReferenceChecker) -> None:
    sut = orbit_segment((0, 0), 0.5, z_start_m=1.0, speed_m_s=0.5)
    maxima = check_reference(sut, speed_m_s=0.5, yaw_rate_rad_s=YAW_RATE)
    omega = math.sqrt(ACC / 2 / 0.5)  # r ω² = a/2: 40.5°/s, below the 45°/s yaw-rate limit
    assert omega < YAW_RATE and maxima["yaw_rate"] == pytest.approx(omega)
    mid = sut.sample_full(sut.duration_s / 2)
    assert np.linalg.norm(mid.acc) == pytest.approx(ACC / 2)  # centripetal only


def test_that_scan_rotates_in_place_and_refuses_rates_above_the_limit(
        check_reference: ReferenceChecker) -> None:
    sut = scan_segment((1, 2, 1), 0.5, yaw_rate_rad_s=math.radians(20), turns=1.0)

    _, pos, psi = _samples(sut)
    assert 18.0 < sut.duration_s < 18.6  # 18 s at 20°/s, and the ramps
    assert np.ptp(pos, axis=0).max() == 0.0
    np.testing.assert_array_equal(pos[0], [1, 2, 1])
    assert psi[-1] - psi[0] == pytest.approx(2 * math.pi)
    maxima = check_reference(sut, speed_m_s=0.5, yaw_rate_rad_s=math.radians(20))
    assert maxima["yaw_rate"] == pytest.approx(math.radians(20))
    with pytest.raises(ValueError, match="yaw_rate"):
        scan_segment((0, 0, 1), 0.0, yaw_rate_rad_s=math.radians(60))


def test_that_turn_in_place_takes_the_short_way(check_reference: ReferenceChecker) -> None:
    sut = turn_segment((0, 0, 1), math.radians(170), math.radians(-170))

    assert sut.start[1] == pytest.approx(math.radians(170))
    assert sut.end[1] == pytest.approx(math.radians(190))
    np.testing.assert_array_equal(sut.end[0], [0, 0, 1])
    check_reference(sut, speed_m_s=0.5, yaw_rate_rad_s=YAW_RATE)
    # 20° is too short to reach the rate limit: the peak v solves v²/A + vA/J = 20°.
    r = YAW_ACC / YAW_JERK
    peak = YAW_ACC / 2 * (-r + math.sqrt(r * r + 4 * math.radians(20) / YAW_ACC))
    assert peak < YAW_RATE
    assert sut.duration_s == pytest.approx(2 * (peak / YAW_ACC + r), rel=1e-9)


def test_that_a_hold_is_still_at_its_pose() -> None:
    sut = hold_segment((1, 2, 3), 0.7, 2.0)

    for tau in (0.0, 1.0, 2.0):
        point = sut.sample_full(tau)
        np.testing.assert_array_equal(point.pos, [1, 2, 3])
        assert point.yaw == 0.7 and point.yaw_rate == 0.0
        assert not point.vel.any() and not point.acc.any()
    assert sut.at(1.0)[1] == 0.7


def test_that_a_chain_of_segments_is_continuous_in_pose_velocity_and_acceleration() -> None:
    a = path_segment([[0, 0, 1], [1, 0, 1]], [0, 0])
    b = hold_segment((1, 0, 1), 0.0, 1.0)
    c = hold_segment((1, 0.5, 1), 0.0, 1.0)

    assert concatenate_check([a, b]) == []
    problems = concatenate_check([a, b, c])
    assert len(problems) == 1
    assert "segment 1 -> 2" in problems[0]
    chain = [a, b, turn_segment((1, 0, 1), 0.0, 1.0),
             orbit_segment((1.5, 0.5), math.hypot(0.5, 0.5), z_start_m=1.0,
                           start_bearing_rad=math.atan2(-0.5, -0.5)),
             scan_segment((1, 0, 1), 1.0 + 0 * math.pi)]
    # Every segment starts and ends at rest, so only the poses can differ at a join.
    for seg in chain:
        for tau in (0.0, seg.duration_s):
            point = seg.sample_full(tau)
            assert not point.vel.any() and not point.acc.any() and point.yaw_rate == 0.0


def _fly(
    follower: ReferenceFollower,
    t0: float,
    t1: float,
    dt: float,
    pos_of: Callable[[float], np.ndarray] | None = None,
) -> list[ReferenceSample]:
    """Perfect tracking: the vehicle is wherever the last setpoint was."""
    pos, yaw = np.array(follower.segments[0].start[0]), follower.segments[0].start[1]
    out = []
    for t in np.arange(t0, t1 + 1e-9, dt):
        here = pos if pos_of is None else pos_of(t)
        s = follower.update(float(t), here, yaw)
        out.append(s)
        pos, yaw = np.array(s.pos_world_m), s.yaw_enu_rad
    return out


def test_that_the_reference_is_indexed_by_sim_time_whatever_the_tick_size() -> None:
    segs = [
        path_segment([[0, 0, 1], [3, 0, 1], [3, 3, 1]], [0, 0, math.pi / 2]),
        orbit_segment((3, 3.5), 0.5, z_start_m=1.0, start_bearing_rad=-math.pi / 2),
    ]
    fine = _fly(ReferenceFollower(segs), 10.0, 20.0, 0.01)
    coarse = _fly(ReferenceFollower(segs), 10.0, 20.0, 0.05)

    np.testing.assert_allclose(fine[-1].pos_world_m, coarse[-1].pos_world_m, atol=1e-9)
    # 7 s after the first tick (sim time 17 s) the setpoint is the leg's own 7 s sample.
    expected = segs[0].at(7.0)[0]
    np.testing.assert_allclose(fine[700].pos_world_m, expected, atol=1e-9)


def test_that_the_carrot_never_leads_a_stuck_vehicle_by_more_than_the_trust_radius() -> None:
    seg = path_segment([[0, 0, 1], [10, 0, 1]], [0, 0])
    sut = ReferenceFollower([seg], trust_radius_m=1.5)

    out = _fly(sut, 0.0, 30.0, 0.01, pos_of=lambda _t: np.array([0.0, 0.0, 1.0]))

    dist = [np.linalg.norm(np.array(s.pos_world_m) - [0, 0, 1]) for s in out]
    assert max(dist) <= 1.5 + 1e-9
    assert dist[-1] == pytest.approx(1.5, abs=1e-6)  # the clock stalled at the radius
    assert not out[-1].done


def test_that_a_vehicle_blown_off_gets_a_clamped_setpoint() -> None:
    seg = hold_segment((0, 0, 1), 0.0, 5.0, release=None)
    sut = ReferenceFollower([seg], trust_radius_m=2.0)

    sut.update(0.0, (0, 0, 1), 0.0)
    s = sut.update(0.01, (5.0, 0.0, 1.0), 0.0)

    assert s.clamped
    assert s.pos_world_m == pytest.approx((3.0, 0.0, 1.0))


def test_that_an_inspection_hold_needs_the_pose_held_for_the_dwell() -> None:
    pose = np.array([1.0, 1.0, 1.0])
    segs = [hold_segment(pose, 0.0, 1.0, release="hold", label="inspect 0"),
            hold_segment(pose, 0.0, 1.0, release=None)]  # fmt: skip
    sut = ReferenceFollower(segs)

    # Yaw 10° off: never released.
    for k in range(300):
        sut.update(k * 0.01, pose, math.radians(10))
    assert sut.index == 0
    # 0.05 m off and 3° off: within tolerance, released after 1 s of holding.
    t = 3.0
    while sut.index == 0 and t < 10:
        sut.update(t, pose + np.array([0.05, 0, 0]), math.radians(3))
        t += 0.01
    assert sut.released == [0]
    assert t - 3.0 == pytest.approx(1.0, abs=0.03)


def test_that_leaving_the_pose_restarts_the_dwell() -> None:
    pose = np.array([0.0, 0.0, 1.0])
    sut = ReferenceFollower([hold_segment(pose, 0.0, 1.0, release="hold")])
    t = 0.0
    for _ in range(80):
        sut.update(t, pose, 0.0)
        t += 0.01
    sut.update(t, pose + np.array([0.5, 0, 0]), 0.0)  # drifts off after 0.8 s
    t += 0.01
    for _ in range(80):
        sut.update(t, pose, 0.0)
        t += 0.01
    assert not sut.done


def test_that_the_paper_rule_releases_within_1_m() -> None:
    pose = np.array([0.0, 0.0, 1.0])
    sut = ReferenceFollower([hold_segment(pose, 0.0, 1.0, release="paper")])

    sut.update(0.0, pose + np.array([1.5, 0, 0]), 1.0)
    assert not sut.done
    s = sut.update(0.01, pose + np.array([0.9, 0, 0]), 1.0)
    assert sut.done
    assert s.done


def test_that_the_follower_on_time_carries_the_segments_derivatives() -> None:
    seg = path_segment([[0, 0, 1], [3, 0, 1], [3, 3, 1]], [0, 0, math.pi / 2])
    sut = ReferenceFollower([seg])

    out = _fly(sut, 5.0, 12.0, 0.01)

    for k in (10, 150, 300, 600):
        expected = seg.sample_full(k * 0.01)
        assert out[k].vel_world_m_s == pytest.approx(tuple(expected.vel), abs=1e-12)
        assert out[k].acc_world_m_s2 == pytest.approx(tuple(expected.acc), abs=1e-12)
        assert out[k].yaw_rate_enu_rad_s == pytest.approx(expected.yaw_rate, abs=1e-12)
    assert max(abs(s.vel_world_m_s[0]) for s in out) == pytest.approx(0.5)
    assert sut.clock_rate == 1.0


def test_that_a_stalled_clock_scales_the_derivatives_and_a_held_one_zeroes_them() -> None:
    seg = path_segment([[0, 0, 1], [10, 0, 1]], [0, 0])
    sut = ReferenceFollower([seg], trust_radius_m=1.5)
    here = (0.0, 0.0, 1.0)

    rates = []
    for k in range(800):
        s = sut.update(k * 0.01, here, 0.0)
        point, r = seg.sample_full(sut.tau_s), sut.clock_rate
        assert s.vel_world_m_s == pytest.approx(tuple(r * point.vel), abs=1e-12)
        assert s.acc_world_m_s2 == pytest.approx(tuple(r * r * point.acc), abs=1e-12)
        rates.append(r)

    # On time until the carrot reaches the radius, then part of a tick (0 < r < 1) ...
    assert rates[1] == 1.0 and any(0.0 < r < 1.0 for r in rates)
    # ... then the clock is held: the reference is still.
    assert rates[-1] == 0.0
    assert s.vel_world_m_s == (0.0, 0.0, 0.0) and s.acc_world_m_s2 == (0.0, 0.0, 0.0)


def test_that_clamped_and_done_setpoints_carry_no_derivatives() -> None:
    seg = path_segment([[0, 0, 1], [2, 0, 1]], [0, 0])
    sut = ReferenceFollower([seg], trust_radius_m=2.0)
    sut.update(0.0, (0, 0, 1), 0.0)
    sut.update(2.0, (0, 0, 1), 0.0)  # mid-leg, moving

    blown = sut.update(2.01, (0.0, 5.0, 1.0), 0.0)

    assert blown.clamped
    assert blown.vel_world_m_s == (0.0, 0.0, 0.0) and blown.yaw_rate_enu_rad_s == 0.0
    done = sut.update(100.0, (2.0, 0.0, 1.0), 0.0)
    assert done.done and done.vel_world_m_s == (0.0, 0.0, 0.0)
