"""The airframe: the Crazyflie 2.1 (× configuration) as data both sides hold.

On a real Crazyflie the autopilot knows its airframe and the simulator is not there, so the
numbers live here, in the contract package, not in ``sim_bridge``: the PyBullet vehicle and its
URDF (:mod:`sim_bridge.urdf`), the onboard controllers, the ground station (the vehicle's size)
and the training environment all read them from :data:`CRAZYFLIE_21`. Nothing else in the
project hard-codes them. Pure data: it opens nothing and has no side effects. The simulator's
own numbers (physics substeps) stay in :mod:`sim_bridge.params`.

Sources
-------
- mass 0.033 kg, arm 39.73e-3 m, kf 3.16e-10 N/rpm², propeller radius 23.1348e-3 m:
  the paper (Lagos Suarez et al.), vehicle table.
- km 7.94e-12 N·m/rpm²: gym-pybullet-drones ``cf2x.urdf`` (from Förster 2015's system
  identification). The paper prints 7.49e-12, which reads as a transposition of the same
  number; we keep the identified value.
- inertia: the cf2x model's (1.4e-5, 1.4e-5, 2.17e-5) kg·m² for 0.027 kg, scaled by the mass
  ratio 0.033/0.027 (the paper gives none).
- thrust-to-weight 2.25: cf2x ``thrust2weight``; it puts the motor's top speed at exactly
  1.5 × hover rpm, the top of the paper's action range ``rpm_hover·(1 + a/2)``.
- motor time constant 0.072 s (first-order lag of the rotor speed): the value cited for the
  Crazyflie in gym-pybullet-drones PR #219 (arXiv 2404.07837). Configurable per run.
- collision body: cf2x's cylinder, radius 0.06 m, height 0.025 m.

Motor numbering and spin (cf2x convention; body frame FLU, seen from above)
---------------------------------------------------------------------------
===== ============= ==================== ====================================
motor position       body xy (m)          yaw reaction torque on the body
===== ============= ==================== ====================================
0     front-right   (+a, -a)             -km·rpm² (spins counter-clockwise)
1     rear-right    (-a, -a)             +km·rpm² (spins clockwise)
2     rear-left     (-a, +a)             -km·rpm²
3     front-left    (+a, +a)             +km·rpm²
===== ============= ==================== ====================================

with a = arm/√2. Consequences the tests check: raising motors 1 and 3 yaws the body
counter-clockwise (ENU yaw increases); raising the right pair (0, 1) rolls it right side up
(negative roll about +x, τx = y·F with y < 0); raising the front pair (0, 3) pitches the
nose up (negative pitch about +y, τy = −x·F). Bitcraze's own numbering (M1..M4) differs; a
real-vehicle bridge would remap here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Physical parameters of a quadrotor in × configuration.

    Attributes:
        mass_kg: Total mass, kg.
        arm_m: Centre-to-motor distance, m (the motors sit at (±arm/√2, ±arm/√2)).
        kf_n_per_rpm2: Thrust coefficient, N/rpm² (thrust = kf·rpm² per motor, along body +z).
        km_nm_per_rpm2: Yaw reaction coefficient, N·m/rpm² (torque = km·rpm² per motor).
        inertia_kg_m2: Principal moments (ixx, iyy, izz), kg·m², body axes.
        thrust_to_weight: Total thrust at top motor speed over weight.
        motor_tau_s: First-order time constant of the rotor speed, s.
        motor_yaw_sign: Sign of each motor's reaction torque about body +z.
        prop_radius_m: Propeller radius, m.
        collision_radius_m: Radius of the collision cylinder, m.
        collision_height_m: Height of the collision cylinder, m.
        gravity_m_s2: Gravity, m/s².
    """

    mass_kg: float = 0.033
    arm_m: float = 39.73e-3
    kf_n_per_rpm2: float = 3.16e-10
    km_nm_per_rpm2: float = 7.94e-12
    inertia_kg_m2: tuple[float, float, float] = (
        1.4e-5 * 0.033 / 0.027,
        1.4e-5 * 0.033 / 0.027,
        2.17e-5 * 0.033 / 0.027,
    )
    thrust_to_weight: float = 2.25
    motor_tau_s: float = 0.072
    motor_yaw_sign: tuple[float, float, float, float] = (-1.0, 1.0, -1.0, 1.0)
    prop_radius_m: float = 23.1348e-3
    collision_radius_m: float = 0.06
    collision_height_m: float = 0.025
    gravity_m_s2: float = GRAVITY_M_S2
    _cache: dict[str, object] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        """Reject non-physical values early, naming the field."""
        for name in ("mass_kg", "arm_m", "kf_n_per_rpm2", "km_nm_per_rpm2", "thrust_to_weight",
                     "prop_radius_m", "collision_radius_m", "collision_height_m", "gravity_m_s2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"VehicleParams.{name} must be finite and > 0, got {value}")
        if not (math.isfinite(self.motor_tau_s) and self.motor_tau_s >= 0):
            raise ValueError(f"VehicleParams.motor_tau_s must be >= 0, got {self.motor_tau_s}")
        if self.thrust_to_weight <= 1.0:
            raise ValueError("VehicleParams.thrust_to_weight must exceed 1 to hover")
        if any(i <= 0 for i in self.inertia_kg_m2):
            raise ValueError(f"VehicleParams.inertia_kg_m2 must be > 0, got {self.inertia_kg_m2}")

    def with_changes(self, **changes: float) -> VehicleParams:
        """A copy with some fields changed (e.g. for domain randomisation)."""
        return replace(self, _cache={}, **changes)  # type: ignore[arg-type]

    @property
    def weight_n(self) -> float:
        """m·g, N."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_rpm(self) -> float:
        """Motor speed at which four motors carry the weight: sqrt(m·g / (4·kf)), rpm."""
        return math.sqrt(self.weight_n / (4.0 * self.kf_n_per_rpm2))

    @property
    def max_rpm(self) -> float:
        """Top motor speed: sqrt(t2w·m·g / (4·kf)), rpm (1.5 × hover for t2w = 2.25)."""
        return math.sqrt(self.thrust_to_weight * self.weight_n / (4.0 * self.kf_n_per_rpm2))

    @property
    def min_rpm(self) -> float:
        """Lowest motor speed, rpm (motors may stop)."""
        return 0.0

    @property
    def motor_positions_body_m(self) -> npt.NDArray[np.float64]:
        """(4, 3) motor positions in the body FLU frame, m, in motor order 0..3."""
        a = self.arm_m / math.sqrt(2.0)
        return np.array([[a, -a, 0.0], [-a, -a, 0.0], [-a, a, 0.0], [a, a, 0.0]])

    @property
    def mixer(self) -> npt.NDArray[np.float64]:
        """(4, 4) matrix M with [T, τx, τy, τz] = M @ (rpm²): total thrust (N), body torques (N·m).

        Row 0: kf per motor; rows 1-2: lever arms (τ = r × F with F along +z: τx = y·F,
        τy = −x·F); row 3: the reaction torques ``motor_yaw_sign · km``.
        """
        cached = self._cache.get("mixer")
        if cached is None:
            pos = self.motor_positions_body_m
            kf = self.kf_n_per_rpm2
            cached = np.array([
                [kf, kf, kf, kf],
                kf * pos[:, 1],
                -kf * pos[:, 0],
                self.km_nm_per_rpm2 * np.asarray(self.motor_yaw_sign),
            ])
            self._cache["mixer"] = cached
        return cached  # type: ignore[return-value]

    @property
    def inverse_mixer(self) -> npt.NDArray[np.float64]:
        """(4, 4) inverse of :attr:`mixer`: rpm² = M⁻¹ @ [T, τx, τy, τz]."""
        cached = self._cache.get("inverse_mixer")
        if cached is None:
            cached = np.linalg.inv(self.mixer)
            self._cache["inverse_mixer"] = cached
        return cached  # type: ignore[return-value]


CRAZYFLIE_21 = VehicleParams()
"""The simulated Crazyflie 2.1 with its documented defaults."""

CONTROL_RATE_HZ = 100
"""Control ticks per second (one MotorCommand per tick): the lockstep contract."""

CONTROL_DT_S = 1.0 / CONTROL_RATE_HZ
"""One control tick, s."""
