"""ENU/FLU ↔ NED/FRD frame conversions and the small quaternion algebra the stack shares.

Conventions (see ``reference/mavlink.md`` §1.7 and DESIGN.md "Frames and units"):

- Inside canopy the world frame is ENU (x east, y north, z up) and the body frame FLU
  (x forward, y left, z up). Quaternions are body-to-world, ordered **(x, y, z, w)** as
  PyBullet returns them. Every function that takes or returns a quaternion names its order
  (``_xyzw`` / ``_wxyz``) and its frames.
- MAVLink is NED (x north, y east, z down) / FRD (x forward, y right, z down); its
  quaternions (``ATTITUDE_QUATERNION``) are body-to-world ordered **(w, x, y, z)**.
- Positions and velocities: ``(n, e, d) = (y_enu, x_enu, -z_enu)``; the inverse is the same swap.
- Body vectors (rates, specific force): ``(x, y, z)_frd = (x, -y, -z)_flu``.
- Yaw: ``yaw_ned = π/2 − yaw_enu``, wrapped to (−π, π].
- Euler angles (intrinsic Z-Y-X: yaw, then pitch, then roll): ``roll_frd = roll_flu``,
  ``pitch_frd = −pitch_flu``, ``yaw_ned = π/2 − yaw_enu``.
- Quaternions: ``q_ned_frd = q_(ENU→NED) ⊗ q_enu_flu ⊗ q_(FLU→FRD)`` with ``q_(ENU→NED)``
  a rotation of π about (1, 1, 0)/√2 and ``q_(FLU→FRD)`` a rotation of π about x.

The array functions accept a single vector (shape ``(3,)`` / ``(4,)``) or a batch with any
leading axes (``(..., 3)`` / ``(..., 4)``) and return float64 arrays of the same shape.
Angle functions accept floats or arrays. Nothing here imports the rest of the project.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike

_SQRT_HALF = math.sqrt(0.5)

Q_ENU_TO_NED_WXYZ: tuple[float, float, float, float] = (0.0, _SQRT_HALF, _SQRT_HALF, 0.0)
"""Rotation taking ENU coordinates to NED coordinates: π about (1, 1, 0)/√2, order (w, x, y, z)."""

Q_FLU_TO_FRD_WXYZ: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.0)
"""Rotation between body FLU and body FRD: π about x, order (w, x, y, z) (self-inverse)."""


def _vec(v: ArrayLike, size: int) -> FloatArray:
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape[-1:] != (size,):
        raise ValueError(f"expected a last axis of size {size}, got shape {arr.shape}")
    return arr


# --------------------------------------------------------------------------- angles


def wrap_angle_rad(angle_rad: ArrayLike) -> FloatArray | float:
    """Wrap an angle to the half-open interval (−π, π].

    Args:
        angle_rad: Angle(s), rad.

    Returns:
        The equivalent angle(s) in (−π, π], rad; a float for a scalar input.
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    wrapped = a - 2.0 * np.pi * np.ceil((a - np.pi) / (2.0 * np.pi))
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def wrap_angle_rad_scalar(angle_rad: float) -> float:
    """Scalar twin of :func:`wrap_angle_rad` for hot paths: a float in (−π, π], rad."""
    return angle_rad - 2.0 * math.pi * math.ceil((angle_rad - math.pi) / (2.0 * math.pi))


def wrap_angle_deg(angle_deg: ArrayLike) -> FloatArray | float:
    """Wrap an angle in degrees to (−180, 180], the same convention as :func:`wrap_angle_rad`."""
    a = np.asarray(angle_deg, dtype=np.float64)
    wrapped = a - 360.0 * np.ceil((a - 180.0) / 360.0)
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def yaw_enu_to_ned_rad(yaw_enu_rad: ArrayLike) -> FloatArray | float:
    """ENU yaw (counter-clockwise from East) → NED yaw (clockwise from North), in (−π, π].

    Args:
        yaw_enu_rad: Yaw in the ENU world frame, rad.

    Returns:
        ``π/2 − yaw_enu`` wrapped to (−π, π], rad.
    """
    return wrap_angle_rad(np.pi / 2.0 - np.asarray(yaw_enu_rad, dtype=np.float64))


def yaw_ned_to_enu_rad(yaw_ned_rad: ArrayLike) -> FloatArray | float:
    """NED yaw (clockwise from North) → ENU yaw (counter-clockwise from East), in (−π, π].

    Args:
        yaw_ned_rad: Yaw in the NED world frame, rad.

    Returns:
        ``π/2 − yaw_ned`` wrapped to (−π, π], rad (the map is its own inverse).
    """
    return wrap_angle_rad(np.pi / 2.0 - np.asarray(yaw_ned_rad, dtype=np.float64))


# --------------------------------------------------------------------------- vectors


def enu_to_ned(vec_enu: ArrayLike) -> FloatArray:
    """A world vector (position m, velocity m/s, acceleration m/s²) from ENU to NED.

    Args:
        vec_enu: (..., 3) ``(east, north, up)``.

    Returns:
        (..., 3) ``(north, east, down) = (y, x, −z)``.
    """
    v = _vec(vec_enu, 3)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(vec_ned: ArrayLike) -> FloatArray:
    """A world vector (position m, velocity m/s, acceleration m/s²) from NED to ENU.

    Args:
        vec_ned: (..., 3) ``(north, east, down)``.

    Returns:
        (..., 3) ``(east, north, up) = (e, n, −d)``.
    """
    v = _vec(vec_ned, 3)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def flu_to_frd(vec_flu: ArrayLike) -> FloatArray:
    """A body vector (body rates rad/s, specific force m/s², ...) from FLU to FRD.

    Args:
        vec_flu: (..., 3) in body FLU.

    Returns:
        (..., 3) in body FRD: ``(x, −y, −z)``; e.g. ``(p, q, r)_frd = (p, −q, −r)_flu``.
    """
    v = _vec(vec_flu, 3)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def frd_to_flu(vec_frd: ArrayLike) -> FloatArray:
    """A body vector from FRD to FLU: ``(x, −y, −z)`` (the map is its own inverse).

    Args:
        vec_frd: (..., 3) in body FRD.

    Returns:
        (..., 3) in body FLU.
    """
    return flu_to_frd(vec_frd)


# --------------------------------------------------------------------------- Euler angles


def euler_enu_flu_to_ned_frd_rad(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float]:
    """Z-Y-X Euler angles of a FLU body in ENU → those of the FRD body in NED.

    Args:
        roll_rad: Roll of body FLU w.r.t. ENU, rad.
        pitch_rad: Pitch of body FLU w.r.t. ENU, rad.
        yaw_rad: Yaw (ENU, counter-clockwise from East), rad.

    Returns:
        ``(roll, −pitch, π/2 − yaw)`` of body FRD w.r.t. NED, rad, yaw wrapped to (−π, π].
    """
    return (float(roll_rad), float(-pitch_rad), float(yaw_enu_to_ned_rad(yaw_rad)))


def euler_ned_frd_to_enu_flu_rad(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float]:
    """Z-Y-X Euler angles of a FRD body in NED → those of the FLU body in ENU.

    Args:
        roll_rad: Roll of body FRD w.r.t. NED, rad.
        pitch_rad: Pitch of body FRD w.r.t. NED, rad.
        yaw_rad: Yaw (NED, clockwise from North), rad.

    Returns:
        ``(roll, −pitch, π/2 − yaw)`` of body FLU w.r.t. ENU, rad, yaw wrapped to (−π, π].
    """
    return (float(roll_rad), float(-pitch_rad), float(yaw_ned_to_enu_rad(yaw_rad)))


# --------------------------------------------------------------------------- quaternions


def quat_xyzw_to_wxyz(q_xyzw: ArrayLike) -> FloatArray:
    """Reorder a quaternion (..., 4) from (x, y, z, w) to (w, x, y, z); no frame change."""
    q = _vec(q_xyzw, 4)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def quat_wxyz_to_xyzw(q_wxyz: ArrayLike) -> FloatArray:
    """Reorder a quaternion (..., 4) from (w, x, y, z) to (x, y, z, w); no frame change."""
    q = _vec(q_wxyz, 4)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_multiply_xyzw(a_xyzw: ArrayLike, b_xyzw: ArrayLike) -> FloatArray:
    """Hamilton product ``a ⊗ b`` of quaternions ordered (x, y, z, w), broadcast over batches.

    With body-to-world quaternions, ``q_world_from_c = q_world_from_b ⊗ q_b_from_c``.

    Args:
        a_xyzw: (..., 4) left factor.
        b_xyzw: (..., 4) right factor.

    Returns:
        (..., 4) the product, order (x, y, z, w).
    """
    a = _vec(a_xyzw, 4)
    b = _vec(b_xyzw, 4)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_multiply_wxyz(a_wxyz: ArrayLike, b_wxyz: ArrayLike) -> FloatArray:
    """Hamilton product ``a ⊗ b`` of quaternions ordered (w, x, y, z), broadcast over batches."""
    return quat_xyzw_to_wxyz(
        quat_multiply_xyzw(quat_wxyz_to_xyzw(a_wxyz), quat_wxyz_to_xyzw(b_wxyz))
    )


def quat_conjugate_xyzw(q_xyzw: ArrayLike) -> FloatArray:
    """Conjugate (the inverse of a unit quaternion), order (x, y, z, w), shape (..., 4)."""
    q = _vec(q_xyzw, 4)
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_normalize_xyzw(q_xyzw: ArrayLike) -> FloatArray:
    """Scale quaternion(s) (..., 4) to unit norm; raises ValueError on a zero or non-finite one."""
    q = _vec(q_xyzw, 4)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm < 1e-12):
        raise ValueError("cannot normalise a zero or non-finite quaternion")
    return q / norm


def quat_canonical_xyzw(q_xyzw: ArrayLike) -> FloatArray:
    """The representative with w ≥ 0 of ±q (both are the same rotation), order (x, y, z, w)."""
    q = _vec(q_xyzw, 4)
    sign = np.where(q[..., 3:4] < 0.0, -1.0, 1.0)
    return q * sign


def rotation_matrix_from_quat_xyzw(q_xyzw: ArrayLike) -> FloatArray:
    """Rotation matrix ``R`` with ``v_world = R @ v_body`` from body-to-world quaternion(s).

    Args:
        q_xyzw: (..., 4) unit quaternion(s), order (x, y, z, w).

    Returns:
        (..., 3, 3) rotation matrices.
    """
    q = _vec(q_xyzw, 4)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    # One stack of the 9 entries (nine nested stacks cost ~5x more for a single vehicle).
    entries = np.stack([
        1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
        2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
        2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy),
    ], axis=-1)
    return entries.reshape(*entries.shape[:-1], 3, 3)


def rotate_vector_xyzw(q_xyzw: ArrayLike, vec: ArrayLike) -> FloatArray:
    """Rotate vector(s) by quaternion(s): ``R(q) @ v`` (body → world for a body-to-world q)."""
    R = rotation_matrix_from_quat_xyzw(q_xyzw)
    return np.einsum("...ij,...j->...i", R, _vec(vec, 3))


def rotate_vector_inverse_xyzw(q_xyzw: ArrayLike, vec: ArrayLike) -> FloatArray:
    """Rotate vector(s) by the inverse: ``R(q)ᵀ @ v`` (world → body for a body-to-world q)."""
    R = rotation_matrix_from_quat_xyzw(q_xyzw)
    return np.einsum("...ji,...j->...i", R, _vec(vec, 3))


def quat_xyzw_from_euler_rad(
    roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike
) -> FloatArray:
    """Quaternion (x, y, z, w) of intrinsic Z-Y-X Euler angles: ``Rz(yaw)·Ry(pitch)·Rx(roll)``.

    Args:
        roll_rad: Rotation about body x, rad.
        pitch_rad: Rotation about body y, rad.
        yaw_rad: Rotation about world z, rad.

    Returns:
        (..., 4) unit quaternion(s), order (x, y, z, w), in the same frame pair as the angles.
    """
    hr = 0.5 * np.asarray(roll_rad, dtype=np.float64)
    hp = 0.5 * np.asarray(pitch_rad, dtype=np.float64)
    hy = 0.5 * np.asarray(yaw_rad, dtype=np.float64)
    cr, sr = np.cos(hr), np.sin(hr)
    cp, sp = np.cos(hp), np.sin(hp)
    cy, sy = np.cos(hy), np.sin(hy)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def quat_xyzw_from_yaw_rad(yaw_rad: ArrayLike) -> FloatArray:
    """Quaternion (x, y, z, w) of a pure rotation by ``yaw_rad`` about world z, shape (..., 4)."""
    h = 0.5 * np.asarray(yaw_rad, dtype=np.float64)
    zeros = np.zeros_like(h)
    return np.stack([zeros, zeros, np.sin(h), np.cos(h)], axis=-1)


def euler_rad_from_quat_xyzw(q_xyzw: ArrayLike) -> FloatArray:
    """Intrinsic Z-Y-X Euler angles (roll, pitch, yaw) of quaternion(s) ordered (x, y, z, w).

    Args:
        q_xyzw: (..., 4) unit quaternion(s).

    Returns:
        (..., 3) ``(roll, pitch, yaw)``, rad; pitch in [−π/2, π/2], roll and yaw in (−π, π].
    """
    q = _vec(q_xyzw, 4)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def yaw_rad_from_quat_xyzw(q_xyzw: ArrayLike) -> FloatArray | float:
    """The Z-Y-X yaw of quaternion(s) ordered (x, y, z, w), rad in (−π, π]."""
    yaw = euler_rad_from_quat_xyzw(q_xyzw)[..., 2]
    return wrap_angle_rad(yaw)


def quat_xyzw_enu_flu_to_wxyz_ned_frd(q_enu_flu_xyzw: ArrayLike) -> FloatArray:
    """Body-to-world attitude of a FLU body in ENU (x, y, z, w) → FRD body in NED (w, x, y, z).

    ``q_ned_frd = q_(ENU→NED) ⊗ q_enu_flu ⊗ q_(FLU→FRD)``; the result has w ≥ 0.

    Args:
        q_enu_flu_xyzw: (..., 4) internal attitude quaternion(s), order (x, y, z, w).

    Returns:
        (..., 4) MAVLink attitude quaternion(s) (``ATTITUDE_QUATERNION.q``), order (w, x, y, z).
    """
    q_wxyz = quat_xyzw_to_wxyz(q_enu_flu_xyzw)
    out = quat_multiply_wxyz(quat_multiply_wxyz(Q_ENU_TO_NED_WXYZ, q_wxyz), Q_FLU_TO_FRD_WXYZ)
    sign = np.where(out[..., 0:1] < 0.0, -1.0, 1.0)
    return out * sign


def quat_wxyz_ned_frd_to_xyzw_enu_flu(q_ned_frd_wxyz: ArrayLike) -> FloatArray:
    """Body-to-world attitude of a FRD body in NED (w, x, y, z) → FLU body in ENU (x, y, z, w).

    ``q_enu_flu = q_(NED→ENU) ⊗ q_ned_frd ⊗ q_(FRD→FLU)`` (both fixed rotations are
    half-turns, hence self-inverse up to sign); the result has w ≥ 0.

    Args:
        q_ned_frd_wxyz: (..., 4) MAVLink attitude quaternion(s), order (w, x, y, z).

    Returns:
        (..., 4) internal attitude quaternion(s), order (x, y, z, w).
    """
    q = _vec(q_ned_frd_wxyz, 4)
    out = quat_multiply_wxyz(quat_multiply_wxyz(Q_ENU_TO_NED_WXYZ, q), Q_FLU_TO_FRD_WXYZ)
    return quat_canonical_xyzw(quat_wxyz_to_xyzw(out))


# --------------------------------------------------------------------------- scalar twins
# One vehicle, one tick: plain-float versions of the functions above for the hot paths (the
# PyBullet step, the autopilot tick), where numpy's fixed per-call overhead on a 4-vector
# dominates; the tests assert each twin equals its array version.

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def quat_multiply_xyzw_scalar(a_xyzw: Sequence[float], b_xyzw: Sequence[float]) -> Quat:
    """Hamilton product ``a ⊗ b`` of two (x, y, z, w) quaternions given as floats."""
    ax, ay, az, aw = a_xyzw
    bx, by, bz, bw = b_xyzw
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_xyzw_from_yaw_rad_scalar(yaw_rad: float) -> Quat:
    """Level attitude rotated by ``yaw_rad`` about world z (counter-clockwise), (x, y, z, w)."""
    return (0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad))


def yaw_rad_from_quat_xyzw_scalar(q_xyzw: Sequence[float]) -> float:
    """The Z-Y-X yaw of one (x, y, z, w) quaternion, rad in (−π, π]."""
    x, y, z, w = q_xyzw
    return wrap_angle_rad_scalar(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def rotation_matrix_from_quat_xyzw_scalar(q_xyzw: Sequence[float]) -> FloatArray:
    """(3, 3) body-to-world rotation matrix of one (x, y, z, w) quaternion."""
    x, y, z, w = q_xyzw
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ])


def rotate_vector_inverse_xyzw_scalar(q_xyzw: Sequence[float], vec: Sequence[float]) -> Vec3:
    """``R(q)ᵀ @ v`` of one (x, y, z, w) quaternion and 3-vector (world → body), as floats."""
    x, y, z, w = q_xyzw
    vx, vy, vz = vec
    return (
        (1.0 - 2.0 * (y * y + z * z)) * vx + 2.0 * (x * y + z * w) * vy
        + 2.0 * (x * z - y * w) * vz,
        2.0 * (x * y - z * w) * vx + (1.0 - 2.0 * (x * x + z * z)) * vy
        + 2.0 * (y * z + x * w) * vz,
        2.0 * (x * z + y * w) * vx + 2.0 * (y * z - x * w) * vy
        + (1.0 - 2.0 * (x * x + y * y)) * vz,
    )


def body_z_axis_world_from_quat_xyzw_scalar(q_xyzw: Sequence[float]) -> Vec3:
    """The body +z axis in the world frame (third column of ``R(q)``: the thrust direction) of
    one (x, y, z, w) quaternion, as floats."""
    x, y, z, w = q_xyzw
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def quat_canonical_xyzw_scalar(q_xyzw: Sequence[float]) -> Quat:
    """The representative with w ≥ 0 of ±q for one (x, y, z, w) quaternion, as floats."""
    x, y, z, w = q_xyzw
    return (-x, -y, -z, -w) if w < 0.0 else (x, y, z, w)


def yaw_enu_to_ned_rad_scalar(yaw_enu_rad: float) -> float:
    """Scalar twin of :func:`yaw_enu_to_ned_rad`: ``π/2 − yaw_enu`` in (−π, π], rad."""
    return wrap_angle_rad_scalar(math.pi / 2.0 - yaw_enu_rad)


def enu_to_ned_scalar(vec_enu: Sequence[float]) -> Vec3:
    """Scalar twin of :func:`enu_to_ned` for one world vector: ``(y, x, −z)``."""
    x, y, z = vec_enu
    return (y, x, -z)


def flu_to_frd_scalar(vec_flu: Sequence[float]) -> Vec3:
    """Scalar twin of :func:`flu_to_frd` for one body vector: ``(x, −y, −z)``."""
    x, y, z = vec_flu
    return (x, -y, -z)


def euler_rad_from_quat_xyzw_scalar(q_xyzw: Sequence[float]) -> Vec3:
    """Scalar twin of :func:`euler_rad_from_quat_xyzw`: Z-Y-X (roll, pitch, yaw), rad."""
    x, y, z, w = q_xyzw
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(min(1.0, max(-1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


_Q_ENU_TO_NED_XYZW = (*Q_ENU_TO_NED_WXYZ[1:], Q_ENU_TO_NED_WXYZ[0])
_Q_FLU_TO_FRD_XYZW = (*Q_FLU_TO_FRD_WXYZ[1:], Q_FLU_TO_FRD_WXYZ[0])


def quat_xyzw_enu_flu_to_wxyz_ned_frd_scalar(q_enu_flu_xyzw: Sequence[float]) -> Quat:
    """Scalar twin of :func:`quat_xyzw_enu_flu_to_wxyz_ned_frd`: (w, x, y, z) with w ≥ 0."""
    x, y, z, w = quat_multiply_xyzw_scalar(
        quat_multiply_xyzw_scalar(_Q_ENU_TO_NED_XYZW, q_enu_flu_xyzw), _Q_FLU_TO_FRD_XYZW)
    return (-w, -x, -y, -z) if w < 0.0 else (w, x, y, z)


def quat_geodesic_angle_rad(a_xyzw: ArrayLike, b_xyzw: ArrayLike) -> FloatArray | float:
    """Angle of the rotation between two attitudes, the shorter way round, rad in [0, π].

    ``θ = 2·atan2(‖vec(q_err)‖, |w(q_err)|)`` with ``q_err = b⁻¹ ⊗ a`` — the same for q and −q,
    and the inputs need not be exactly unit length. Shapes (..., 4), broadcast.
    """
    err = quat_multiply_xyzw(quat_conjugate_xyzw(b_xyzw), a_xyzw)
    angle = 2.0 * np.arctan2(np.linalg.norm(err[..., :3], axis=-1), np.abs(err[..., 3]))
    return float(angle) if np.ndim(angle) == 0 else angle


def body_z_axis_world_from_quat_xyzw(q_xyzw: ArrayLike) -> FloatArray:
    """The body +z axis in the world frame (third column of ``R(q)``), shape (..., 3).

    Cheaper than the full matrix where only the thrust direction is needed (training).
    """
    q = _vec(q_xyzw, 4)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)], axis=-1
    )
