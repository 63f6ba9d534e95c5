"""How far an offboard setpoint may lead the vehicle: one home for the three nested radii.

1. :data:`OFFBOARD_TRUST_RADIUS_M` — the vehicle clamps every offboard setpoint to this
   distance from its position (the default of its ``OFB_TRUST_RAD`` parameter,
   :data:`TRUST_RADIUS_PARAM`).
2. The ground station's reference follower keeps its carrot :data:`GROUND_TRUST_MARGIN_M`
   inside the radius the vehicle reports when the mission connects
   (:func:`ground_trust_radius_m`), so the vehicle never has to clamp a reference; without an
   answer it assumes the default (2.5 − 0.5 = 2.0 m).
3. :data:`ASSURANCE_MAX_POS_ERR_M` — runtime assurance deems the controller faulty beyond
   this distance from its (already clamped) reference. It is the training termination radius
   (``training.env`` ``max_pos_err_m``, 3 m): the policy has never been asked to recover from
   farther away. It lies above the trust radius, so a clamped setpoint alone never trips it.
"""

from __future__ import annotations

TRUST_RADIUS_PARAM = "OFB_TRUST_RAD"
"""The vehicle parameter holding its trust radius, m."""

OFFBOARD_TRUST_RADIUS_M = 2.5
"""Default vehicle trust radius (``OFB_TRUST_RAD``), m."""

GROUND_TRUST_MARGIN_M = 0.5
"""How far inside the vehicle's trust radius the ground station's follower stays, m."""

TRAINING_TERMINATION_RADIUS_M = 3.0
"""Position error at which a training episode terminates, m (``training.env``)."""

ASSURANCE_MAX_POS_ERR_M = TRAINING_TERMINATION_RADIUS_M
"""Runtime-assurance position-error bound of the vehicle, m."""


def ground_trust_radius_m(vehicle_trust_radius_m: float = OFFBOARD_TRUST_RADIUS_M) -> float:
    """The follower's trust radius for a vehicle trust radius: the margin below it, m.

    A vehicle radius smaller than twice the margin gives half of it instead (always > 0).
    """
    if not vehicle_trust_radius_m > 0.0:
        raise ValueError(f"trust radius must be > 0, got {vehicle_trust_radius_m}")
    return max(vehicle_trust_radius_m - GROUND_TRUST_MARGIN_M, 0.5 * vehicle_trust_radius_m)
