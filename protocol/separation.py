"""The fleet's separation rule: how close two vehicles may come, downwash included (pure).

Model, per pair of vehicles at one instant (world ENU, m):

* **separation** — the distance between the two vehicles is at least
  :data:`MIN_SEPARATION_M` (0.5 m, issue 15);
* **downwash keep-out** — below every vehicle a vertical cylinder of radius
  :data:`DOWNWASH_RADIUS_M` (0.3 m) reaching :data:`DOWNWASH_HEIGHT_M` (1.6 m) down from the
  vehicle holds no other vehicle.

Why these numbers: the downwash model of gym-pybullet-drones (``PYB_DW``, the reference
simulator of ``shared/reference/crazyflie.md``) pushes a vehicle ``Δz`` below another and
``Δxy`` beside its axis down with ``F = α exp(−½ (Δxy / β)²)``, ``α = c₁ (r_prop / 4Δz)²``,
``β = c₂ Δz + c₃`` (:func:`downwash_force_n`). For the Crazyflie 2.1 of
:mod:`protocol.airframe` that push is 10 % of the vehicle's weight on the axis 1.53 m below
(23 % at 1 m: a 1 m keep-out would let a vehicle hover in a 10–23 % downdraft) and, the jet
being narrow (β ≤ 0.15 m down to 1.6 m), about 1 % of the weight at most anywhere 0.3 m or
more off the axis (and outside the 0.5 m separation; the model diverges as Δz → 0, at 2 cm
and below, where a vehicle beside another is in no downwash). So outside the keep-out the
modelled push is below 10 % of the weight (tests/protocol/test_separation.py recomputes it).

A vehicle is a vertical segment ``[floor_z, z]`` at ``(x, y)``: a point while it flies
(``floor_z == z``), the column down to the ground once its reference has ended (it lands
there; the fleet planner keeps that column reserved for the rest of the mission).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocol.airframe import CRAZYFLIE_21, VehicleParams

#: Least distance between two vehicles, m.
MIN_SEPARATION_M = 0.5
#: Radius of the downwash keep-out cylinder below each vehicle, m.
DOWNWASH_RADIUS_M = 0.3
#: How far below a vehicle its downwash keep-out reaches, m.
DOWNWASH_HEIGHT_M = 1.6
#: gym-pybullet-drones' downwash coefficients ``dw_coeff_1..3`` (cf2x.urdf).
DOWNWASH_COEFFS = (2267.18, 0.16, -0.11)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class SeparationRule:
    """The pairwise rule (all in m, > 0): see the module doc."""

    min_separation_m: float = MIN_SEPARATION_M
    downwash_radius_m: float = DOWNWASH_RADIUS_M
    downwash_height_m: float = DOWNWASH_HEIGHT_M

    def __post_init__(self) -> None:
        for name in ("min_separation_m", "downwash_radius_m", "downwash_height_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"SeparationRule.{name} must be finite and > 0, got {value}")


DEFAULT_RULE = SeparationRule()


def downwash_force_n(dz_m: npt.ArrayLike, dxy_m: npt.ArrayLike,
                     airframe: VehicleParams = CRAZYFLIE_21) -> FloatArray:
    """The downward push on a vehicle ``dz_m`` below and ``dxy_m`` beside another, N.

    gym-pybullet-drones' ``PYB_DW`` model (``dz_m`` > 0; 0 where ``dz_m`` ≤ 0).
    """
    dz = np.asarray(dz_m, dtype=np.float64)
    dxy = np.asarray(dxy_m, dtype=np.float64)
    c1, c2, c3 = DOWNWASH_COEFFS
    safe = np.where(dz > 0, dz, 1.0)
    alpha = c1 * (airframe.prop_radius_m / (4.0 * safe)) ** 2
    beta = c2 * safe + c3
    return np.where(dz > 0, alpha * np.exp(-0.5 * (dxy / beta) ** 2), 0.0)


def _columns(pos: npt.ArrayLike, floor_z: npt.ArrayLike | None) -> tuple[FloatArray, FloatArray]:
    p = np.asarray(pos, dtype=np.float64)
    floor = p[..., 2] if floor_z is None else np.asarray(floor_z, dtype=np.float64)
    return p, np.minimum(floor, p[..., 2])


def separation_m(a_pos: npt.ArrayLike, b_pos: npt.ArrayLike, *,
                 a_floor_z: npt.ArrayLike | None = None,
                 b_floor_z: npt.ArrayLike | None = None) -> FloatArray:
    """Distance between vehicles a and b (vertical segments ``[floor_z, z]``), m.

    Args:
        a_pos, b_pos: (..., 3) positions (the top of each segment), world ENU, m.
        a_floor_z, b_floor_z: (...) bottom of each segment, m; None: the vehicle is a point.
    """
    a, a_lo = _columns(a_pos, a_floor_z)
    b, b_lo = _columns(b_pos, b_floor_z)
    dxy = np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1])
    gap_z = np.maximum(0.0, np.maximum(a_lo - b[..., 2], b_lo - a[..., 2]))
    return np.asarray(np.hypot(dxy, gap_z), dtype=np.float64)


def in_downwash(above_pos: npt.ArrayLike, below_pos: npt.ArrayLike, *,
                below_floor_z: npt.ArrayLike | None = None,
                rule: SeparationRule = DEFAULT_RULE) -> BoolArray:
    """True where vehicle ``below`` (a segment) is inside the keep-out of vehicle ``above``.

    The keep-out: horizontal distance < ``downwash_radius_m`` and the segment reaching into
    ``[z_above − downwash_height_m, z_above)``.
    """
    a = np.asarray(above_pos, dtype=np.float64)
    b, b_lo = _columns(below_pos, below_floor_z)
    dxy = np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1])
    overlaps = (b_lo < a[..., 2]) & (b[..., 2] > a[..., 2] - rule.downwash_height_m)
    return np.asarray((dxy < rule.downwash_radius_m) & overlaps, dtype=np.bool_)


def violations(a_pos: npt.ArrayLike, b_pos: npt.ArrayLike, *,
               a_floor_z: npt.ArrayLike | None = None,
               b_floor_z: npt.ArrayLike | None = None,
               rule: SeparationRule = DEFAULT_RULE) -> BoolArray:
    """True where a and b break the rule: too close, or either in the other's downwash."""
    sep = separation_m(a_pos, b_pos, a_floor_z=a_floor_z, b_floor_z=b_floor_z)
    return np.asarray((sep < rule.min_separation_m)
                      | in_downwash(a_pos, b_pos, below_floor_z=b_floor_z, rule=rule)
                      | in_downwash(b_pos, a_pos, below_floor_z=a_floor_z, rule=rule),
                      dtype=np.bool_)
