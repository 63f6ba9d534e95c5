"""Batched quadrotor dynamics matching the PyBullet vehicle, and the vector training environment.

:class:`BatchedQuadrotor` steps N Crazyflies in numpy array operations with the *same* model
as :class:`sim_bridge.physics.VehicleSim` (checked by ``tests/training/test_parity.py``):
parameters from :mod:`protocol.airframe`, one 100 Hz control step = ``PHYSICS_SUBSTEPS``
substeps of ``PHYSICS_DT_S``, and per substep

1. the rotor lag, exactly discretised: ``rpm += (cmd − rpm)·(1 − exp(−dt/τ))``, with the
   command clamped to ``[0, max_rpm]``;
2. thrust and body torques from the mixer ``[T, τx, τy, τz] = M @ rpm²`` (per-vehicle kf
   and km scale their rows), thrust along body +z;
3. Bullet's semi-implicit Euler step of a free rigid body (no damping): velocities first
   (``v += (R·T·ẑ/m − g·ẑ)·dt``, ``ω += J⁻¹(τ − ω × Jω)·dt``, body frame), then positions
   with the *new* velocities (``p += v·dt``) and the attitude by the exact rotation of the
   new rate over the substep (``q ← q ⊗ exp(ω·dt/2)``, re-normalised) — what btMultiBody's
   ``stepPositionsMultiDof`` does for a floating base.

:class:`HoverVecEnv` wraps it as a batched episodic environment in the paper's set-up.
Shape conventions follow Stable-Baselines3's ``VecEnv``: observations ``(N, OBS_DIM)``
float32, rewards ``(N,)`` float32, ``terminated``/``truncated`` ``(N,)`` bool, automatic
reset of finished environments, and the last observation of a finished episode returned in
``info["final_obs"]`` (SB3's ``terminal_observation``; ``truncated`` is its
``TimeLimit.truncated``). Terminations and truncations are kept apart so that PPO bootstraps
time-outs with V(s').

Episode design (documented bounds, all in :class:`EnvConfig`):

- target at ``target_pos_world_m`` (default (0, 0, 1.5) m, so the whole start cylinder lies
  above the ground), target yaw uniform in [−π, π);
- start position uniform in a cylinder of radius ``start_radius_m`` (2 m) and height
  ``start_height_m`` (2 m) centred on the target; ``start_scale`` ∈ (0, 1] shrinks both
  (the curriculum); a share ``at_target_fraction`` of the episodes starts at the target
  itself (yaw steps and disturbance rejection in place; 0 by default, the trainer sets it);
- start attitude: uniform yaw, roll and pitch uniform in ±``start_tilt_max_rad`` (0.2 rad);
  velocity uniform in ±``start_speed_max_m_s`` (0.3 m/s) per axis; body rates uniform in
  ±``start_rate_max_rad_s`` (0.5 rad/s) per axis; rotors at hover speed, last action 0;
- termination: position error > ``max_pos_err_m`` (3 m), the centre of mass below
  ``collision_radius_m`` above the ground (the body touches it at any attitude), or a flip
  (body z pointing below the horizon);
- truncation after ``episode_steps`` (500 steps = 5 s); at the first reset the episode
  clocks are staggered uniformly so time-outs do not come in lock-step;
- domain randomisation (on by default), per episode, uniform relative spreads:
  mass ±``mass_rel`` (3 %), kf ±``kf_rel`` (3 %), km ±``km_rel`` (5 %), motor time constant
  ±``motor_tau_rel`` (10 %). The action mapping always uses the *nominal* hover rpm, as the
  flight code does;
- observation noise: the paper's table (:data:`onboard.observation.PAPER_NOISE`), drawn by
  the shared observation builder.

``task="track"`` (:class:`EnvConfig`): a share ``track_fraction`` (60 %) of the episodes follows
a moving reference (:mod:`training.trajectories`: holds, turns in place, orbits, smooth random
paths; p*, v*, ψ*, ψ̇* per env per step, closed form) and starts near it: position within
``track_start_radius_m`` (0.2 m) of p*(0), velocity v*(0) plus the start velocity spread above,
yaw within ±``track_start_yaw_rad`` (45°) of ψ*(0), the tilt and rate spreads above. The other
episodes are the hover task's. The actor sees the ``track`` observation (velocity and body-rate
errors to v* and ψ̇*; :mod:`onboard.observation`), and the reward is the paper's on the error
to the moving reference (position to p*, velocity term on v − v*, attitude to ψ*). The noise,
the randomisation and the termination are the hover task's.

The critic gets a privileged observation (``info["critic_obs"]``, (N, CRITIC_OBS_DIM)): the
noise-free 17-vector plus the rotor speeds normalised as actions (``rpm_to_action``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from onboard.action import action_to_rpm, rpm_to_action
from onboard.observation import (
    ACT_DIM,
    OBS_DIM,
    PAPER_NOISE,
    ObservationNoise,
    build_observation,
    target_quat_from_yaw,
)
from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21, VehicleParams
from protocol.frames import (
    body_z_axis_world_from_quat_xyzw,
    quat_multiply_xyzw,
    quat_xyzw_from_euler_rad,
)
from protocol.messages import VehicleState
from protocol.setpoints import TRAINING_TERMINATION_RADIUS_M
from sim_bridge.params import PHYSICS_DT_S, PHYSICS_SUBSTEPS
from training.reward import reward_terms, weighted_sum
from training.trajectories import Trajectories, sample_trajectories

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

CRITIC_OBS_DIM = OBS_DIM + 4
"""Privileged critic input: the noise-free observation plus the normalised rotor speeds."""


class BatchedQuadrotor:
    """N quadrotors stepped together with the model of :class:`sim_bridge.physics.VehicleSim`.

    State (all float64): ``pos_world_m`` (N, 3) ENU m, ``vel_world_m_s`` (N, 3) ENU m/s,
    ``quat_world_xyzw`` (N, 4) body FLU → world ENU, ``omega_body_rad_s`` (N, 3) FLU rad/s,
    ``motor_rpm`` (N, 4) actual rotor speeds.

    Args:
        num_envs: N.
        params: Nominal vehicle parameters (geometry, inertia, motor range).
    """

    def __init__(self, num_envs: int, params: VehicleParams = CRAZYFLIE_21) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = num_envs
        self.params = params
        n = num_envs
        self.pos_world_m = np.zeros((n, 3))
        self.vel_world_m_s = np.zeros((n, 3))
        self.quat_world_xyzw = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        self.omega_body_rad_s = np.zeros((n, 3))
        self.motor_rpm = np.zeros((n, 4))
        self._mixer = np.asarray(params.mixer, dtype=np.float64)  # (4, 4)
        self._inertia = np.asarray(params.inertia_kg_m2, dtype=np.float64)  # (3,)
        self._max_rpm = params.max_rpm
        self.set_physical(
            mass_kg=np.full(n, params.mass_kg),
            kf_scale=np.ones(n),
            km_scale=np.ones(n),
            motor_tau_s=np.full(n, params.motor_tau_s),
        )

    def set_physical(
        self,
        *,
        mass_kg: FloatArray,
        kf_scale: FloatArray,
        km_scale: FloatArray,
        motor_tau_s: FloatArray,
        index: npt.NDArray[np.intp] | slice | None = None,
    ) -> None:
        """Set per-vehicle mass, thrust/yaw-coefficient scales and motor time constants.

        Args:
            mass_kg: (M,) mass, kg.
            kf_scale: (M,) thrust coefficient over the nominal one.
            km_scale: (M,) yaw-moment coefficient over the nominal one.
            motor_tau_s: (M,) rotor time constant, s (0: no lag).
            index: Which vehicles (M of them); all when None.
        """
        idx = slice(None) if index is None else index
        if index is None:
            self.mass_kg = np.empty(self.num_envs)
            self.kf_scale = np.empty(self.num_envs)
            self.km_scale = np.empty(self.num_envs)
            self.motor_tau_s = np.empty(self.num_envs)
            self._alpha = np.empty((self.num_envs, 1))
        tau = np.asarray(motor_tau_s, dtype=np.float64)
        self.mass_kg[idx] = mass_kg
        self.kf_scale[idx] = kf_scale
        self.km_scale[idx] = km_scale
        self.motor_tau_s[idx] = tau
        with np.errstate(divide="ignore"):
            alpha = np.where(tau > 0.0, 1.0 - np.exp(-PHYSICS_DT_S / np.maximum(tau, 1e-12)), 1.0)
        self._alpha[idx, 0] = alpha

    def reset(
        self,
        *,
        pos_world_m: npt.ArrayLike,
        quat_world_xyzw: npt.ArrayLike,
        vel_world_m_s: npt.ArrayLike,
        omega_body_rad_s: npt.ArrayLike,
        motor_rpm: npt.ArrayLike,
        index: npt.NDArray[np.intp] | slice | None = None,
    ) -> None:
        """Set the state of some (or all) vehicles; shapes (M, 3) / (M, 4), frames as the class."""
        idx = slice(None) if index is None else index
        q = np.asarray(quat_world_xyzw, dtype=np.float64)
        self.pos_world_m[idx] = pos_world_m
        self.vel_world_m_s[idx] = vel_world_m_s
        self.quat_world_xyzw[idx] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        self.omega_body_rad_s[idx] = omega_body_rad_s
        self.motor_rpm[idx] = np.clip(np.asarray(motor_rpm, dtype=np.float64), 0.0, self._max_rpm)

    def step(self, motor_rpm_cmd: npt.ArrayLike) -> None:
        """Advance every vehicle one control step (``PHYSICS_SUBSTEPS`` × ``PHYSICS_DT_S``).

        Args:
            motor_rpm_cmd: (N, 4) commanded rotor speeds, rpm, clamped to [0, max_rpm].
        """
        cmd = np.clip(np.asarray(motor_rpm_cmd, dtype=np.float64), 0.0, self._max_rpm)
        dt = PHYSICS_DT_S
        g = self.params.gravity_m_s2
        M = self._mixer
        J = self._inertia
        alpha = self._alpha
        kf = self.kf_scale
        km = self.km_scale
        inv_m = 1.0 / self.mass_kg
        rpm = self.motor_rpm
        pos = self.pos_world_m
        vel = self.vel_world_m_s
        q = self.quat_world_xyzw
        w = self.omega_body_rad_s
        half_dt = 0.5 * dt
        for _ in range(PHYSICS_SUBSTEPS):
            rpm += (cmd - rpm) * alpha
            wrench = (rpm * rpm) @ M.T  # (N, 4): T, τx, τy, τz at nominal coefficients
            thrust = wrench[:, 0] * kf
            torque = wrench[:, 1:] * np.stack([kf, kf, km], axis=1)
            # velocities first (semi-implicit Euler), forces from the attitude at substep start
            acc = body_z_axis_world_from_quat_xyzw(q) * (thrust * inv_m)[:, None]
            acc[:, 2] -= g
            vel += acc * dt
            jw = w * J
            w += (torque - np.cross(w, jw)) / J * dt
            # then positions and attitude with the new velocities
            pos += vel * dt
            speed = np.sqrt(np.sum(w * w, axis=1))
            angle = speed * half_dt
            # sin(angle)/speed, with its series near zero
            small = speed < 1e-9
            k = np.where(small, half_dt, np.sin(angle) / np.where(small, 1.0, speed))
            dq = np.empty_like(q)
            dq[:, :3] = w * k[:, None]
            dq[:, 3] = np.cos(angle)
            q[:] = quat_multiply_xyzw(q, dq)
            q /= np.sqrt(np.sum(q * q, axis=1, keepdims=True))

    def state(self, index: int, step_id: int = 0) -> VehicleState:
        """One vehicle's state as the :class:`VehicleState` the flight code reads."""
        return VehicleState(
            step_id=step_id,
            t_sim_s=step_id * CONTROL_DT_S,
            pos_world_m=tuple(float(v) for v in self.pos_world_m[index]),  # type: ignore[arg-type]
            vel_world_m_s=tuple(float(v) for v in self.vel_world_m_s[index]),  # type: ignore[arg-type]
            quat_world_xyzw=tuple(float(v) for v in self.quat_world_xyzw[index]),  # type: ignore[arg-type]
            omega_body_rad_s=tuple(float(v) for v in self.omega_body_rad_s[index]),  # type: ignore[arg-type]
            motor_rpm=tuple(float(v) for v in self.motor_rpm[index]),  # type: ignore[arg-type]
        )


@dataclass(frozen=True, slots=True)
class EnvConfig:
    """Episode design of :class:`HoverVecEnv` (SI units; see the module docstring).

    Attributes:
        num_envs: Vehicles simulated in parallel.
        episode_steps: Control steps per episode before truncation (500 = 5 s).
        target_pos_world_m: Target position, world ENU, m.
        start_radius_m: Radius of the start cylinder around the target, m.
        start_height_m: Height of the start cylinder (centred on the target), m.
        start_tilt_max_rad: Bound of the initial roll and pitch, rad.
        start_speed_max_m_s: Bound of each initial velocity component, m/s.
        start_rate_max_rad_s: Bound of each initial body rate, rad/s.
        max_pos_err_m: Position error that terminates the episode, m.
        randomize: Domain randomisation of mass, kf, km, motor time constant.
        mass_rel: Relative half-range of the mass.
        kf_rel: Relative half-range of kf.
        km_rel: Relative half-range of km.
        motor_tau_rel: Relative half-range of the motor time constant.
        obs_noise: Observation noise of the actor's observation (None: none).
        stagger: Stagger the episode clocks at the first reset.
        at_target_fraction: Share of the episodes that start at the target position (with
            the attitude, velocity and rate bounds above and a random target yaw: yaw steps
            and disturbance rejection in place).
        task: ``hover`` (the paper's still target) or ``track`` (moving references).
        track_fraction: ``track``: share of the episodes with a moving reference.
        track_start_radius_m: ``track``: largest start distance from p*(0), m.
        track_start_yaw_rad: ``track``: largest start yaw offset from ψ*(0), rad.
        params: Nominal vehicle parameters.
    """

    num_envs: int = 1024
    episode_steps: int = 500
    target_pos_world_m: tuple[float, float, float] = (0.0, 0.0, 1.5)
    start_radius_m: float = 2.0
    start_height_m: float = 2.0
    start_tilt_max_rad: float = 0.2
    start_speed_max_m_s: float = 0.3
    start_rate_max_rad_s: float = 0.5
    max_pos_err_m: float = TRAINING_TERMINATION_RADIUS_M
    randomize: bool = True
    mass_rel: float = 0.03
    kf_rel: float = 0.03
    km_rel: float = 0.05
    motor_tau_rel: float = 0.10
    obs_noise: ObservationNoise | None = field(default=PAPER_NOISE)
    stagger: bool = True
    at_target_fraction: float = 0.0
    task: str = "hover"
    track_fraction: float = 0.6
    track_start_radius_m: float = 0.2
    track_start_yaw_rad: float = math.pi / 4.0
    params: VehicleParams = CRAZYFLIE_21

    def __post_init__(self) -> None:
        """Reject an unknown task."""
        if self.task not in TASKS:
            raise ValueError(f"EnvConfig.task must be one of {TASKS}, got {self.task!r}")


TASKS = ("hover", "track")
"""The training tasks: the paper's hover, or tracking moving references."""


class HoverVecEnv:
    """N hover-to-target episodes in the paper's set-up, stepped together (auto-reset).

    Args:
        config: Episode design.
        seed: Seed of the environment's numpy Generator (starts, randomisation, noise).
    """

    def __init__(self, config: EnvConfig | None = None, seed: int = 0) -> None:
        self.config = config if config is not None else EnvConfig()
        c = self.config
        self.num_envs = c.num_envs
        self.params = c.params
        self.sim = BatchedQuadrotor(c.num_envs, c.params)
        self.rng = np.random.default_rng(seed)
        self.start_scale = 1.0
        n = c.num_envs
        self.target_pos_world_m = np.tile(np.asarray(c.target_pos_world_m, float), (n, 1))
        self.target_yaw_rad = np.zeros(n)
        self.target_quat_world_xyzw = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        self.last_action = np.zeros((n, ACT_DIM))
        self.episode_step = np.zeros(n, dtype=np.int64)
        self.episode_return = np.zeros(n)
        self._hover_rpm = c.params.hover_rpm
        self.tracks = c.task == "track"
        self.trajectories = Trajectories.still(self.target_pos_world_m, 0.0)
        self.target_vel_world_m_s = np.zeros((n, 3))
        self.target_acc_world_m_s2 = np.zeros((n, 3))
        self.target_yaw_rate_rad_s = np.zeros(n)
        self.reference_t_s = np.zeros(n)

    # ------------------------------------------------------------------ episodes
    def _sample_starts(self, idx: npt.NDArray[np.intp]) -> None:
        c = self.config
        rng = self.rng
        m = idx.size
        # a share of the episodes starts at the target: pure yaw steps and hover disturbances
        at_target = rng.uniform(0.0, 1.0, m) < c.at_target_fraction
        s = np.where(at_target, 0.0, self.start_scale)
        radius = c.start_radius_m * s * np.sqrt(rng.uniform(0.0, 1.0, m))
        bearing = rng.uniform(-math.pi, math.pi, m)
        dz = rng.uniform(-0.5, 0.5, m) * c.start_height_m * s
        # Around the configured target (``track``: the moving references start near it too;
        # the targets of the previous episodes are no reference for the new ones).
        target = np.broadcast_to(np.asarray(c.target_pos_world_m, dtype=np.float64), (m, 3))
        pos = target + np.stack([radius * np.cos(bearing), radius * np.sin(bearing), dz], axis=1)
        roll = rng.uniform(-c.start_tilt_max_rad, c.start_tilt_max_rad, m)
        pitch = rng.uniform(-c.start_tilt_max_rad, c.start_tilt_max_rad, m)
        yaw = rng.uniform(-math.pi, math.pi, m)
        quat = quat_xyzw_from_euler_rad(roll, pitch, yaw)
        vel = rng.uniform(-c.start_speed_max_m_s, c.start_speed_max_m_s, (m, 3))
        omega = rng.uniform(-c.start_rate_max_rad_s, c.start_rate_max_rad_s, (m, 3))
        self.sim.reset(pos_world_m=pos, quat_world_xyzw=quat, vel_world_m_s=vel,
                       omega_body_rad_s=omega, motor_rpm=np.full((m, 4), self._hover_rpm),
                       index=idx)
        self.target_yaw_rad[idx] = rng.uniform(-math.pi, math.pi, m)
        self.target_quat_world_xyzw[idx] = target_quat_from_yaw(self.target_yaw_rad[idx])
        self.last_action[idx] = 0.0
        self.episode_step[idx] = 0
        self.episode_return[idx] = 0.0
        p = c.params
        if c.randomize:
            def spread(rel: float) -> FloatArray:
                return 1.0 + rng.uniform(-rel, rel, m)
            self.sim.set_physical(mass_kg=p.mass_kg * spread(c.mass_rel),
                                  kf_scale=spread(c.kf_rel), km_scale=spread(c.km_rel),
                                  motor_tau_s=p.motor_tau_s * spread(c.motor_tau_rel), index=idx)
        else:
            self.sim.set_physical(mass_kg=np.full(m, p.mass_kg), kf_scale=np.ones(m),
                                  km_scale=np.ones(m), motor_tau_s=np.full(m, p.motor_tau_s),
                                  index=idx)
        if self.tracks:
            self._sample_tracks(idx, quat_xyzw_from_euler_rad(roll, pitch, 0.0))

    def _sample_tracks(self, idx: npt.NDArray[np.intp], tilt_xyzw: FloatArray) -> None:
        """``track``: give a share of the new episodes a moving reference and a start near it
        (the others keep the hover start and a still reference at the target)."""
        c = self.config
        rng = self.rng
        self.reference_t_s[idx] = 0.0
        still = Trajectories.still(np.asarray(c.target_pos_world_m), self.target_yaw_rad[idx])
        self.trajectories.assign(idx, still)
        self._update_reference(idx)  # v*, a*, ψ̇* of a still episode are 0 from its first step
        chosen = rng.uniform(0.0, 1.0, idx.size) < c.track_fraction
        moving = idx[chosen]
        m = moving.size
        if m == 0:
            return
        self.trajectories.assign(moving, sample_trajectories(rng, c.target_pos_world_m, m))
        self._update_reference(moving)
        direction = rng.standard_normal((m, 3))
        direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
        offset = direction * c.track_start_radius_m * np.cbrt(rng.uniform(0.0, 1.0, (m, 1)))
        yaw = self.target_yaw_rad[moving] + rng.uniform(-c.track_start_yaw_rad,
                                                        c.track_start_yaw_rad, m)
        quat = quat_multiply_xyzw(quat_xyzw_from_euler_rad(0.0, 0.0, yaw),
                                  tilt_xyzw[chosen])
        vel = self.target_vel_world_m_s[moving] + rng.uniform(
            -c.start_speed_max_m_s, c.start_speed_max_m_s, (m, 3))
        self.sim.reset(pos_world_m=self.target_pos_world_m[moving] + offset,
                       quat_world_xyzw=quat, vel_world_m_s=vel,
                       omega_body_rad_s=self.sim.omega_body_rad_s[moving],
                       motor_rpm=np.full((m, 4), self._hover_rpm), index=moving)

    def _update_reference(self, index: npt.NDArray[np.intp] | slice) -> None:  # slice: all
        """``track``: p*, v*, ψ*, ψ̇* (and the target attitude) at the episodes' clocks."""
        traj = self.trajectories
        sub = traj if isinstance(index, slice) else traj.subset(index)
        ref = sub.at(self.reference_t_s[index])
        self.target_pos_world_m[index] = ref.pos_world_m
        self.target_vel_world_m_s[index] = ref.vel_world_m_s
        self.target_acc_world_m_s2[index] = ref.acc_world_m_s2
        self.target_yaw_rad[index] = ref.yaw_rad
        self.target_yaw_rate_rad_s[index] = ref.yaw_rate_rad_s
        self.target_quat_world_xyzw[index] = target_quat_from_yaw(ref.yaw_rad)

    def observations(
        self, index: npt.NDArray[np.intp] | None = None
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """The actor's (noisy) and the critic's (privileged) observations now.

        Args:
            index: Which vehicles (M of them); all when None.

        Returns:
            ``(obs (M, OBS_DIM), critic_obs (M, CRITIC_OBS_DIM))``, float32.
        """
        sim = self.sim
        idx = slice(None) if index is None else index
        common: dict[str, Any] = {
            "pos_world_m": sim.pos_world_m[idx],
            "vel_world_m_s": sim.vel_world_m_s[idx],
            "quat_world_xyzw": sim.quat_world_xyzw[idx],
            "omega_body_rad_s": sim.omega_body_rad_s[idx],
            "target_pos_world_m": self.target_pos_world_m[idx],
            "target_quat_world_xyzw": self.target_quat_world_xyzw[idx],
            "last_action": self.last_action[idx],
        }
        if self.tracks:
            common["target_vel_world_m_s"] = self.target_vel_world_m_s[idx]
            common["target_yaw_rate_rad_s"] = self.target_yaw_rate_rad_s[idx]
            common["target_acc_world_m_s2"] = self.target_acc_world_m_s2[idx]
        clean = np.atleast_2d(build_observation(**common))
        if self.config.obs_noise is not None:
            obs = np.atleast_2d(
                build_observation(**common, noise=self.config.obs_noise, rng=self.rng)
            )
        else:
            obs = clean
        rpm_norm = rpm_to_action(sim.motor_rpm[idx], self.params).reshape(-1, 4)
        critic = np.concatenate([clean, rpm_norm], axis=1)
        return obs.astype(np.float32), critic.astype(np.float32)

    def reset(self, seed: int | None = None) -> tuple[npt.NDArray[np.float32], dict[str, object]]:
        """Start every episode afresh (staggered clocks if configured).

        Args:
            seed: Re-seed the environment's Generator first (None: keep it).

        Returns:
            ``(obs (N, OBS_DIM) float32, info)`` with ``info["critic_obs"]``.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._sample_starts(np.arange(self.num_envs))
        if self.config.stagger:
            self.episode_step[:] = self.rng.integers(0, self.config.episode_steps, self.num_envs)
        obs, critic = self.observations()
        return obs, {"critic_obs": critic}

    def terminated_mask(self) -> BoolArray:
        """(N,) True where the episode must end: too far, on the ground, or flipped."""
        sim = self.sim
        err = sim.pos_world_m - self.target_pos_world_m
        too_far = np.sum(err * err, axis=1) > self.config.max_pos_err_m ** 2
        grounded = sim.pos_world_m[:, 2] < self.params.collision_radius_m
        flipped = body_z_axis_world_from_quat_xyzw(sim.quat_world_xyzw)[:, 2] < 0.0
        bad = ~np.all(np.isfinite(sim.pos_world_m), axis=1)
        return too_far | grounded | flipped | bad

    def step(
        self, action: npt.ArrayLike
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        BoolArray,
        BoolArray,
        dict[str, object],
    ]:
        """Apply one action per vehicle for one control step, then auto-reset finished ones.

        Args:
            action: (N, 4) actions; clipped to [−1, 1] (the clipped action is what the
                vehicle flies, what the reward sees and what the next observation holds).

        Returns:
            ``obs`` (N, OBS_DIM) float32 (of the *new* episode where one ended),
            ``reward`` (N,) float32 (the paper's reward), ``terminated`` (N,) bool,
            ``truncated`` (N,) bool (time-out and not terminated), and ``info`` with
            ``critic_obs`` (N, CRITIC_OBS_DIM), ``final_obs`` / ``final_critic_obs``
            (the last observations of the finished episodes, rows valid where
            ``terminated | truncated``), ``reward_terms`` (dict of (N,) arrays),
            ``episode_return`` and ``episode_length`` of finished episodes (1-D, done rows).
        """
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.sim.step(action_to_rpm(a, self.params))
        if self.tracks:
            self.reference_t_s += CONTROL_DT_S
            self._update_reference(slice(None))
        terms = reward_terms(self.sim.pos_world_m, self.sim.vel_world_m_s,
                             self.sim.quat_world_xyzw, self.target_pos_world_m,
                             self.target_quat_world_xyzw, a, self.last_action,
                             target_vel_world_m_s=self.target_vel_world_m_s
                             if self.tracks else None)
        rew = weighted_sum(terms)
        self.last_action = a
        self.episode_step += 1
        self.episode_return += rew
        terminated = self.terminated_mask()
        truncated = (self.episode_step >= self.config.episode_steps) & ~terminated
        done = terminated | truncated
        obs, critic = self.observations()
        info: dict[str, object] = {"reward_terms": terms}
        if np.any(done):
            idx = np.flatnonzero(done)
            info["final_obs"] = obs.copy()
            info["final_critic_obs"] = critic.copy()
            info["episode_return"] = self.episode_return[idx].copy()
            info["episode_length"] = self.episode_step[idx].copy()
            self._sample_starts(idx)
            obs[idx], critic[idx] = self.observations(idx)
        info["critic_obs"] = critic
        return obs, rew.astype(np.float32), terminated, truncated, info

