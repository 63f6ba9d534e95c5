"""The paper's reward, as a dict of named terms and their weighted sum (pure, numpy, batched).

Per control step, in the world frame (Lagos Suarez et al., "Reward"):

``R = 0.01 + 0.25·e_xy + 0.25·e_z + 0.15·v + 0.2·θ − 0.02·‖a_t − a_{t−1}‖²``

============ ===================================================================== ========
key          unweighted term                                                       weight
============ ===================================================================== ========
survival     1                                                                     0.01
pos_xy       ``0.6·exp(−4·d_xy²) + 0.4·exp(−150·d_xy²)``, d_xy horizontal error, m  0.25
pos_z        ``0.6·exp(−4·d_z²) + 0.4·exp(−150·d_z²)``, d_z altitude error, m       0.25
velocity     ``exp(−1.5·‖v‖²)``, v world-frame linear velocity, m/s                0.15
geodesic     ``0.6·exp(−0.5·θ²) + 0.4·exp(−150·θ²)``, θ the attitude error, rad     0.2
smoothness   ``‖a_t − a_{t−1}‖²``                                                  −0.02
============ ===================================================================== ========

θ is the geodesic angle of the error quaternion ``q*⁻¹ ⊗ q``, ``θ = 2·atan2(‖q_vec‖, |q_w|)``:
taking ``|q_w|`` picks the shorter of the two rotations ``q`` and ``−q`` describe, so
θ ∈ [0, π] (:func:`protocol.frames.quat_geodesic_angle_rad`). Inputs are numpy arrays (torch
tensors are converted with ``np.asarray``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from protocol.frames import quat_geodesic_angle_rad

FloatArray = npt.NDArray[np.float64]

REWARD_WEIGHTS: dict[str, float] = {
    "survival": 0.01,
    "pos_xy": 0.25,
    "pos_z": 0.25,
    "velocity": 0.15,
    "geodesic": 0.2,
    "smoothness": -0.02,
}
"""Weight of each named term; the reward is ``Σ weight·term`` (the paper's coefficients)."""

WIDE_WEIGHT = 0.6
"""Share of the wide exponential in the dual-bandwidth terms."""
NARROW_WEIGHT = 0.4
"""Share of the narrow (150-bandwidth) exponential in the dual-bandwidth terms."""
POS_WIDE_GAIN_PER_M2 = 4.0
"""Bandwidth of the wide position exponential, 1/m²."""
NARROW_GAIN = 150.0
"""Bandwidth of the narrow exponentials, 1/m² (position) or 1/rad² (attitude)."""
ATT_WIDE_GAIN_PER_RAD2 = 0.5
"""Bandwidth of the wide attitude exponential, 1/rad²."""
VEL_GAIN_S2_PER_M2 = 1.5
"""Bandwidth of the velocity exponential, s²/m²."""


def _arr(x: npt.ArrayLike, size: int, name: str) -> FloatArray:
    if hasattr(x, "detach"):  # a torch tensor
        x = x.detach().cpu().numpy()
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != size:
        raise ValueError(f"{name} must have shape (N, {size}), got {a.shape}")
    return a


def _dual_bandwidth(err_sq: FloatArray, wide_gain: float) -> FloatArray:
    return WIDE_WEIGHT * np.exp(-wide_gain * err_sq) + NARROW_WEIGHT * np.exp(
        -NARROW_GAIN * err_sq
    )


def reward_terms(  # noqa: PLR0917 - the positional signature is issue 4's contract
    pos_world_m: npt.ArrayLike,
    vel_world_m_s: npt.ArrayLike,
    quat_world_xyzw: npt.ArrayLike,
    target_pos_world_m: npt.ArrayLike,
    target_quat_world_xyzw: npt.ArrayLike,
    action: npt.ArrayLike,
    last_action: npt.ArrayLike,
    *,
    target_vel_world_m_s: npt.ArrayLike | None = None,
) -> dict[str, FloatArray]:
    """The unweighted terms of the paper's reward for a batch of N vehicles (world frame).

    Args:
        pos_world_m: (N, 3) position, world ENU, m.
        vel_world_m_s: (N, 3) linear velocity, world ENU, m/s.
        quat_world_xyzw: (N, 4) attitude, body FLU → world ENU, order (x, y, z, w).
        target_pos_world_m: (N, 3) target position, world ENU, m.
        target_quat_world_xyzw: (N, 4) target attitude, order (x, y, z, w).
        action: (N, 4) this step's action a_t.
        last_action: (N, 4) the previous action a_{t−1}.
        target_vel_world_m_s: (N, 3) the reference velocity v* of a moving reference (the
            tracking task): the velocity term then takes ``v − v*``; None: zero (the paper).

    Returns:
        ``survival``, ``pos_xy``, ``pos_z``, ``velocity``, ``geodesic``, ``smoothness``: each
        (N,) float64, unweighted (see :data:`REWARD_WEIGHTS` for the weights).
    """
    p = _arr(pos_world_m, 3, "pos_world_m")
    v = _arr(vel_world_m_s, 3, "vel_world_m_s")
    p_t = _arr(target_pos_world_m, 3, "target_pos_world_m")
    a = _arr(action, 4, "action")
    a_last = _arr(last_action, 4, "last_action")
    if target_vel_world_m_s is not None:
        v = v - _arr(target_vel_world_m_s, 3, "target_vel_world_m_s")
    err = p - p_t
    d_xy_sq = err[:, 0] ** 2 + err[:, 1] ** 2
    d_z_sq = err[:, 2] ** 2
    theta = np.asarray(quat_geodesic_angle_rad(_arr(quat_world_xyzw, 4, "quat_world_xyzw"),
                                               _arr(target_quat_world_xyzw, 4,
                                                    "target_quat_world_xyzw")))
    return {
        "survival": np.ones(p.shape[0]),
        "pos_xy": _dual_bandwidth(d_xy_sq, POS_WIDE_GAIN_PER_M2),
        "pos_z": _dual_bandwidth(d_z_sq, POS_WIDE_GAIN_PER_M2),
        "velocity": np.exp(-VEL_GAIN_S2_PER_M2 * np.sum(v * v, axis=1)),
        "geodesic": _dual_bandwidth(theta * theta, ATT_WIDE_GAIN_PER_RAD2),
        "smoothness": np.sum((a - a_last) ** 2, axis=1),
    }


def weighted_sum(terms: dict[str, FloatArray]) -> FloatArray:
    """``Σ REWARD_WEIGHTS[k]·terms[k]`` over the six named terms, shape (N,)."""
    total = np.zeros_like(terms["survival"])
    for key, weight in REWARD_WEIGHTS.items():
        total += weight * terms[key]
    return total


def reward(  # noqa: PLR0917 - the positional signature is issue 4's contract
    pos_world_m: npt.ArrayLike,
    vel_world_m_s: npt.ArrayLike,
    quat_world_xyzw: npt.ArrayLike,
    target_pos_world_m: npt.ArrayLike,
    target_quat_world_xyzw: npt.ArrayLike,
    action: npt.ArrayLike,
    last_action: npt.ArrayLike,
) -> FloatArray:
    """The paper's reward for a batch of N vehicles: the weighted sum of :func:`reward_terms`.

    Args:
        pos_world_m: (N, 3) position, world ENU, m.
        vel_world_m_s: (N, 3) linear velocity, world ENU, m/s.
        quat_world_xyzw: (N, 4) attitude, order (x, y, z, w).
        target_pos_world_m: (N, 3) target position, world ENU, m.
        target_quat_world_xyzw: (N, 4) target attitude, order (x, y, z, w).
        action: (N, 4) a_t.
        last_action: (N, 4) a_{t−1}.

    Returns:
        (N,) float64; 1.01 at most (perfect hover, no action change).
    """
    return weighted_sum(
        reward_terms(pos_world_m, vel_world_m_s, quat_world_xyzw, target_pos_world_m,
                     target_quat_world_xyzw, action, last_action)
    )
