"""Tests for the exact geometry (ground_station.geometry): cylinders, clearance, polylines."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pytest

from ground_station.forest_gen import generate_forest
from ground_station.geometry import (
    InflatedTrunks,
    distance_to_polyline_m,
    horizontal_clearance_m,
    path_yaw,
    point_in_cylinders,
    polyline_length,
    segment_hits_cylinder,
    segment_hits_cylinders,
    split_segments,
)
from protocol.forest import Bounds, Forest, Trunk
from protocol.frames import wrap_angle_rad

#: The oracles of conftest.py (fixtures ``segment_penetration``, ``segment_clearance``).
Oracle = Callable[..., npt.NDArray[np.float64]]


# ---------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------


def test_that_segment_test_matches_the_convex_oracle_on_random_cases(
        segment_penetration: Oracle) -> None:
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(300):
        k = 20
        c = rng.uniform(-3, 3, (k, 2))
        big_r = rng.uniform(0.1, 1.5, k)
        top = rng.uniform(0.0, 3.0, k)
        a = rng.uniform([-4, -4, 0], [4, 4, 4])
        b = a + rng.normal(0, 2, 3) * rng.choice([0.0, 1.0, 1.0, 1.0])  # some zero-length
        if rng.random() < 0.2:
            b[:2] = a[:2]  # vertical segment
        if rng.random() < 0.2:
            b[2] = a[2]  # level segment
        pen = segment_penetration(a, b, c, big_r, top)
        sut = segment_hits_cylinders(a, b, c, big_r, top)
        clear = np.abs(pen) > 1e-7
        np.testing.assert_array_equal(sut[clear], pen[clear] < 0)
        scalar = [segment_hits_cylinder(*a, *b, *c[i], big_r[i], top[i]) for i in range(k)]
        np.testing.assert_array_equal(np.array(scalar)[clear], sut[clear])
        checked += int(clear.sum())
    assert checked > 5000


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        ((-2, 0, 1), (2, 0, 1), True),  # straight through the axis
        ((-2, 1, 1), (2, 1, 1), False),  # tangent to the radius-1 cylinder
        ((-2, 0.999, 1), (2, 0.999, 1), True),  # just inside
        ((-2, 0, 2.5), (2, 0, 2.5), False),  # above the top (2)
        ((-2, 0, 2.5), (2, 0, 1.5), True),  # descends into the top
        ((-2, 0, 2.5), (2, 0, 1.9), False),  # descends, but past the cylinder
        ((0, 0, 3), (0, 0, 1), True),  # vertical, down the axis
        ((0.5, 0, 3), (0.5, 0, 2.0), False),  # vertical, stops at the top face
        ((0.5, 0, 1), (0.5, 0, 1), True),  # a point inside
        ((3, 3, 1), (1.5, 1.5, 1), False),  # points towards it but stops short
        ((-5, -5, 0), (5, 5, 0), True),
    ],
)
def test_that_segment_edge_cases_are_exact(
    a: tuple[float, ...], b: tuple[float, ...], expected: bool
) -> None:
    c, r, top = np.zeros((1, 2)), np.array([1.0]), np.array([2.0])

    assert bool(segment_hits_cylinders(a, b, c, r, top)[0]) is expected
    assert segment_hits_cylinder(*a, *b, 0.0, 0.0, 1.0, 2.0) is expected


def test_that_missing_the_inflated_cylinder_means_clearance_at_least_the_inflation(
        segment_clearance: Oracle) -> None:
    rng = np.random.default_rng(1)
    forest = generate_forest(1, 30, 10.0, (0.1, 0.3), 0.8, height_m=2.0)
    inflated = InflatedTrunks.from_forest(forest, 0.3)
    misses = 0
    for _ in range(400):
        a = rng.uniform([0, 0, 0.2], [10, 10, 3.0])
        b = a + rng.normal(0, 1.5, 3)
        hits = segment_hits_cylinders(
            a, b, inflated.centers_xy_m, inflated.radii_m, inflated.tops_m
        )
        clearance = segment_clearance(a, b, forest)
        assert (clearance[~hits] >= 0.3 - 1e-9).all()
        assert (clearance[clearance < 0.3 - 1e-9] >= 0).all()
        assert hits[clearance < 0.3 - 1e-6].all()  # every real violation is caught
        misses += int((~hits).sum())
    assert misses > 0


def test_that_point_test_uses_open_sets() -> None:
    c, r, top = np.array([[0.0, 0.0], [5.0, 5.0]]), np.array([1.0, 1.0]), np.array([2.0, 2.0])
    assert point_in_cylinders((0.5, 0, 1), c, r, top).tolist() == [True, False]
    assert point_in_cylinders((1.0, 0, 1), c, r, top).tolist() == [False, False]
    assert point_in_cylinders((0, 0, 2.0), c, r, top).tolist() == [False, False]


def test_that_horizontal_clearance_is_the_distance_to_the_side_of_the_trunks_below_their_top(
        ) -> None:
    forest = Forest(bounds_m=Bounds((0.0, 10.0), (0.0, 10.0), (0.0, 3.0)),
                    trunks=(Trunk(2.0, 2.0, 0.2, 2.0), Trunk(6.0, 2.0, 0.5, 1.0)))
    trunks = InflatedTrunks.from_forest(forest, 0.0)
    points = [(2.0, 3.0, 1.0), (2.1, 2.0, 0.5), (5.0, 2.0, 1.0), (5.0, 2.0, 1.5), (4, 8, 2.5)]

    sut = horizontal_clearance_m(points, trunks)

    np.testing.assert_allclose(sut[:4], [0.8, -0.1, 0.5, 2.8])  # (5, 2, 1.5): above trunk 2
    assert sut[4] == math.inf  # above every top
    assert horizontal_clearance_m(points, InflatedTrunks.from_forest(
        Forest(bounds_m=forest.bounds_m, trunks=()), 0.0)).tolist() == [math.inf] * 5


def test_that_a_flight_long_clearance_equals_the_point_by_point_one() -> None:
    """Many more points than one block: every point's minimum as computed by hand."""
    rng = np.random.default_rng(3)
    trunks = InflatedTrunks.from_forest(Forest(
        bounds_m=Bounds((0.0, 10.0), (0.0, 10.0), (0.0, 3.0)),
        trunks=tuple(Trunk(float(x), float(y), float(r), float(h)) for x, y, r, h in zip(
            rng.uniform(0, 10, 30), rng.uniform(0, 10, 30), rng.uniform(0.1, 0.4, 30),
            rng.uniform(1.0, 3.0, 30), strict=True))), 0.0)
    points = np.column_stack([rng.uniform(0, 10, 5000), rng.uniform(0, 10, 5000),
                              rng.uniform(0, 3.5, 5000)])

    sut = horizontal_clearance_m(points, trunks)

    by_hand = [min((math.hypot(x - cx, y - cy) - r for (cx, cy), r, top in zip(
        trunks.centers_xy_m, trunks.radii_m, trunks.tops_m, strict=True) if z <= top),
        default=math.inf) for x, y, z in points[::7]]
    np.testing.assert_allclose(sut[::7], by_hand, rtol=0, atol=1e-12)
    assert np.isinf(sut).any() and np.isfinite(sut).any()


def test_that_the_distance_to_a_polyline_is_to_its_nearest_segment() -> None:
    polyline = np.array([[0.0, 0.0, 1.0], [4.0, 0.0, 1.0], [4.0, 3.0, 1.0]])
    points = np.array([[2.0, 1.0, 1.0], [5.0, 1.5, 1.0], [-3.0, 4.0, 1.0], [4.0, 3.0, 3.0]])

    sut = distance_to_polyline_m(points, polyline)

    np.testing.assert_allclose(sut, [1.0, 1.0, 5.0, 2.0])
    np.testing.assert_allclose(distance_to_polyline_m(points[:1], polyline[:1]), [math.sqrt(5)])


# ---------------------------------------------------------------------------
# Polylines
# ---------------------------------------------------------------------------


def test_that_split_segments_keeps_points_on_the_polyline_and_spacing_below_the_step() -> None:
    w = np.array([[0, 0, 1], [9.7, 0, 1], [9.7, 2.5, 1], [9.7, 2.5, 1], [9.7, 5.0, 2.0]])

    sut = split_segments(w, 2.5)

    steps = np.linalg.norm(np.diff(sut, axis=0), axis=1)
    assert steps.max() < 2.5
    assert steps.min() > 0
    np.testing.assert_array_equal(sut[0], w[0])
    np.testing.assert_array_equal(sut[-1], w[-1])
    assert polyline_length(sut) == pytest.approx(polyline_length(w))
    for p in w:  # every original vertex survives (except the duplicate)
        assert np.min(np.linalg.norm(sut - p, axis=1)) < 1e-12
    assert len(sut) == 1 + 4 + 2 + 2  # 9.7 m -> 4 parts, 2.5 m -> 2 parts, 2.69 m -> 2 parts


def test_that_yaw_follows_the_path_and_blends_into_the_goal_yaw() -> None:
    w = np.array([[0, 0, 1], [2, 0, 1], [4, 0, 1], [4, 2, 1], [4, 4, 1], [4, 5, 1]], float)

    no_goal = path_yaw(w)
    sut = path_yaw(w, goal_yaw_rad=math.pi, blend_m=1.5)

    np.testing.assert_allclose(no_goal, [0, 0, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2])
    np.testing.assert_allclose(sut[:3], [0, 0, math.pi / 2])  # far from the goal: path heading
    assert wrap_angle_rad(sut[-1] - math.pi) == pytest.approx(0.0, abs=1e-12)
    assert math.pi / 2 < sut[-2] < math.pi  # within 1.5 m of the goal: partly turned
    assert np.abs(np.diff(sut)).max() <= math.pi


def test_that_yaw_is_unwrapped_across_the_pi_boundary() -> None:
    w = np.array([[0, 0, 1], [-2, 0.1, 1], [-4, 0, 1], [-6, -0.1, 1]], float)

    sut = path_yaw(w)

    assert np.abs(np.diff(sut)).max() < 0.2


def test_that_a_vertical_leg_keeps_the_start_or_goal_yaw() -> None:
    w = np.array([[1, 1, 0.5], [1, 1, 1.5]])

    assert path_yaw(w, goal_yaw_rad=0.7).tolist() == pytest.approx([0.7, 0.7])
    assert path_yaw(w, start_yaw_rad=-1.0).tolist() == pytest.approx([-1.0, -1.0])
