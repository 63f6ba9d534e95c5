"""The classical cascaded controller: the baseline the RL policy is compared with, and its fallback.

Cascade, once per 100 Hz tick (world ENU, body FLU throughout):

1. **Position PID → acceleration.**
   ``a = Kp·sat(p* − p) + Kd·(v* − v) + Ki·∫(p* − p) + a* + g·ẑ``, with the reference's
   velocity ``v*`` and acceleration ``a*`` feed-forward (zero when the reference has none).
   The position error fed to the P term is saturated (``pos_err_max_*``), which caps the
   approach speed at about ``Kp·e_max/Kd`` on large steps; the integral runs only while the
   error is not saturated (conditional integration) and its contribution is clamped
   (``pos_i_max_m_s2``). The vertical acceleration is kept within ``[acc_z_min, acc_z_max]``
   and the horizontal part within the tilt limit, so altitude has priority over position.
2. **Thrust vector → attitude.** Desired body z is ``a/|a|``; the desired attitude is the
   reference yaw followed by the tilt that takes ẑ to that axis. The collective thrust is
   ``m·a`` projected on the *current* body z (so a tilted vehicle does not lose height).
3. **Attitude P → body rates.** From the error quaternion ``q_des⁻¹ ⊗ q`` (w ≥ 0: the short
   way round), ``ω* = −K_att ⊙ 2·vec(q_err) + ψ̇*·Rᵀẑ`` (the reference's yaw-rate
   feed-forward, a rotation about world up, in body axes), limited per axis.
4. **Body-rate PI → torque.** ``τ = J·(K_ω ⊙ (ω* − ω) + K_i ∫…) + ω × Jω``.
5. **Mixer.** ``rpm² = M⁻¹ [T, τx, τy, τz]`` with :attr:`VehicleParams.inverse_mixer`. On
   saturation the yaw torque is scaled down first, then roll/pitch, so thrust and attitude
   keep priority; the result is clamped to [0, max_rpm].
6. **Motor-lag compensation.** The rotors follow their command through a first-order lag of
   ``motor_tau_s`` = 72 ms, far slower than the attitude loop wants. Knowing the measured
   rotor speed (``VehicleState.motor_rpm``, the ESC's rpm feedback), the controller commands
   ``rpm_cmd = rpm + G·(rpm_des − rpm)`` with ``G = (1 − e^(−dt/τ_eff)) / (1 − e^(−dt/τ))``,
   so the rotor reaches ``rpm_des`` as if its time constant were ``τ_eff``
   (``lag_comp_tau_s``, default 20 ms). Set ``lag_comp_tau_s ≥ motor_tau_s`` to turn it off.

The hot path uses scalar Python arithmetic, not numpy: for 3- and 4-vectors it is several
times faster (see the step-time benchmark in the tests). Gains live in :class:`PidGains`,
which also maps them to MAVLink parameter names (≤ 16 characters) for the autopilot.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields, replace

from onboard.controllers.base import MotorRpm, Reference
from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21, VehicleParams
from protocol.frames import quat_multiply_xyzw_scalar, quat_xyzw_from_yaw_rad_scalar
from protocol.messages import VehicleState

logger = logging.getLogger(__name__)

_PARAM_PREFIX = "CP_"


@dataclass(frozen=True, slots=True)
class PidGains:
    """Gains and limits of :class:`CascadedPidController` (SI units, per axis group).

    The position PID's defaults put the three closed-loop poles of each axis together
    (``s³ + Kd·s² + Kp·s + Ki = (s + ω)³``: ``Kd = 3ω, Kp = 3ω², Ki = ω³``) at ω = 2 rad/s
    horizontally and 2.5 rad/s vertically, below the attitude loop (10 rad/s) and the rate
    loop (30 rad/s), which the lag compensation makes reachable.

    Attributes:
        pos_kp_xy: Horizontal position gain, (m/s²)/m.
        pos_kp_z: Vertical position gain, (m/s²)/m.
        pos_ki_xy: Horizontal position integral gain, (m/s²)/(m·s).
        pos_ki_z: Vertical position integral gain, (m/s²)/(m·s).
        pos_kd_xy: Horizontal velocity (derivative) gain, (m/s²)/(m/s).
        pos_kd_z: Vertical velocity gain, (m/s²)/(m/s).
        pos_err_max_xy_m: Saturation of the horizontal position error in the P term, m.
        pos_err_max_z_m: Saturation of the vertical position error in the P term, m.
        pos_i_max_m_s2: Clamp on each axis' integral contribution, m/s².
        pos_i_zone_m: The integral runs only while the error (horizontal norm, or vertical)
            is below this, m, so transients do not wind it up.
        acc_z_min_m_s2: Least upward acceleration demand incl. gravity, m/s² (> 0 keeps the
            thrust axis defined).
        acc_z_max_m_s2: Largest upward acceleration demand incl. gravity, m/s².
        max_tilt_rad: Largest tilt of the demanded thrust axis from vertical, rad.
        att_kp_rp: Roll/pitch attitude gain, (rad/s)/rad.
        att_kp_yaw: Yaw attitude gain, (rad/s)/rad.
        rate_max_rp_rad_s: Limit of the demanded roll/pitch rate, rad/s.
        rate_max_yaw_rad_s: Limit of the demanded yaw rate, rad/s.
        rate_kp_rp: Roll/pitch rate gain, (rad/s²)/(rad/s).
        rate_kp_yaw: Yaw rate gain, (rad/s²)/(rad/s).
        rate_ki_rp: Roll/pitch rate integral gain, (rad/s²)/rad.
        rate_ki_yaw: Yaw rate integral gain, (rad/s²)/rad.
        rate_i_max_rad_s2: Clamp on each rate integral contribution, rad/s².
        lag_comp_tau_s: Effective rotor time constant the lag compensation aims at, s
            (≥ the motor's time constant: compensation off).
    """

    pos_kp_xy: float = 12.0
    pos_kp_z: float = 18.75
    pos_ki_xy: float = 8.0
    pos_ki_z: float = 15.0
    pos_kd_xy: float = 6.0
    pos_kd_z: float = 7.5
    pos_err_max_xy_m: float = 0.4
    pos_err_max_z_m: float = 0.25
    pos_i_max_m_s2: float = 2.0
    pos_i_zone_m: float = 0.1
    acc_z_min_m_s2: float = 3.0
    acc_z_max_m_s2: float = 18.0
    max_tilt_rad: float = 0.6
    att_kp_rp: float = 10.0
    att_kp_yaw: float = 4.0
    rate_max_rp_rad_s: float = 8.0
    rate_max_yaw_rad_s: float = 2.5
    rate_kp_rp: float = 30.0
    rate_kp_yaw: float = 12.0
    rate_ki_rp: float = 0.0
    rate_ki_yaw: float = 2.0
    rate_i_max_rad_s2: float = 20.0
    lag_comp_tau_s: float = 0.02

    def __post_init__(self) -> None:
        """Reject negative or non-finite gains, naming the field."""
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"PidGains.{f.name} must be finite and >= 0, got {value}")
        if self.acc_z_min_m_s2 <= 0.0 or self.lag_comp_tau_s <= 0.0:
            raise ValueError("PidGains.acc_z_min_m_s2 and lag_comp_tau_s must be > 0")

    def to_params(self) -> dict[str, float]:
        """The gains as MAVLink parameters: ``CP_<FIELD>`` upper-cased, at most 16 characters.

        Returns:
            Parameter id → value.
        """
        return {param_name(f.name): float(getattr(self, f.name)) for f in fields(self)}

    def with_params(self, params: dict[str, float]) -> PidGains:
        """A copy with the given MAVLink parameters applied (unknown ids raise KeyError).

        Args:
            params: Parameter id (as from :meth:`to_params`) → new value.

        Returns:
            The new gains (validated).
        """
        by_param = {param_name(f.name): f.name for f in fields(self)}
        changes = {by_param[k]: float(v) for k, v in params.items()}
        return replace(self, **changes)


_PARAM_ABBREV = {
    "rate_": "R",
    "pos_": "P",
    "att_": "A",
    "_max": "MX",
    "_err": "E",
    "_m_s2": "",
    "_rad_s2": "",
    "_rad_s": "",
    "_rad": "",
    "_m": "",
    "acc_": "AC",
    "lag_comp_tau_s": "LAGTAU",
    "max_tilt": "TILT",
}


def param_name(field_name: str) -> str:
    """The MAVLink parameter id of a :class:`PidGains` field (≤ 16 characters).

    Args:
        field_name: A field of :class:`PidGains`, e.g. ``pos_kp_xy``.

    Returns:
        e.g. ``CP_PKP_XY``.
    """
    name = field_name
    for long, short in _PARAM_ABBREV.items():
        name = name.replace(long, short)
    name = (_PARAM_PREFIX + name).upper()
    if len(name) > 16:  # pragma: no cover - guarded by a test over all fields
        raise ValueError(f"parameter id {name!r} is longer than 16 characters")
    return name


def _clamp(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


class CascadedPidController:
    """Position PID → attitude P → body-rate PI → mixer → rpm, with motor-lag compensation.

    Args:
        gains: Gains and limits (defaults tuned for the Crazyflie 2.1 of :mod:`protocol.airframe`).
        params: Vehicle parameters (mass, inertia, mixer, motor range and lag).
        control_dt_s: Nominal control period, s (used for the first tick and the lag model).
    """

    name = "pid"

    def __init__(
        self,
        gains: PidGains | None = None,
        params: VehicleParams = CRAZYFLIE_21,
        control_dt_s: float = CONTROL_DT_S,
    ) -> None:
        self.params = params
        self.control_dt_s = control_dt_s
        self._inv_mixer = tuple(tuple(float(v) for v in row) for row in params.inverse_mixer)
        self._max_rpm2 = params.max_rpm**2
        self._inertia = params.inertia_kg_m2
        self.gains = gains if gains is not None else PidGains()
        self.reset()

    @property
    def gains(self) -> PidGains:
        """The active gains."""
        return self._gains

    @gains.setter
    def gains(self, gains: PidGains) -> None:
        self._gains = gains
        tau_m = self.params.motor_tau_s
        dt = self.control_dt_s
        if tau_m <= 0.0 or gains.lag_comp_tau_s >= tau_m:
            self._lag_gain = 1.0
        else:
            self._lag_gain = (1.0 - math.exp(-dt / gains.lag_comp_tau_s)) / (
                1.0 - math.exp(-dt / tau_m)
            )

    def reset(self) -> None:
        """Zero the integrators and forget the last tick's time."""
        self._pos_i = [0.0, 0.0, 0.0]
        self._rate_i = [0.0, 0.0, 0.0]
        self._last_t_s: float | None = None

    def _dt(self, t_sim_s: float) -> float:
        last = self._last_t_s
        self._last_t_s = t_sim_s
        if last is None:
            return self.control_dt_s
        dt = t_sim_s - last
        if dt < 0.0:
            logger.info("sim time went back (%.3f → %.3f s): integrators reset", last, t_sim_s)
            self._pos_i = [0.0, 0.0, 0.0]
            self._rate_i = [0.0, 0.0, 0.0]
            return self.control_dt_s
        return min(dt, 5.0 * self.control_dt_s)

    def compute(self, state: VehicleState, reference: Reference, t_sim_s: float) -> MotorRpm:
        """One control tick: state and pose reference → commanded rpm of motors 0..3.

        Args:
            state: Vehicle state (world ENU, body FLU, measured rotor speeds).
            reference: Pose reference (and optional velocity, acceleration and yaw-rate
                feed-forward; None: none).
            t_sim_s: Sim time of this tick, s.

        Returns:
            Commanded motor speeds in [0, max_rpm], rpm.
        """
        g = self._gains
        p = self.params
        dt = self._dt(t_sim_s)
        grav = p.gravity_m_s2

        # ---- 1. position PID → acceleration demand (world ENU)
        px, py, pz = state.pos_world_m
        vx, vy, vz = state.vel_world_m_s
        rx, ry, rz = reference.pos_world_m
        fx, fy, fz = reference.vel_world_m_s or (0.0, 0.0, 0.0)
        ex, ey, ez = rx - px, ry - py, rz - pz
        exy = math.hypot(ex, ey)
        sat_xy = exy > g.pos_err_max_xy_m
        scale = g.pos_err_max_xy_m / exy if sat_xy else 1.0
        ezs = _clamp(ez, -g.pos_err_max_z_m, g.pos_err_max_z_m)
        i = self._pos_i
        imax = g.pos_i_max_m_s2
        zone = g.pos_i_zone_m
        if exy < zone and g.pos_ki_xy > 0.0:
            lim = imax / g.pos_ki_xy
            i[0] = _clamp(i[0] + ex * dt, -lim, lim)
            i[1] = _clamp(i[1] + ey * dt, -lim, lim)
        if abs(ez) < zone and g.pos_ki_z > 0.0:
            lim = imax / g.pos_ki_z
            i[2] = _clamp(i[2] + ez * dt, -lim, lim)
        ax = g.pos_kp_xy * ex * scale + g.pos_kd_xy * (fx - vx) + g.pos_ki_xy * i[0]
        ay = g.pos_kp_xy * ey * scale + g.pos_kd_xy * (fy - vy) + g.pos_ki_xy * i[1]
        az = g.pos_kp_z * ezs + g.pos_kd_z * (fz - vz) + g.pos_ki_z * i[2] + grav
        acc_ff = reference.acc_world_m_s2
        if acc_ff is not None:
            ax, ay, az = ax + acc_ff[0], ay + acc_ff[1], az + acc_ff[2]
        az = _clamp(az, g.acc_z_min_m_s2, g.acc_z_max_m_s2)
        axy = math.hypot(ax, ay)
        axy_max = az * math.tan(g.max_tilt_rad)
        if axy > axy_max:
            ax *= axy_max / axy
            ay *= axy_max / axy

        # ---- 2. thrust vector → desired attitude and collective thrust
        qx, qy, qz, qw = state.quat_world_xyzw
        # current body z in world: third column of R(q)
        bzx = 2.0 * (qx * qz + qw * qy)
        bzy = 2.0 * (qy * qz - qw * qx)
        bzz = 1.0 - 2.0 * (qx * qx + qy * qy)
        thrust_n = p.mass_kg * (ax * bzx + ay * bzy + az * bzz)
        thrust_n = _clamp(thrust_n, 0.0, 0.95 * p.thrust_to_weight * p.weight_n)
        an = math.sqrt(ax * ax + ay * ay + az * az)
        ux, uy, uz = ax / an, ay / an, az / an
        yaw = reference.yaw_enu_rad
        cy, sy = math.cos(yaw), math.sin(yaw)
        # desired thrust axis in the reference-yaw frame, and the tilt taking ẑ onto it
        tx = cy * ux + sy * uy
        ty = -sy * ux + cy * uy
        tz = uz
        tn = math.sqrt(ty * ty + tx * tx + (1.0 + tz) ** 2)
        q_tilt = (-ty / tn, tx / tn, 0.0, (1.0 + tz) / tn)
        dx, dy, dz, dw = quat_multiply_xyzw_scalar(quat_xyzw_from_yaw_rad_scalar(yaw), q_tilt)

        # ---- 3. attitude P: q_err = q_des⁻¹ ⊗ q, short way round
        e_x, e_y, e_z, e_w = quat_multiply_xyzw_scalar((-dx, -dy, -dz, dw), state.quat_world_xyzw)
        if e_w < 0.0:
            e_x, e_y, e_z = -e_x, -e_y, -e_z
        rmax, ymax = g.rate_max_rp_rad_s, g.rate_max_yaw_rad_s
        wdx, wdy = -2.0 * g.att_kp_rp * e_x, -2.0 * g.att_kp_rp * e_y
        wdz = -2.0 * g.att_kp_yaw * e_z
        yaw_rate_ff = reference.yaw_rate_enu_rad_s
        if yaw_rate_ff is not None:
            # world-up rotation in body axes: the third row of R(q), i.e. Rᵀẑ
            wdx += yaw_rate_ff * 2.0 * (qx * qz - qw * qy)
            wdy += yaw_rate_ff * 2.0 * (qy * qz + qw * qx)
            wdz += yaw_rate_ff * bzz
        wdx = _clamp(wdx, -rmax, rmax)
        wdy = _clamp(wdy, -rmax, rmax)
        wdz = _clamp(wdz, -ymax, ymax)

        # ---- 4. body-rate PI → torque
        wx, wy, wz = state.omega_body_rad_s
        ri = self._rate_i
        kis = (g.rate_ki_rp, g.rate_ki_rp, g.rate_ki_yaw)
        errs = (wdx - wx, wdy - wy, wdz - wz)
        for k in range(3):
            if kis[k] > 0.0:
                lim = g.rate_i_max_rad_s2 / kis[k]
                ri[k] = _clamp(ri[k] + errs[k] * dt, -lim, lim)
        alx = g.rate_kp_rp * errs[0] + kis[0] * ri[0]
        aly = g.rate_kp_rp * errs[1] + kis[1] * ri[1]
        alz = g.rate_kp_yaw * errs[2] + kis[2] * ri[2]
        jx, jy, jz = self._inertia
        taux = jx * alx + (wy * jz * wz - wz * jy * wy)
        tauy = jy * aly + (wz * jx * wx - wx * jz * wz)
        tauz = jz * alz + (wx * jy * wy - wy * jx * wx)

        # ---- 5. mixer with yaw-first desaturation
        rpm2 = self._mix(thrust_n, taux, tauy, tauz)

        # ---- 6. motor-lag compensation on the measured rotor speeds
        top = p.max_rpm
        gain = self._lag_gain
        out = []
        for k in range(4):
            desired = math.sqrt(rpm2[k])
            measured = state.motor_rpm[k]
            cmd = measured + gain * (desired - measured) if math.isfinite(measured) else desired
            out.append(_clamp(cmd, 0.0, top))
        return (out[0], out[1], out[2], out[3])

    def _mix(self, thrust_n: float, taux: float, tauy: float, tauz: float) -> list[float]:
        """rpm² per motor, scaling yaw torque then roll/pitch torque down to stay in range."""
        m = self._inv_mixer
        top2 = self._max_rpm2
        base = [m[k][0] * thrust_n for k in range(4)]
        rp = [m[k][1] * taux + m[k][2] * tauy for k in range(4)]
        yw = [m[k][3] * tauz for k in range(4)]
        s_rp = _fit_scale(base, rp, top2)
        with_rp = [base[k] + s_rp * rp[k] for k in range(4)]
        s_y = _fit_scale(with_rp, yw, top2)
        return [_clamp(with_rp[k] + s_y * yw[k], 0.0, top2) for k in range(4)]


def _fit_scale(base: list[float], delta: list[float], top: float) -> float:
    """Largest s in [0, 1] with 0 ≤ base + s·delta ≤ top for every entry (0 if base is out)."""
    s = 1.0
    for b, d in zip(base, delta, strict=True):
        if d > 0.0 and b + d > top:
            s = min(s, max(0.0, (top - b) / d))
        elif d < 0.0 and b + d < 0.0:
            s = min(s, max(0.0, -b / d))
    return s
