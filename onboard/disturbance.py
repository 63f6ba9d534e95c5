"""Horizontal acceleration disturbance observer for the RL controller (pure core).

What pushes the vehicle that its own thrust does not explain — wind, gusts, drag, a model
error — is estimated from what the autopilot already has each tick: the measured velocity
(odometry, world ENU), the attitude, and the rotor speeds it commanded. Per control tick
``k`` (dt = :data:`protocol.airframe.CONTROL_DT_S`):

- the model's acceleration over the last tick, from the previous attitude ``q`` and the
  modelled rotor speeds ``ω`` over that tick (a first-order lag of the commands with the
  airframe's ``motor_tau_s``, exactly discretised; the mean of the tick's start and end):
  ``a_model = R(q)·(0, 0, kf·Σω²/m) − (0, 0, g)``;
- the measured one ``a_meas = (v_k − v_{k−1}) / dt``;
- the estimate ``d ← d + (dt/T)·(a_meas − a_model − d)``, a first-order low-pass with
  T = :data:`DOB_FILTER_TAU_S` (each horizontal component clamped to ±
  :data:`DOB_LIMIT_M_S2`).

Only the horizontal components are estimated: before lift-off and on landing the ground's
reaction force would read as a vertical disturbance of up to g, and the vertical model error of
an off-nominal airframe (mass, kf) is a steady offset that the controller's integrator already
removes. The RL controller hands the policy the reference acceleration ``a* − d`` (its
``track`` observation's acceleration lead, :data:`onboard.observation.TRACK_ACC_LEAD_S`): the
vehicle is asked to accelerate against what pushes it, the classic disturbance-observer
feed-forward. The gain is 1, the model's own (README, "Disturbance feed-forward", has what it
does and what it costs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from protocol.airframe import CONTROL_DT_S, VehicleParams
from protocol.frames import body_z_axis_world_from_quat_xyzw_scalar

DOB_FILTER_TAU_S = 0.2
"""Time constant of the estimate's low-pass filter, s (the breeze's gusts have 2 s)."""
DOB_LIMIT_M_S2 = 2.0
"""Clamp of each horizontal component of the estimate, m/s² (~0.2 g; a collision or a
touch-down must not become a large feed-forward)."""


class DisturbanceObserver:
    """The estimate of one vehicle; :meth:`update` once per tick, then :meth:`commanded`.

    Args:
        params: The airframe's nominal parameters (the model: kf, mass, motor lag, g).
        filter_tau_s: T of the low-pass, s (> 0).
        dt_s: The control period, s.
    """

    def __init__(self, params: VehicleParams, filter_tau_s: float = DOB_FILTER_TAU_S,
                 dt_s: float = CONTROL_DT_S) -> None:
        if not (math.isfinite(filter_tau_s) and filter_tau_s > 0.0):
            raise ValueError(f"filter_tau_s must be finite and > 0, got {filter_tau_s}")
        self.params = params
        self.dt_s = float(dt_s)
        self._alpha = min(1.0, self.dt_s / filter_tau_s)
        self._motor_alpha = (1.0 if params.motor_tau_s == 0.0
                             else 1.0 - math.exp(-self.dt_s / params.motor_tau_s))
        self.reset()

    def reset(self) -> None:
        """Forget everything: the estimate is zero until two ticks have been seen."""
        self.estimate_m_s2: tuple[float, float] = (0.0, 0.0)  # world ENU x, y
        self._prev_t_s: float | None = None
        self._prev_vel: tuple[float, float, float] | None = None
        self._prev_quat: tuple[float, float, float, float] | None = None
        self._rotor_rpm: tuple[float, float, float, float] | None = None  # over the tick
        self._rotor_end_rpm: tuple[float, float, float, float] | None = None  # at its end

    def update(self, t_s: float, vel_world_m_s: Sequence[float],
               quat_world_xyzw: Sequence[float]) -> tuple[float, float]:
        """Take this tick's time (s), measured velocity (world ENU, m/s) and attitude (body
        FLU → world ENU, x y z w); return the horizontal estimate, world ENU m/s².

        Only a tick one control period after the last one updates the estimate (a gap — ticks
        flown by another controller — starts the differences afresh, keeping the estimate). A
        non-finite measurement leaves the estimate as it was and is not remembered."""
        vx, vy, vz = vel_world_m_s
        qx, qy, qz, qw = quat_world_xyzw
        if not all(math.isfinite(c) for c in (t_s, vx, vy, vz, qx, qy, qz, qw)):
            return self.estimate_m_s2
        prev_vel, prev_quat, rotor = self._prev_vel, self._prev_quat, self._rotor_rpm
        consecutive = (self._prev_t_s is not None
                       and abs(t_s - self._prev_t_s - self.dt_s) < 0.5 * self.dt_s)
        if consecutive and prev_vel is not None and prev_quat is not None and rotor is not None:
            p = self.params
            thrust_m_s2 = p.kf_n_per_rpm2 * (rotor[0] * rotor[0] + rotor[1] * rotor[1]
                                             + rotor[2] * rotor[2] + rotor[3] * rotor[3]
                                             ) / p.mass_kg
            zx, zy, _ = body_z_axis_world_from_quat_xyzw_scalar(prev_quat)
            dx = (vx - prev_vel[0]) / self.dt_s - thrust_m_s2 * zx
            dy = (vy - prev_vel[1]) / self.dt_s - thrust_m_s2 * zy
            ex, ey = self.estimate_m_s2
            a, lim = self._alpha, DOB_LIMIT_M_S2
            self.estimate_m_s2 = (min(max(ex + a * (dx - ex), -lim), lim),
                                  min(max(ey + a * (dy - ey), -lim), lim))
        elif not consecutive:  # the rotors' model restarts at the next command too
            self._rotor_rpm = self._rotor_end_rpm = None
        self._prev_t_s = t_s
        self._prev_vel = (vx, vy, vz)
        self._prev_quat = (qx, qy, qz, qw)
        return self.estimate_m_s2

    def commanded(self, motor_rpm: Sequence[float]) -> None:
        """Take the rotor speeds commanded this tick, rpm (motors 0..3): they drive the model
        over the next tick. Non-finite commands are not modelled (the rotors keep their
        modelled speed)."""
        if not all(math.isfinite(r) for r in motor_rpm):
            return
        start = self._rotor_end_rpm
        if start is None:  # nothing modelled yet: the rotors at the first command
            start = (float(motor_rpm[0]), float(motor_rpm[1]), float(motor_rpm[2]),
                     float(motor_rpm[3]))
        b = self._motor_alpha
        end = (start[0] + b * (motor_rpm[0] - start[0]), start[1] + b * (motor_rpm[1] - start[1]),
               start[2] + b * (motor_rpm[2] - start[2]), start[3] + b * (motor_rpm[3] - start[3]))
        self._rotor_end_rpm = end
        # the tick's rotor speed: the mean of its start and end (the lag's trapezoid)
        self._rotor_rpm = (0.5 * (start[0] + end[0]), 0.5 * (start[1] + end[1]),
                           0.5 * (start[2] + end[2]), 0.5 * (start[3] + end[3]))
