"""The fleet's separation rule: distances between vehicles (points and landed columns), the
downwash keep-out, and the numbers its documentation gives for choosing it."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.airframe import CRAZYFLIE_21
from protocol.separation import (
    DEFAULT_RULE,
    DOWNWASH_HEIGHT_M,
    DOWNWASH_RADIUS_M,
    MIN_SEPARATION_M,
    SeparationRule,
    downwash_force_n,
    in_downwash,
    separation_m,
    violations,
)

WEIGHT_N = CRAZYFLIE_21.mass_kg * CRAZYFLIE_21.gravity_m_s2


def test_that_outside_the_keep_out_the_modelled_downwash_is_under_a_tenth_of_the_weight() -> None:
    # Below the keep-out, on the axis.
    dz = np.linspace(DOWNWASH_HEIGHT_M, 4.0, 500)
    assert downwash_force_n(dz, 0.0).max() < 0.1 * WEIGHT_N
    # Beside it (and outside the separation sphere), Δz from 2 cm down to its bottom.
    dz, dxy = np.meshgrid(np.linspace(0.02, DOWNWASH_HEIGHT_M, 800),
                          np.linspace(DOWNWASH_RADIUS_M, 3.0, 400))
    outside = np.hypot(dz, dxy) >= MIN_SEPARATION_M
    assert downwash_force_n(dz, dxy)[outside].max() < 0.02 * WEIGHT_N
    # The keep-out is needed: 1 m straight below, the push is about a quarter of the weight.
    assert downwash_force_n(1.0, 0.0) > 0.2 * WEIGHT_N


def test_that_points_and_landed_columns_are_measured_as_segments() -> None:
    a = np.array([[0.0, 0.0, 1.0]])
    assert separation_m(a, np.array([[0.3, 0.4, 1.0]]))[0] == pytest.approx(0.5)
    # b landed at (0.3, 0.4): its column reaches from the ground to 2 m, a is beside it.
    assert separation_m(a, np.array([[0.3, 0.4, 2.0]]), b_floor_z=[0.0])[0] == \
        pytest.approx(0.5)
    # Above the top of a column: the vertical gap counts.
    assert separation_m(np.array([[0.0, 0.0, 3.0]]), np.array([[0.0, 0.0, 1.0]]),
                        b_floor_z=[0.0])[0] == pytest.approx(2.0)


@pytest.mark.parametrize(("below", "inside"), [
    ((0.0, 0.0, 0.5), True),     # straight under it
    ((0.29, 0.0, 1.0), True),    # 1 m under, just inside the radius
    ((0.31, 0.0, 1.0), False),   # just outside the radius
    ((0.0, 0.0, 2.0 - DOWNWASH_HEIGHT_M - 0.01), False),  # below the keep-out's bottom
    ((0.0, 0.0, 2.5), False),    # above the vehicle: not in its downwash
])
def test_the_downwash_keep_out(below: tuple[float, float, float], inside: bool) -> None:
    above = np.array([[0.0, 0.0, 2.0]])
    assert bool(in_downwash(above, np.array([below]))[0]) is inside


def test_that_a_landed_column_under_a_vehicle_is_in_its_downwash() -> None:
    above = np.array([[0.1, 0.0, 2.5]])  # 2.5 m up: a point at 0.3 m would be below the keep-out
    assert not in_downwash(above, np.array([[0.0, 0.0, 0.3]]))[0]
    assert in_downwash(above, np.array([[0.0, 0.0, 1.0]]), below_floor_z=[0.0])[0]


def test_that_violations_combine_both_rules_both_ways() -> None:
    a = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 0.8], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    b = np.array([[0.0, 0.0, 0.8], [0.0, 0.0, 2.0], [0.45, 0.0, 1.0], [0.6, 0.0, 1.0]])
    assert violations(a, b).tolist() == [True, True, True, False]
    loose = SeparationRule(min_separation_m=0.4)
    assert violations(a, b, rule=loose).tolist() == [True, True, False, False]
    assert DEFAULT_RULE.min_separation_m == MIN_SEPARATION_M


def test_that_a_bad_rule_is_refused() -> None:
    with pytest.raises(ValueError, match="downwash_radius_m"):
        SeparationRule(downwash_radius_m=0.0)
