"""The policy observation: one builder shared by the training environment and the flight code.

The paper's 17-vector, in this order (named slices below; never index it by hand):

========== ====== ===========================================================================
slice      size   content
========== ====== ===========================================================================
POS_ERR    3      position error ``p − p*``, rotated into the body FLU frame, m
QUAT_ERR   4      error quaternion ``q_err = q*⁻¹ ⊗ q``, order (x, y, z, w), sign with w ≥ 0
LIN_VEL    3      linear velocity, rotated into the body FLU frame, m/s
ANG_VEL    3      angular velocity in the body FLU frame, rad/s
LAST_ACT   4      the previous action, each in [−1, 1] (no noise)
========== ====== ===========================================================================

Conventions. ``q`` is the vehicle's body-to-world (FLU → ENU) attitude and ``q*`` the
target's, both (x, y, z, w). ``q_err = q*⁻¹ ⊗ q`` is the vehicle's attitude expressed in
the target's frame (body → target): the identity (0, 0, 0, 1) when aligned, and for a
level vehicle yawed by ψ against a target yaw ψ*, a rotation by ψ − ψ* about z. Because
``q`` and ``−q`` are the same rotation, the builder returns the representative with
w ≥ 0 (the shorter rotation), so the observation is a continuous function of the attitude
except at exactly 180° error. Position error and velocity are rotated by ``R(q)ᵀ`` (world
→ body); the angular velocity comes in the body frame already
(``VehicleState.omega_body_rad_s``).

Noise (optional, the paper's table): zero-mean Gaussian, added after the rotation into
the body frame and after the sign choice, with σ_p = 1e-3, σ_q = 2e-3, σ_v = 1e-3,
σ_ω = 2e-3 and none on the last action. The noisy quaternion is *not* re-normalised (the
policy sees what a noisy estimator would hand it). Randomness comes only from an injected
``numpy.random.Generator``.

All functions take a single vehicle (1-D inputs, 1-D output of shape ``(OBS_DIM,)``) or a
batch of N vehicles (leading axis N, output ``(N, OBS_DIM)``).

Observation kinds (:class:`ObservationSpec`, named in every policy's metadata as
``"observation": {"kind": ..., "version": ...}``; a policy without the field is ``paper`` v1):

- ``paper`` v1: the table above (the reference is a still pose ``p*``, ``ψ*``).
- ``track`` v1: the same 17 slots for a *moving* reference ``p*(t)``, ``ψ*(t)`` with velocity
  ``v*`` (world ENU) and yaw rate ``ψ̇*`` (about world z):

  * POS_ERR: ``R(q)ᵀ·(p − p*)`` (as paper);
  * QUAT_ERR: ``q*⁻¹ ⊗ q`` with ``q*`` level at yaw ψ* (as paper);
  * LIN_VEL: the velocity error to a leading velocity reference, ``R(q)ᵀ·(v − v* − τ·a*)``
    with the reference acceleration ``a*`` (world ENU; zero when not given) and
    τ = :data:`TRACK_ACC_LEAD_S` (0.25 s): ``v* + τ·a* ≈ v*(t + τ)``, so the policy, whose
    velocity loop settles in about τ, gets the acceleration feed-forward through the same
    slot;
  * ANG_VEL: the body-rate error ``ω − R(q)ᵀ·(0, 0, ψ̇*)``: the reference frame turns at ψ̇*
    about world z, and that rate is expressed in the body axes (for a level vehicle simply
    ``ω − (0, 0, ψ̇*)``);
  * LAST_ACT: the previous action (as paper).

  With ``v* = 0``, ``a* = 0`` and ``ψ̇* = 0`` the two kinds are the same numbers, bit for bit (the
  subtractions are of exact zeros); the noise (same σ, same slots) is drawn identically.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from protocol.frames import (
    quat_canonical_xyzw,
    quat_canonical_xyzw_scalar,
    quat_conjugate_xyzw,
    quat_multiply_xyzw,
    quat_multiply_xyzw_scalar,
    quat_xyzw_from_yaw_rad,
    quat_xyzw_from_yaw_rad_scalar,
    rotate_vector_inverse_xyzw_scalar,
    rotation_matrix_from_quat_xyzw,
)
from protocol.messages import VehicleState

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

POS_ERR = slice(0, 3)
"""Position error ``p − p*`` in body FLU, m."""
QUAT_ERR = slice(3, 7)
"""Error quaternion ``q*⁻¹ ⊗ q``, order (x, y, z, w), w ≥ 0."""
LIN_VEL = slice(7, 10)
"""Linear velocity in body FLU, m/s."""
ANG_VEL = slice(10, 13)
"""Angular velocity in body FLU, rad/s."""
LAST_ACT = slice(13, 17)
"""Previous action in [−1, 1]."""
OBS_DIM = 17
"""Length of the observation vector."""
ACT_DIM = 4
"""Length of the action vector (one per motor, motor order of :mod:`protocol.airframe`)."""

OBS_SLICES: dict[str, slice] = {
    "pos_err": POS_ERR,
    "quat_err": QUAT_ERR,
    "lin_vel": LIN_VEL,
    "ang_vel": ANG_VEL,
    "last_act": LAST_ACT,
}
"""The named slices, in order; they tile ``[0, OBS_DIM)`` exactly."""


@dataclass(frozen=True, slots=True)
class ObservationNoise:
    """Standard deviations of the zero-mean Gaussian observation noise (the last action has none).

    Attributes:
        pos_err_m: σ of each position-error component, m.
        quat_err: σ of each error-quaternion component (dimensionless).
        lin_vel_m_s: σ of each linear-velocity component, m/s.
        ang_vel_rad_s: σ of each angular-velocity component, rad/s.
    """

    pos_err_m: float = 1e-3
    quat_err: float = 2e-3
    lin_vel_m_s: float = 1e-3
    ang_vel_rad_s: float = 2e-3

    def __post_init__(self) -> None:
        """Reject negative or non-finite σ."""
        for name in ("pos_err_m", "quat_err", "lin_vel_m_s", "ang_vel_rad_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"ObservationNoise.{name} must be finite and >= 0, got {value}")

    def sigma_vector(self) -> FloatArray:
        """The per-component σ as a (OBS_DIM,) vector, zeros on the last action."""
        sigma = np.zeros(OBS_DIM)
        sigma[POS_ERR] = self.pos_err_m
        sigma[QUAT_ERR] = self.quat_err
        sigma[LIN_VEL] = self.lin_vel_m_s
        sigma[ANG_VEL] = self.ang_vel_rad_s
        return sigma


PAPER_NOISE = ObservationNoise()
"""The paper's table: σ_p 1e-3, σ_q 2e-3, σ_v 1e-3, σ_ω 2e-3."""


@dataclass(frozen=True, slots=True)
class ObservationSpec:
    """Which observation a policy expects: a kind and its version.

    Attributes:
        kind: ``paper`` (still pose reference) or ``track`` (moving reference).
        version: The kind's version (both are 1).
    """

    kind: str = "paper"
    version: int = 1

    def __post_init__(self) -> None:
        """Reject a kind or version this builder does not make."""
        if OBSERVATION_VERSIONS.get(self.kind) != self.version:
            known = ", ".join(f"{k} v{v}" for k, v in OBSERVATION_VERSIONS.items())
            raise ValueError(f"observation {self.kind!r} v{self.version} is not built by this "
                             f"code (it builds: {known})")

    @property
    def tracks(self) -> bool:
        """Whether the velocity and rate slots are errors to the reference's v* and ψ̇*."""
        return self.kind == "track"

    def to_dict(self) -> dict[str, str | int]:
        """``{"kind": ..., "version": ...}``, as stored in a policy's metadata."""
        return {"kind": self.kind, "version": self.version}

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, Any]) -> ObservationSpec:
        """The spec named by a policy's metadata (no ``observation`` field: ``paper`` v1).

        Raises:
            ValueError: the field is malformed or names a kind/version not built here.
        """
        field = metadata.get("observation")
        if field is None:
            return PAPER_OBSERVATION
        if not isinstance(field, Mapping) or not isinstance(field.get("kind"), str) \
                or not isinstance(field.get("version"), int):
            raise ValueError(f"policy metadata 'observation' must be {{'kind': str, "
                             f"'version': int}}, got {field!r}")
        return cls(field["kind"], field["version"])


TRACK_ACC_LEAD_S = 0.25
"""``track``: τ, s: the velocity slot's reference leads by ``τ·a*`` (≈ v*(t + τ)), the
acceleration feed-forward folded into the 17 slots. Chosen by measurement: the shipped hover
policy fed the ``track`` observation, in the batched tracking check (256 random trajectories,
:func:`training.evaluate.evaluate_track_batched`), tracks with an RMS error of 8.0 cm at
τ = 0, 2.7 cm at 0.2 s, 2.2 cm at 0.24 s, 2.5 cm at 0.28 s and 5.2 cm at 0.4 s."""
OBSERVATION_VERSIONS: dict[str, int] = {"paper": 1, "track": 1}
"""The observation kinds this module builds, and the version of each."""
PAPER_OBSERVATION = ObservationSpec("paper", 1)
"""The paper's observation (still reference)."""
TRACK_OBSERVATION = ObservationSpec("track", 1)
"""The tracking observation (velocity and yaw-rate errors to a moving reference)."""


def _batch(x: npt.ArrayLike, size: int, name: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != size:
        raise ValueError(f"{name} must have shape ({size},) or (N, {size}), got {arr.shape}")
    return arr


def error_quaternion_xyzw(
    quat_world_xyzw: npt.ArrayLike, target_quat_world_xyzw: npt.ArrayLike
) -> FloatArray:
    """Error quaternion ``q*⁻¹ ⊗ q`` with w ≥ 0, order (x, y, z, w).

    Args:
        quat_world_xyzw: (4,) or (N, 4) vehicle attitude, body FLU → world ENU.
        target_quat_world_xyzw: (4,) or (N, 4) target attitude, same frames.

    Returns:
        The error quaternion(s) (the vehicle's attitude in the target frame), same leading
        shape as the broadcast inputs.
    """
    q = np.asarray(quat_world_xyzw, dtype=np.float64)
    q_t = np.asarray(target_quat_world_xyzw, dtype=np.float64)
    return quat_canonical_xyzw(quat_multiply_xyzw(quat_conjugate_xyzw(q_t), q))


def build_observation(
    *,
    pos_world_m: npt.ArrayLike,
    vel_world_m_s: npt.ArrayLike,
    quat_world_xyzw: npt.ArrayLike,
    omega_body_rad_s: npt.ArrayLike,
    target_pos_world_m: npt.ArrayLike,
    target_quat_world_xyzw: npt.ArrayLike,
    last_action: npt.ArrayLike,
    noise: ObservationNoise | None = None,
    rng: np.random.Generator | None = None,
    target_vel_world_m_s: npt.ArrayLike | None = None,
    target_yaw_rate_rad_s: npt.ArrayLike | None = None,
    target_acc_world_m_s2: npt.ArrayLike | None = None,
) -> FloatArray:
    """Build the 17-vector for one vehicle or a batch of N (keyword-only arguments).

    Without ``target_vel_world_m_s`` and ``target_yaw_rate_rad_s`` this is the ``paper``
    observation; with them, the ``track`` one (module docstring).

    Args:
        pos_world_m: (3,) or (N, 3) position, world ENU, m.
        vel_world_m_s: (3,) or (N, 3) linear velocity, world ENU, m/s.
        quat_world_xyzw: (4,) or (N, 4) attitude, body FLU → world ENU, order (x, y, z, w).
        omega_body_rad_s: (3,) or (N, 3) angular velocity, body FLU, rad/s.
        target_pos_world_m: (3,) or (N, 3) target position, world ENU, m.
        target_quat_world_xyzw: (4,) or (N, 4) target attitude, order (x, y, z, w)
            (see :func:`target_quat_from_yaw`).
        last_action: (4,) or (N, 4) the previous action in [−1, 1].
        noise: Gaussian noise to add (e.g. :data:`PAPER_NOISE`); None for none.
        rng: The generator to draw noise from; required when ``noise`` is given.
        target_vel_world_m_s: ``track``: (3,) or (N, 3) reference velocity v*, world ENU, m/s.
        target_yaw_rate_rad_s: ``track``: scalar or (N,) reference yaw rate ψ̇* about world z,
            rad/s.
        target_acc_world_m_s2: ``track``: (3,) or (N, 3) reference acceleration a*, world
            ENU, m/s² (None: zero); leads the velocity reference by :data:`TRACK_ACC_LEAD_S`.

    Returns:
        (OBS_DIM,) if every input is 1-D, else (N, OBS_DIM), float64. Inputs of batch size 1
        broadcast against the others.

    Raises:
        ValueError: on a shape mismatch, or noise without a generator.
    """
    inputs = (
        pos_world_m,
        vel_world_m_s,
        quat_world_xyzw,
        omega_body_rad_s,
        target_pos_world_m,
        target_quat_world_xyzw,
        last_action,
    )
    single = all(np.ndim(x) == 1 for x in inputs)
    p = _batch(pos_world_m, 3, "pos_world_m")
    v = _batch(vel_world_m_s, 3, "vel_world_m_s")
    q = _batch(quat_world_xyzw, 4, "quat_world_xyzw")
    w = _batch(omega_body_rad_s, 3, "omega_body_rad_s")
    p_t = _batch(target_pos_world_m, 3, "target_pos_world_m")
    q_t = _batch(target_quat_world_xyzw, 4, "target_quat_world_xyzw")
    a = _batch(last_action, ACT_DIM, "last_action")
    n = max(x.shape[0] for x in (p, v, q, w, p_t, q_t, a))
    for name, x in (
        ("pos_world_m", p),
        ("vel_world_m_s", v),
        ("quat_world_xyzw", q),
        ("omega_body_rad_s", w),
        ("target_pos_world_m", p_t),
        ("target_quat_world_xyzw", q_t),
        ("last_action", a),
    ):
        if x.shape[0] not in (1, n):
            raise ValueError(f"{name} has batch size {x.shape[0]}, expected 1 or {n}")

    obs = np.empty((n, OBS_DIM))
    # Body -> world; its transpose maps world vectors into the body frame.
    rot = np.broadcast_to(rotation_matrix_from_quat_xyzw(q), (n, 3, 3))
    obs[:, POS_ERR] = np.einsum("nji,nj->ni", rot, np.broadcast_to(p - p_t, (n, 3)))
    obs[:, QUAT_ERR] = error_quaternion_xyzw(q, q_t)
    if target_vel_world_m_s is not None:
        v = v - _batch(target_vel_world_m_s, 3, "target_vel_world_m_s")
    if target_acc_world_m_s2 is not None:
        v = v - TRACK_ACC_LEAD_S * _batch(target_acc_world_m_s2, 3, "target_acc_world_m_s2")
    obs[:, LIN_VEL] = np.einsum("nji,nj->ni", rot, np.broadcast_to(v, (n, 3)))
    if target_yaw_rate_rad_s is not None:
        # the reference's rate (0, 0, ψ̇*) about world z, in body axes: ψ̇*·(third row of R)
        yaw_rate = np.reshape(np.asarray(target_yaw_rate_rad_s, dtype=np.float64), (-1, 1))
        w = w - rot[:, 2, :] * yaw_rate
    obs[:, ANG_VEL] = w
    obs[:, LAST_ACT] = a
    if noise is not None:
        if rng is None:
            raise ValueError("observation noise needs an injected numpy Generator (rng)")
        obs += rng.standard_normal((n, OBS_DIM)) * noise.sigma_vector()
    return obs[0] if single else obs


def target_quat_from_yaw(target_yaw_enu_rad: npt.ArrayLike) -> FloatArray:
    """The target attitude of a reference yaw: level, rotated by ψ* about world z.

    Args:
        target_yaw_enu_rad: Scalar or (N,) reference yaw, ENU (counter-clockwise from East), rad.

    Returns:
        (4,) or (N, 4) quaternion(s), order (x, y, z, w).
    """
    return quat_xyzw_from_yaw_rad(target_yaw_enu_rad)


def observation_from_state(
    state: VehicleState,
    target_pos_world_m: Sequence[float] | FloatArray,
    target_yaw_enu_rad: float,
    last_action: Sequence[float] | FloatArray,
    *,
    noise: ObservationNoise | None = None,
    rng: np.random.Generator | None = None,
    target_vel_world_m_s: Sequence[float] | None = None,
    target_yaw_rate_rad_s: float | None = None,
    target_acc_world_m_s2: Sequence[float] | None = None,
) -> FloatArray:
    """The observation of one vehicle from its :class:`VehicleState` and a pose reference.

    The ``paper`` observation; the ``track`` one when the reference's velocity and yaw rate
    are given (:func:`build_observation`).

    Args:
        state: The vehicle state (world ENU, body FLU).
        target_pos_world_m: Reference position, world ENU, m.
        target_yaw_enu_rad: Reference yaw, ENU, rad.
        last_action: The previous action, (4,) in [−1, 1].
        noise: Gaussian noise to add; None for none.
        rng: Generator for the noise.
        target_vel_world_m_s: ``track``: reference velocity, world ENU, m/s.
        target_yaw_rate_rad_s: ``track``: reference yaw rate about world z, rad/s.
        target_acc_world_m_s2: ``track``: reference acceleration, world ENU, m/s².

    Returns:
        (OBS_DIM,) float64.
    """
    return build_observation(
        pos_world_m=state.pos_world_m,
        vel_world_m_s=state.vel_world_m_s,
        quat_world_xyzw=state.quat_world_xyzw,
        omega_body_rad_s=state.omega_body_rad_s,
        target_pos_world_m=target_pos_world_m,
        target_quat_world_xyzw=target_quat_from_yaw(target_yaw_enu_rad),
        last_action=last_action,
        noise=noise,
        rng=rng,
        target_vel_world_m_s=target_vel_world_m_s,
        target_yaw_rate_rad_s=target_yaw_rate_rad_s,
        target_acc_world_m_s2=target_acc_world_m_s2,
    )


def build_observation_scalar(
    *,
    pos_world_m: Sequence[float],
    vel_world_m_s: Sequence[float],
    quat_world_xyzw: Sequence[float],
    omega_body_rad_s: Sequence[float],
    target_pos_world_m: Sequence[float],
    target_yaw_enu_rad: float,
    last_action: Sequence[float],
    noise: ObservationNoise | None = None,
    rng: np.random.Generator | None = None,
    target_vel_world_m_s: Sequence[float] | None = None,
    target_yaw_rate_rad_s: float | None = None,
    target_acc_world_m_s2: Sequence[float] | None = None,
) -> list[float]:
    """The 17-vector of one vehicle in plain floats: :func:`build_observation`'s flight twin.

    The same numbers for a single vehicle without numpy's per-call overhead. The target
    attitude is level at ``target_yaw_enu_rad`` (:func:`target_quat_from_yaw`); without
    ``target_vel_world_m_s`` and ``target_yaw_rate_rad_s`` this is the ``paper`` observation,
    with them the ``track`` one. Noise, when given, is drawn from ``rng`` exactly as the
    batched builder draws it for one vehicle.

    Args:
        pos_world_m: Position, world ENU, m.
        vel_world_m_s: Linear velocity, world ENU, m/s.
        quat_world_xyzw: Attitude, body FLU → world ENU, order (x, y, z, w).
        omega_body_rad_s: Angular velocity, body FLU, rad/s.
        target_pos_world_m: Target position, world ENU, m.
        target_yaw_enu_rad: Target yaw, ENU, rad.
        last_action: The previous action, 4 values in [−1, 1].
        noise: Gaussian noise to add; None for none.
        rng: The generator to draw noise from; required when ``noise`` is given.
        target_vel_world_m_s: ``track``: reference velocity v*, world ENU, m/s.
        target_yaw_rate_rad_s: ``track``: reference yaw rate ψ̇* about world z, rad/s.
        target_acc_world_m_s2: ``track``: reference acceleration a*, world ENU, m/s² (None:
            zero).

    Returns:
        The OBS_DIM floats in slice order.

    Raises:
        ValueError: noise without a generator.
    """
    qx, qy, qz, qw = quat_xyzw_from_yaw_rad_scalar(target_yaw_enu_rad)
    px, py, pz = pos_world_m
    tx, ty, tz = target_pos_world_m
    vx, vy, vz = vel_world_m_s
    if target_vel_world_m_s is not None:
        rx, ry, rz = target_vel_world_m_s
        vx, vy, vz = vx - rx, vy - ry, vz - rz
    if target_acc_world_m_s2 is not None:
        ax, ay, az = target_acc_world_m_s2
        vx, vy, vz = (vx - TRACK_ACC_LEAD_S * ax, vy - TRACK_ACC_LEAD_S * ay,
                      vz - TRACK_ACC_LEAD_S * az)
    wx, wy, wz = omega_body_rad_s
    if target_yaw_rate_rad_s is not None:
        # the reference's rate (0, 0, ψ̇*) about world z, in body axes
        sx, sy, sz = rotate_vector_inverse_xyzw_scalar(
            quat_world_xyzw, (0.0, 0.0, target_yaw_rate_rad_s))
        wx, wy, wz = wx - sx, wy - sy, wz - sz
    obs = [
        *rotate_vector_inverse_xyzw_scalar(quat_world_xyzw, (px - tx, py - ty, pz - tz)),
        *quat_canonical_xyzw_scalar(quat_multiply_xyzw_scalar((-qx, -qy, -qz, qw),
                                                              quat_world_xyzw)),
        *rotate_vector_inverse_xyzw_scalar(quat_world_xyzw, (vx, vy, vz)),
        wx, wy, wz,
        *last_action,
    ]
    if len(obs) != OBS_DIM:
        raise ValueError(f"last_action must have {ACT_DIM} values, got {len(last_action)}")
    if noise is not None:
        if rng is None:
            raise ValueError("observation noise needs an injected numpy Generator (rng)")
        obs = (np.asarray(obs) + rng.standard_normal(OBS_DIM) * noise.sigma_vector()).tolist()
    return obs
