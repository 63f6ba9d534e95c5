"""Tests for the sim-time reference generator (ground_station.reference)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from ground_station.reference import (
    DEFAULT_YAW_RATE_RAD_S,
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

YAW_RATE = DEFAULT_YAW_RATE_RAD_S


def _samples(seg: Segment, dt: float = 0.005) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(0.0, seg.duration_s + dt, dt)
    t[-1] = seg.duration_s
    pos, yaw = zip(*(seg.at(float(x)) for x in t), strict=True)
    return t, np.array(pos), np.array(yaw)


def _rates(t: np.ndarray, pos: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dt = np.diff(t)
    keep = dt > 1e-12
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1)[keep] / dt[keep]
    yaw_rate = np.abs(np.diff(yaw))[keep] / dt[keep]
    return speed, yaw_rate


def test_that_a_path_leg_respects_speed_and_yaw_rate_limits_and_is_continuous() -> None:
    w = np.array([[0, 0, 1], [2, 0, 1], [2, 0.1, 1], [2, 2, 1.5], [0, 2, 1.5]], float)
    yaw = np.array([0.0, 0.0, math.pi / 2, math.pi / 2, math.pi])

    sut = path_segment(w, yaw, speed_m_s=0.5)

    t, pos, psi = _samples(sut)
    speed, yaw_rate = _rates(t, pos, psi)
    assert speed.max() <= 0.5 + 1e-9
    assert yaw_rate.max() <= YAW_RATE + 1e-9
    assert np.abs(np.diff(pos, axis=0)).max() < 0.5 * 0.005 + 1e-9  # no jumps
    np.testing.assert_allclose(sut.start[0], w[0])
    np.testing.assert_allclose(sut.end[0], w[-1])
    assert sut.end[1] == pytest.approx(math.pi)
    # The 0.1 m hop with a 90° turn is stretched by the yaw limit (2 s, not 0.2 s).
    assert sut.duration_s == pytest.approx(4 + 2 + math.hypot(1.9, 0.5) / 0.5 + 4, rel=1e-9)


@pytest.mark.parametrize(
    ("z_end", "turns", "clockwise"),
    [(None, 2.0, False), (2.0, 3.0, False), (0.5, 1.5, True)],
)
def test_that_circle_and_helix_point_plus_x_at_the_axis_within_1_degree(
    z_end: float | None, turns: float, clockwise: bool
) -> None:
    center = np.array([4.0, -2.0])

    sut = orbit_segment(center, 0.5, z_start_m=1.0, z_end_m=z_end, turns=turns, speed_m_s=0.5,
                        start_bearing_rad=0.3, clockwise=clockwise)  # fmt: skip

    t, pos, psi = _samples(sut)
    to_axis = np.arctan2(center[1] - pos[:, 1], center[0] - pos[:, 0])
    err = np.abs((psi - to_axis + np.pi) % (2 * np.pi) - np.pi)
    assert np.degrees(err).max() < 1.0
    np.testing.assert_allclose(np.linalg.norm(pos[:, :2] - center, axis=1), 0.5, atol=1e-12)
    speed, yaw_rate = _rates(t, pos, psi)
    assert speed.max() <= 0.5 + 1e-9
    assert yaw_rate.max() <= YAW_RATE + 1e-9
    assert pos[-1, 2] == pytest.approx(1.0 if z_end is None else z_end)
    assert abs(psi[-1] - psi[0]) == pytest.approx(2 * math.pi * turns)
    assert np.all(np.diff(psi) < 0) if clockwise else np.all(np.diff(psi) > 0)


def test_that_a_tight_circle_is_slowed_by_the_yaw_rate_limit() -> None:
    sut = orbit_segment((0, 0), 0.5, z_start_m=1.0, speed_m_s=0.5)
    # 0.5 m/s on r = 0.5 m would be 57°/s; the limit makes it 45°/s (8 s per lap).
    assert sut.duration_s == pytest.approx(2 * math.pi / YAW_RATE)


def test_that_scan_rotates_in_place_and_refuses_rates_above_the_limit() -> None:
    sut = scan_segment((1, 2, 1), 0.5, yaw_rate_rad_s=math.radians(20), turns=1.0)

    _, pos, psi = _samples(sut)
    assert sut.duration_s == pytest.approx(18.0)
    assert np.ptp(pos, axis=0).max() == 0.0
    assert psi[-1] - psi[0] == pytest.approx(2 * math.pi)
    with pytest.raises(ValueError, match="yaw_rate"):
        scan_segment((0, 0, 1), 0.0, yaw_rate_rad_s=math.radians(60))


def test_that_turn_in_place_takes_the_short_way() -> None:
    sut = turn_segment((0, 0, 1), math.radians(170), math.radians(-170))

    assert sut.end[1] == pytest.approx(math.radians(190))
    assert sut.duration_s == pytest.approx(math.radians(20) / YAW_RATE)


def test_that_concatenate_check_finds_gaps() -> None:
    a = path_segment([[0, 0, 1], [1, 0, 1]], [0, 0])
    b = hold_segment((1, 0, 1), 0.0, 1.0)
    c = hold_segment((1, 0.5, 1), 0.0, 1.0)

    assert concatenate_check([a, b]) == []
    problems = concatenate_check([a, b, c])
    assert len(problems) == 1
    assert "segment 1 -> 2" in problems[0]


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
