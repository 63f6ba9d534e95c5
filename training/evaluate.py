"""``canopy eval``: fly a policy in the PyBullet vehicle, in-process, under flight conditions.

The same cores as the SIL fly here: :class:`sim_bridge.physics.VehicleSim` (PyBullet, 500 Hz,
motor lag) and :class:`onboard.policy.RlController` (the shared observation builder, the
policy, the shared action mapping; its integrator, reference governor and disturbance
feed-forward on unless ``--no-integrator`` / ``--pos-err-limit 0`` / ``--no-dob``), under
``--conditions`` (default ``paper``): as in flight, the simulator puts the odometry noise on
the state the controller receives (the controller adds none), and wind and an off-nominal
airframe act on the simulated vehicle only.

Tests flown (target at ``TARGET_POS_WORLD_M``, world ENU):

- **random starts** (``episodes`` of them, 5 s each): position uniform in the training
  cylinder (radius 2 m, height 2 m, centred on the target), rotors at the nominal hover,
  random yaw, target yaw uniform in [−180°, 180°); ``--starts perturbed`` (default) also draws
  the training distribution's roll/pitch, velocity and body rates
  (:class:`training.env.EnvConfig`), ``level`` starts level and at rest. Success: no crash,
  and after 5 s the position error is below 5 cm and the attitude error (geodesic, yaw
  included) below 3°.
  A crash is a collision, a position error above 3 m, or a flip (body z below the horizon).
- **hover**: start at the target, 10 s; RMS position and yaw error over the last 5 s
  (``HOVER_RUNS`` runs with different target yaws, pooled).
- **yaw steps**: start at the target with yaw = target + 90° and + 180°, 5 s; settle time =
  the first time after which the yaw error stays within 3°; excursion = the largest position
  error during the run.
- **1 m steps** in x, y and z: start 1 m short of the target along the axis, 5 s;
  overshoot = how far past the target the vehicle goes along the step direction (worst axis).

The bars (5 cm, 3°, 1 cm hover RMS, 5 cm yaw-step excursion) live in :mod:`training.bars`.
:func:`evaluate_batched` is the trainer's fast in-training check of the same kind in the
batched env (:mod:`training.env`), and :func:`eval_score` ranks its checkpoints.

Writes to ``out_dir``: ``eval.json`` (exactly the issue's keys), ``eval_details.json`` (per-test
numbers), ``step_responses.png`` and ``error_histograms.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from onboard.controllers.base import Reference
from onboard.policy import (
    DEFAULT_POLICY_PATH,
    POS_ERR_LIMIT_M,
    Policy,
    RlController,
    checked_pos_err_limit_m,
    policy_path,
)
from protocol.airframe import CONTROL_RATE_HZ, CRAZYFLIE_21
from protocol.conditions import (
    DEFAULT_CONDITIONS,
    PRESETS,
    ConditionsFileError,
    FlightConditions,
    load_conditions,
)
from protocol.frames import (
    quat_geodesic_angle_rad,
    quat_xyzw_from_euler_rad,
    quat_xyzw_from_yaw_rad,
    wrap_angle_deg,
    wrap_angle_rad_scalar,
    yaw_rad_from_quat_xyzw,
)
from protocol.setpoints import TRAINING_TERMINATION_RADIUS_M
from sim_bridge.physics import SimConfig, VehicleSim
from training.bars import (
    HOVER_RMS_M,
    SUCCESS_ATT_DEG,
    SUCCESS_POS_M,
    TRACK_RMSE_M,
    YAW_STEP_EXCURSION_M,
)
from training.env import TASKS, EnvConfig, HoverVecEnv
from training.trajectories import KINDS, Setpoints, Trajectories, circle, sample_trajectories

logger = logging.getLogger(__name__)

TARGET_POS_WORLD_M = (0.0, 0.0, 1.5)
"""Target of every test, world ENU, m (as in training)."""
EPISODE_S = 5.0
"""Length of a random-start episode and of a step test, s."""
HOVER_S = 10.0
"""Length of a hover run, s (RMS over its second half)."""
HOVER_RUNS = 4
"""Hover runs (target yaws 0°, 90°, 180°, −90°)."""
STARTS = ("level", "perturbed")
"""The kinds of random start (``--starts``)."""
CRASH_POS_ERR_M = TRAINING_TERMINATION_RADIUS_M
"""Position error counted as a crash (the training termination), m."""
YAW_SETTLE_DEG = 3.0
"""Yaw band of the settle time, deg."""

EVAL_KEYS = (
    "episodes", "success_rate", "final_pos_err_p50_m", "final_pos_err_p95_m",
    "final_yaw_err_p95_deg", "hover_pos_rms_m", "hover_yaw_rms_deg", "yaw180_settle_s",
    "yaw180_pos_excursion_m", "step_1m_overshoot_m", "crashes", "policy", "noise", "conditions",
    "starts",
)
"""The keys of ``eval.json`` (issue 4, item 7)."""
TRACK_EVAL_KEYS = (
    "task", "episodes", "track_rmse_m", "track_pos_err_p95_m", "track_yaw_rmse_deg",
    "success_rate", "crashes", "circle_0p5_rmse_m", "circle_0p5_yaw_rmse_deg", "policy",
    "observation", "integrator", "noise", "conditions", "trajectory_seed",
)
"""The keys of ``eval.json`` of ``--task track``."""
TRACK_EVAL_SEED_BASE = 1_000_000
"""The track evaluation draws its trajectories from seed ``TRACK_EVAL_SEED_BASE + seed``
(held back: training uses the env seeds and 20 000 + seed)."""
TRACK_EPISODE_S = 10.0
"""Length of a random-trajectory flight, s."""
TRACK_CIRCLE_S = 20.0
"""Length of the 1 m / 0.5 m/s circle, s."""
TRACK_SETTLE_S = 1.0
"""Errors count from this time into a tracking flight, s."""
TRACK_SUCCESS_M = 0.2
"""A tracking flight succeeds when its position error stays below this after the settle, m."""


@dataclasses.dataclass(slots=True)
class Flight:
    """One flown test: time series at 100 Hz (after each control tick).

    Attributes:
        t_s: (K,) sim time, s.
        pos_err_world_m: (K, 3) position minus target, world ENU, m.
        yaw_err_deg: (K,) yaw minus target yaw, wrapped to (−180, 180], deg.
        att_err_deg: (K,) geodesic attitude error, deg.
        crashed: A collision, a position error above 3 m or a flip happened.
    """

    t_s: npt.NDArray[np.float64]
    pos_err_world_m: npt.NDArray[np.float64]
    yaw_err_deg: npt.NDArray[np.float64]
    att_err_deg: npt.NDArray[np.float64]
    crashed: bool


def fly(
    sim: VehicleSim,
    controller: RlController,
    *,
    start_pos_world_m: tuple[float, float, float],
    start_yaw_rad: float,
    target_yaw_rad: float,
    duration_s: float,
    target_pos_world_m: tuple[float, float, float] = TARGET_POS_WORLD_M,
    start_tilt_rad: tuple[float, float] = (0.0, 0.0),
    start_vel_world_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    start_omega_body_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    trajectory: Trajectories | None = None,
) -> Flight:
    """Fly one test in the PyBullet vehicle from a start with rotors at the nominal hover.

    Args:
        sim: The vehicle (reset here); its conditions (odometry noise, wind, airframe) apply.
        controller: The RL controller (reset here).
        start_pos_world_m: Start position, world ENU, m.
        start_yaw_rad: Start yaw, ENU, rad.
        target_yaw_rad: Reference yaw, ENU, rad.
        duration_s: Flight time, s.
        target_pos_world_m: Reference position, world ENU, m.
        start_tilt_rad: Start (roll, pitch), rad (level by default).
        start_vel_world_m_s: Start velocity, world ENU, m/s.
        start_omega_body_rad_s: Start body rates, FLU, rad/s.
        trajectory: A moving reference (one trajectory of :mod:`training.trajectories`, its
            clock starting with the flight) instead of the still target: each tick hands the
            controller p*, ψ*, v* and ψ̇* at the tick's time, and the errors are the truth
            after the tick minus the reference at that time.

    Returns:
        The time series of the truth; the flight stops early on a crash.
    """
    hover = (CRAZYFLIE_21.hover_rpm,) * 4
    qx, qy, qz, qw = (float(v) for v in quat_xyzw_from_euler_rad(*start_tilt_rad, start_yaw_rad))
    quat = (qx, qy, qz, qw)
    state = sim.reset(start_pos_world_m, quat_world_xyzw=quat, vel_world_m_s=start_vel_world_m_s,
                      omega_body_rad_s=start_omega_body_rad_s, motor_rpm=hover)
    controller.reset()
    reference = Reference(target_pos_world_m, target_yaw_rad)
    target = np.asarray(target_pos_world_m)
    steps = round(duration_s * CONTROL_RATE_HZ)
    t_s, pos_err, quats, yaws = [], [], [], []
    crashed = False
    t0 = state.t_sim_s
    for _ in range(steps):
        if trajectory is not None:
            reference = _reference(trajectory.at(state.t_sim_s - t0))
        state = sim.step(controller.compute(state, reference, state.t_sim_s))
        truth = sim.true_state()
        if trajectory is not None:
            now = trajectory.at(truth.t_sim_s - t0)
            target, target_yaw_rad = now.pos_world_m[0], float(now.yaw_rad[0])
        err = np.asarray(truth.pos_world_m) - target
        q = truth.quat_world_xyzw
        t_s.append(truth.t_sim_s)
        pos_err.append(err)
        quats.append(q)
        yaws.append(target_yaw_rad)
        body_z_up = 1.0 - 2.0 * (q[0] * q[0] + q[1] * q[1])
        if truth.collision or np.linalg.norm(err) > CRASH_POS_ERR_M or body_z_up < 0.0:
            crashed = True
            break
    q_arr = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    ref_yaw = np.asarray(yaws, dtype=np.float64)
    yaw_err = wrap_angle_deg(np.degrees(yaw_rad_from_quat_xyzw(q_arr) - ref_yaw))
    att_err = np.degrees(quat_geodesic_angle_rad(q_arr, quat_xyzw_from_yaw_rad(ref_yaw)))
    return Flight(np.asarray(t_s), np.asarray(pos_err), np.asarray(yaw_err),
                  np.asarray(att_err).reshape(-1), crashed)


def _vec3(row: npt.NDArray[np.float64]) -> tuple[float, float, float]:
    return (float(row[0]), float(row[1]), float(row[2]))


def _reference(ref: Setpoints) -> Reference:
    """The controller's reference of one trajectory's setpoint (N = 1)."""
    return Reference(_vec3(ref.pos_world_m[0]), float(ref.yaw_rad[0]),
                     vel_world_m_s=_vec3(ref.vel_world_m_s[0]),
                     acc_world_m_s2=_vec3(ref.acc_world_m_s2[0]),
                     yaw_rate_enu_rad_s=float(ref.yaw_rate_rad_s[0]))


def _set_up(
    policy_path: str | Path, out_dir: str | Path, seed: int, conditions: str | Path, *,
    integrator: bool, pos_err_limit_m: float, disturbance_observer: bool,
) -> tuple[FlightConditions, Path, RlController, VehicleSim]:
    """The conditions, the output folder (created), the controller and the PyBullet vehicle of
    an evaluation."""
    flight_conditions = load_conditions(conditions)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    controller = RlController(Policy.load(policy_path), CRAZYFLIE_21, noise=None,
                              integrator_enabled=integrator, pos_err_limit_m=pos_err_limit_m,
                              disturbance_observer_enabled=disturbance_observer)
    sim = VehicleSim(flight_conditions.airframe.apply(CRAZYFLIE_21),
                     config=SimConfig(noise=flight_conditions.noise, wind=flight_conditions.wind,
                                      seed=seed + 1))
    return flight_conditions, out, controller, sim


def _rms(squares: list[float]) -> float | None:
    """sqrt(mean(squares)); null when every hover run crashed before its second half."""
    return float(np.sqrt(np.mean(squares))) if squares else None


def _finite_or_none(value: float) -> float | None:
    """JSON has no infinity: a test that never settled reports null."""
    return value if math.isfinite(value) else None


def _settle_time_s(flight: Flight, band_deg: float) -> float:
    outside = np.flatnonzero(np.abs(flight.yaw_err_deg) > band_deg)
    if outside.size == 0:
        return 0.0
    if outside[-1] == flight.t_s.size - 1:
        return math.inf
    return float(flight.t_s[outside[-1] + 1])


def evaluate(
    policy_path: str | Path = DEFAULT_POLICY_PATH,
    episodes: int = 200,
    out_dir: str | Path = "runs/eval",
    seed: int = 0,
    *,
    conditions: str | Path = DEFAULT_CONDITIONS,
    starts: str = "perturbed",
    integrator: bool = True,
    pos_err_limit_m: float = POS_ERR_LIMIT_M,
    disturbance_observer: bool = True,
) -> dict[str, Any]:
    """Evaluate a policy in PyBullet and write ``eval.json``, details and plots to ``out_dir``.

    Args:
        policy_path: Weights file (:func:`onboard.policy.save_policy` format).
        episodes: Random-start episodes.
        out_dir: Output folder (created).
        seed: Seed of the starts and of the odometry noise.
        conditions: Flight conditions (:mod:`protocol.conditions`): the noise is put on the
            odometry by the simulator, as in flight; wind and the airframe act on the vehicle
            only (the controller believes the nominal airframe).
        starts: ``level`` (level and at rest) or ``perturbed`` (also the training
            distribution's tilt, velocity and body rates).
        integrator: The controller's position integrator on (default) or off
            (:class:`onboard.policy.RlController`).
        pos_err_limit_m: The controller's limit of the position error the policy sees, m
            (0: none; :data:`onboard.policy.POS_ERR_LIMIT_M` by default, as in flight).
        disturbance_observer: The controller's disturbance feed-forward on (default, as in
            flight) or off (a ``track`` policy only).

    Returns:
        The contents of ``eval.json`` (keys :data:`EVAL_KEYS`).
    """
    if starts not in STARTS:
        raise ValueError(f"starts must be one of {STARTS}, got {starts!r}")
    flight_conditions, out, controller, sim = _set_up(policy_path, out_dir, seed, conditions,
                                                      integrator=integrator,
                                                      pos_err_limit_m=pos_err_limit_m,
                                                      disturbance_observer=disturbance_observer)
    rng = np.random.default_rng(seed)
    bounds = EnvConfig()
    target = np.asarray(TARGET_POS_WORLD_M)
    started = time.perf_counter()
    sim_steps = 0
    try:
        # ---- random starts in the training cylinder
        finals_pos, finals_yaw, finals_att, crashed, success = [], [], [], [], []
        for _ in range(episodes):
            radius = 2.0 * math.sqrt(rng.uniform())
            bearing = rng.uniform(-math.pi, math.pi)
            start = target + np.array([radius * math.cos(bearing), radius * math.sin(bearing),
                                       rng.uniform(-1.0, 1.0)])
            start_yaw, target_yaw = rng.uniform(-math.pi, math.pi, 2)
            perturbation: dict[str, Any] = {}
            if starts == "perturbed":
                tilt, speed, rate = (bounds.start_tilt_max_rad, bounds.start_speed_max_m_s,
                                     bounds.start_rate_max_rad_s)
                perturbation = {
                    "start_tilt_rad": tuple(rng.uniform(-tilt, tilt, 2)),
                    "start_vel_world_m_s": tuple(rng.uniform(-speed, speed, 3)),
                    "start_omega_body_rad_s": tuple(rng.uniform(-rate, rate, 3))}
            flight = fly(sim, controller, start_pos_world_m=tuple(start),
                         start_yaw_rad=start_yaw, target_yaw_rad=target_yaw,
                         duration_s=EPISODE_S, **perturbation)
            sim_steps += flight.t_s.size
            final_pos = float(np.linalg.norm(flight.pos_err_world_m[-1]))
            finals_pos.append(final_pos)
            finals_yaw.append(abs(float(flight.yaw_err_deg[-1])))
            finals_att.append(float(flight.att_err_deg[-1]))
            crashed.append(flight.crashed)
            success.append(not flight.crashed and final_pos < SUCCESS_POS_M
                           and finals_att[-1] < SUCCESS_ATT_DEG)

        # ---- hover
        hover_sq_pos, hover_sq_yaw = [], []
        for k in range(HOVER_RUNS):
            yaw = wrap_angle_rad_scalar(k * math.pi / 2.0)
            flight = fly(sim, controller, start_pos_world_m=TARGET_POS_WORLD_M,
                         start_yaw_rad=yaw, target_yaw_rad=yaw, duration_s=HOVER_S)
            sim_steps += flight.t_s.size
            late = flight.t_s > HOVER_S / 2.0
            hover_sq_pos += list(np.sum(flight.pos_err_world_m[late] ** 2, axis=1))
            hover_sq_yaw += list(flight.yaw_err_deg[late] ** 2)

        # ---- yaw and position steps
        steps: dict[str, Flight] = {}
        for name, start_yaw_deg in (("yaw90", 90.0), ("yaw180", 180.0)):
            steps[name] = fly(sim, controller, start_pos_world_m=TARGET_POS_WORLD_M,
                              start_yaw_rad=math.radians(start_yaw_deg), target_yaw_rad=0.0,
                              duration_s=EPISODE_S)
        for axis, name in enumerate(("x", "y", "z")):
            start = target.copy()
            start[axis] -= 1.0
            steps[f"step_{name}"] = fly(sim, controller, start_pos_world_m=tuple(start),
                                        start_yaw_rad=0.0, target_yaw_rad=0.0,
                                        duration_s=EPISODE_S)
        sim_steps += sum(f.t_s.size for f in steps.values())
    finally:
        sim.close()
    wall_s = time.perf_counter() - started

    overshoots = {
        name: max(0.0, float(np.max(steps[f"step_{name}"].pos_err_world_m[:, axis])))
        for axis, name in enumerate(("x", "y", "z"))
    }
    yaw180 = steps["yaw180"]
    result: dict[str, Any] = {
        "episodes": episodes,
        "success_rate": float(np.mean(success)),
        "final_pos_err_p50_m": float(np.median(finals_pos)),
        "final_pos_err_p95_m": float(np.percentile(finals_pos, 95)),
        "final_yaw_err_p95_deg": float(np.percentile(finals_yaw, 95)),
        "hover_pos_rms_m": _rms(hover_sq_pos),
        "hover_yaw_rms_deg": _rms(hover_sq_yaw),
        "yaw180_settle_s": _finite_or_none(_settle_time_s(yaw180, YAW_SETTLE_DEG)),
        "yaw180_pos_excursion_m": float(np.max(np.linalg.norm(yaw180.pos_err_world_m, axis=1))),
        "step_1m_overshoot_m": max(overshoots.values()),
        "crashes": int(np.sum(crashed) + sum(f.crashed for f in steps.values())),
        "policy": str(policy_path),
        "noise": dataclasses.asdict(flight_conditions.noise),
        "conditions": flight_conditions.to_dict(),
        "starts": starts,
    }
    details = {
        "seed": seed,
        "integrator": integrator,
        "pos_err_limit_m": pos_err_limit_m,
        "disturbance_observer": disturbance_observer,
        "target_pos_world_m": TARGET_POS_WORLD_M,
        "final_att_err_p95_deg": float(np.percentile(finals_att, 95)),
        "random_start_crashes": int(np.sum(crashed)),
        "yaw90_settle_s": _finite_or_none(_settle_time_s(steps["yaw90"], YAW_SETTLE_DEG)),
        "yaw90_pos_excursion_m": float(
            np.max(np.linalg.norm(steps["yaw90"].pos_err_world_m, axis=1))),
        "step_1m_overshoot_by_axis_m": overshoots,
        "wall_s": round(wall_s, 2),
        "pybullet_closed_loop_steps_per_s": round(sim_steps / wall_s, 1),
    }
    (out / "eval.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "eval_details.json").write_text(json.dumps(details, indent=2) + "\n")
    _plot(steps, np.asarray(finals_pos), np.asarray(finals_yaw), out)
    logger.info("eval of %s: %s", policy_path, result)
    return result


# ================================================================== THE TRACKING TASK
def evaluate_track(
    policy_path: str | Path = DEFAULT_POLICY_PATH,
    *,
    episodes: int = 50,
    seed: int = 0,
    out_dir: str | Path = "runs/eval_track",
    conditions: str | Path = DEFAULT_CONDITIONS,
    integrator: bool = True,
    pos_err_limit_m: float = POS_ERR_LIMIT_M,
    disturbance_observer: bool = True,
) -> dict[str, Any]:
    """Fly a policy along moving references in PyBullet and write ``eval.json`` (``--task track``).

    Tests: ``episodes`` random trajectories (:func:`training.trajectories.sample_trajectories`,
    moving kinds only: turns in place, orbits, smooth paths) drawn from the held-back seed
    ``TRACK_EVAL_SEED_BASE + seed`` (training draws from the env seeds 0, 1, 2, … and its
    check from 20 000 + seed), :data:`TRACK_EPISODE_S` each; and one circle of 1 m radius at
    0.5 m/s (fixed yaw 0) for :data:`TRACK_CIRCLE_S`. Every flight starts on the reference (at
    p*(0), yaw ψ*(0), velocity v*(0), level, rotors at hover); the controller gets p*, ψ*, v*,
    ψ̇* each tick (a ``paper`` policy ignores v* and ψ̇*). Errors are the truth minus the
    reference, pooled over each flight after its first :data:`TRACK_SETTLE_S`.

    Returns:
        The contents of ``eval.json`` (keys :data:`TRACK_EVAL_KEYS`): ``track_rmse_m`` /
        ``track_pos_err_p95_m`` / ``track_yaw_rmse_deg`` over the random trajectories,
        ``success_rate`` (no crash and the position error below :data:`TRACK_SUCCESS_M` after
        the settle time), ``crashes``, and ``circle_0p5_rmse_m`` / ``circle_0p5_yaw_rmse_deg``.
    """
    flight_conditions, out, controller, sim = _set_up(policy_path, out_dir, seed, conditions,
                                                      integrator=integrator,
                                                      pos_err_limit_m=pos_err_limit_m,
                                                      disturbance_observer=disturbance_observer)
    weights = tuple(0.0 if k == "hold" else 1.0 for k in KINDS)
    trajectories = sample_trajectories(np.random.default_rng(TRACK_EVAL_SEED_BASE + seed),
                                       TARGET_POS_WORLD_M, episodes, kind_weights=weights)
    started = time.perf_counter()

    def fly_along(traj: Trajectories, duration_s: float) -> Flight:
        ref = traj.at(0.0)
        return fly(sim, controller, start_pos_world_m=_vec3(ref.pos_world_m[0]),
                   start_yaw_rad=float(ref.yaw_rad[0]), target_yaw_rad=float(ref.yaw_rad[0]),
                   duration_s=duration_s, start_vel_world_m_s=_vec3(ref.vel_world_m_s[0]),
                   trajectory=traj)

    def late(flight: Flight) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        keep = flight.t_s > TRACK_SETTLE_S
        return np.linalg.norm(flight.pos_err_world_m[keep], axis=1), flight.yaw_err_deg[keep]

    try:
        errs, yaw_errs, crashed, success = [], [], [], []
        per_kind: dict[str, list[npt.NDArray[np.float64]]] = {}
        for k in range(episodes):
            one = trajectories.one(k)
            flight = fly_along(one, TRACK_EPISODE_S)
            err, yaw_err = late(flight)
            errs.append(err)
            yaw_errs.append(yaw_err)
            crashed.append(flight.crashed)
            success.append(not flight.crashed and err.size > 0
                           and float(err.max()) < TRACK_SUCCESS_M)
            per_kind.setdefault(KINDS[int(one.kind[0])], []).append(err)
        circle_flight = fly_along(circle(TARGET_POS_WORLD_M, 1.0, 0.5), TRACK_CIRCLE_S)
        circle_err, circle_yaw = late(circle_flight)
    finally:
        sim.close()
    all_err = np.concatenate(errs)
    all_yaw = np.concatenate(yaw_errs)
    result: dict[str, Any] = {
        "task": "track",
        "episodes": episodes,
        "track_rmse_m": float(np.sqrt(np.mean(all_err ** 2))),
        "track_pos_err_p95_m": float(np.percentile(all_err, 95)),
        "track_yaw_rmse_deg": float(np.sqrt(np.mean(all_yaw ** 2))),
        "success_rate": float(np.mean(success)),
        "crashes": int(np.sum(crashed) + circle_flight.crashed),
        "circle_0p5_rmse_m": float(np.sqrt(np.mean(circle_err ** 2))),
        "circle_0p5_yaw_rmse_deg": float(np.sqrt(np.mean(circle_yaw ** 2))),
        "policy": str(policy_path),
        "observation": controller.policy.observation.to_dict(),
        "integrator": integrator,
        "noise": dataclasses.asdict(flight_conditions.noise),
        "conditions": flight_conditions.to_dict(),
        "trajectory_seed": TRACK_EVAL_SEED_BASE + seed,
    }
    details = {
        "rmse_by_kind_m": {kind: float(np.sqrt(np.mean(np.concatenate(v) ** 2)))
                           for kind, v in per_kind.items()},
        "episodes_by_kind": {kind: len(v) for kind, v in per_kind.items()},
        "circle_0p5_max_err_m": float(circle_err.max()) if circle_err.size else None,
        "pos_err_limit_m": pos_err_limit_m,
        "disturbance_observer": disturbance_observer,
        "wall_s": round(time.perf_counter() - started, 2),
    }
    (out / "eval.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "eval_details.json").write_text(json.dumps(details, indent=2) + "\n")
    logger.info("track eval of %s: %s", policy_path, result)
    return result


# ================================================================== THE TRAINER'S CHECK
def evaluate_batched(
    actor: nn.Module, episodes: int, seed: int, episode_steps: int = 500,
    yaw_step_episodes: int = 16,
) -> dict[str, float]:
    """Fly a deterministic actor in the batched env (noise on, no randomisation, no auto-reset).

    The trainer's in-training check (fast, not PyBullet). Two parts: ``episodes`` level,
    resting starts in the full cylinder with random target yaw (as :func:`evaluate`), and
    ``yaw_step_episodes`` 180° yaw steps at the target.

    Args:
        actor: Maps (B, OBS_DIM) raw observations to mean actions.
        episodes: Random-start episodes (flown in parallel).
        seed: Seed of the starts and the noise.
        episode_steps: Length, control steps (500 = 5 s).
        yaw_step_episodes: 180° yaw-step episodes (0: skip).

    Returns:
        ``success_rate`` (not terminated, final error below the bars of :mod:`training.bars`),
        ``pos_err_p50_m``, ``pos_err_p95_m``, ``att_err_p95_deg``, ``hover_rms_m`` (position
        error RMS over the last second), ``terminated_rate`` and ``yaw180_excursion_m`` (the
        largest position error during the yaw steps).
    """
    cfg = EnvConfig(num_envs=episodes, episode_steps=episode_steps + 1, randomize=False,
                    stagger=False, start_tilt_max_rad=0.0, start_speed_max_m_s=0.0,
                    start_rate_max_rad_s=0.0)
    env = HoverVecEnv(cfg, seed=seed)
    obs, _ = env.reset()
    failed = np.zeros(episodes, dtype=bool)
    sq_err = np.zeros(episodes)
    last_second = 100
    with torch.inference_mode():
        for step in range(episode_steps):
            action = actor(torch.from_numpy(obs)).numpy()
            obs, _, terminated, _, _ = env.step(action)
            failed |= terminated
            if step >= episode_steps - last_second:
                err = env.sim.pos_world_m - env.target_pos_world_m
                sq_err += np.sum(err * err, axis=1)
    err = np.linalg.norm(env.sim.pos_world_m - env.target_pos_world_m, axis=1)
    att = np.degrees(quat_geodesic_angle_rad(env.sim.quat_world_xyzw,
                                             env.target_quat_world_xyzw))
    ok = ~failed & (err < SUCCESS_POS_M) & (att < SUCCESS_ATT_DEG)
    alive = ~failed
    result = {
        "success_rate": float(ok.mean()),
        "pos_err_p50_m": float(np.median(err[alive])) if alive.any() else float("nan"),
        "pos_err_p95_m": float(np.percentile(err[alive], 95)) if alive.any() else float("nan"),
        "att_err_p95_deg": float(np.percentile(att[alive], 95)) if alive.any() else float("nan"),
        "hover_rms_m": float(np.sqrt(np.mean(sq_err[alive]) / last_second))
        if alive.any() else float("nan"),
        "terminated_rate": float(failed.mean()),
        "yaw180_excursion_m": float("nan"),
    }
    if yaw_step_episodes > 0:
        result["yaw180_excursion_m"] = _yaw_step_excursion(actor, yaw_step_episodes, seed)
    return result


def _yaw_step_excursion(actor: nn.Module, episodes: int, seed: int, steps: int = 300) -> float:
    """Largest position error while turning about 180° in place (level, resting start at the
    target): half of the episodes turn 179° one way, half the other (both ways round matter,
    and at exactly 180° the noise picks one)."""
    cfg = EnvConfig(num_envs=episodes, episode_steps=steps + 1, randomize=False, stagger=False,
                    start_radius_m=0.0, start_height_m=0.0)
    env = HoverVecEnv(cfg, seed=seed + 1)
    env.reset()
    start_yaw = env.rng.uniform(-math.pi, math.pi, episodes)
    env.sim.reset(pos_world_m=env.target_pos_world_m,
                  quat_world_xyzw=quat_xyzw_from_yaw_rad(start_yaw),
                  vel_world_m_s=np.zeros((episodes, 3)), omega_body_rad_s=np.zeros((episodes, 3)),
                  motor_rpm=np.full((episodes, 4), env.params.hover_rpm))
    turn = np.where(np.arange(episodes) % 2 == 0, 1.0, -1.0) * (math.pi - math.radians(1.0))
    target_yaw = start_yaw + turn
    env.target_yaw_rad[:] = target_yaw
    env.target_quat_world_xyzw[:] = quat_xyzw_from_yaw_rad(target_yaw)
    obs, _ = env.observations()
    worst = np.zeros(episodes)
    with torch.inference_mode():
        for _ in range(steps):
            obs, _, terminated, _, _ = env.step(actor(torch.from_numpy(obs)).numpy())
            err = np.linalg.norm(env.sim.pos_world_m - env.target_pos_world_m, axis=1)
            worst = np.maximum(worst, np.where(terminated, np.inf, err))
    return float(np.max(worst))


def evaluate_track_batched(
    actor: nn.Module, episodes: int, seed: int, episode_steps: int = 800, settle_steps: int = 200,
) -> dict[str, float]:
    """The tracking task's in-training check: a deterministic ``track`` actor follows random
    trajectories (:mod:`training.trajectories`, every episode moving) in the batched env
    (noise on, no randomisation), starting on the reference.

    Returns:
        ``track_rmse_m`` (position error RMS after ``settle_steps``, alive episodes; NaN if
        none), ``track_yaw_rmse_deg`` and ``track_terminated_rate``.
    """
    cfg = EnvConfig(num_envs=episodes, episode_steps=episode_steps + 1, randomize=False,
                    stagger=False, task="track", track_fraction=1.0, track_start_radius_m=0.0,
                    track_start_yaw_rad=0.0, start_tilt_max_rad=0.0, start_speed_max_m_s=0.0,
                    start_rate_max_rad_s=0.0)
    env = HoverVecEnv(cfg, seed=seed)
    obs, _ = env.reset()
    failed = np.zeros(episodes, dtype=bool)
    sq_pos = np.zeros(episodes)
    sq_yaw = np.zeros(episodes)
    with torch.inference_mode():
        for step in range(episode_steps):
            obs, _, terminated, _, _ = env.step(actor(torch.from_numpy(obs)).numpy())
            failed |= terminated
            if step >= settle_steps:
                err = env.sim.pos_world_m - env.target_pos_world_m
                sq_pos += np.sum(err * err, axis=1)
                yaw_err = wrap_angle_deg(np.degrees(
                    yaw_rad_from_quat_xyzw(env.sim.quat_world_xyzw) - env.target_yaw_rad))
                sq_yaw += yaw_err ** 2
    alive = ~failed
    count = episode_steps - settle_steps
    nan = float("nan")
    return {
        "track_rmse_m": float(np.sqrt(np.mean(sq_pos[alive]) / count)) if alive.any() else nan,
        "track_yaw_rmse_deg": float(np.sqrt(np.mean(sq_yaw[alive]) / count))
        if alive.any() else nan,
        "track_terminated_rate": float(failed.mean()),
    }


def eval_score(result: dict[str, float]) -> tuple[float, float]:
    """Rank of a check (higher is better): success rate first, then minus the worst ratio of a
    precision number to its bar: the hover RMS (:data:`training.bars.HOVER_RMS_M`), the 180°
    yaw-step excursion (:data:`training.bars.YAW_STEP_EXCURSION_M`) and, for the tracking
    task, the tracking RMS (:data:`training.bars.TRACK_RMSE_M`; a crash in the tracking check
    counts as a failed episode)."""
    ratios = [result["hover_rms_m"] / HOVER_RMS_M]
    if math.isfinite(result.get("yaw180_excursion_m", float("nan"))):
        ratios.append(result["yaw180_excursion_m"] / YAW_STEP_EXCURSION_M)
    if "track_rmse_m" in result:
        ratios.append(result["track_rmse_m"] / TRACK_RMSE_M)
        success = min(result["success_rate"], 1.0 - result["track_terminated_rate"])
        worst = max(ratios)
        return (success, -worst if math.isfinite(worst) else -1e9)
    worst = max(ratios)
    return (result["success_rate"], -worst if math.isfinite(worst) else -1e9)


def _plot(steps: dict[str, Flight], finals_pos_m: npt.NDArray[np.float64],
          finals_yaw_deg: npt.NDArray[np.float64], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_pos, ax_yaw) = plt.subplots(1, 2, figsize=(11, 4))
    for axis, name in enumerate(("x", "y", "z")):
        f = steps[f"step_{name}"]
        ax_pos.plot(f.t_s, f.pos_err_world_m[:, axis], label=f"1 m step in {name}")
    ax_pos.axhline(0.0, color="k", lw=0.5)
    ax_pos.set_xlabel("t (s)")
    ax_pos.set_ylabel("position error along the step axis (m)")
    ax_pos.legend()
    ax_pos.grid(True, alpha=0.3)
    for name in ("yaw90", "yaw180"):
        f = steps[name]
        ax_yaw.plot(f.t_s, f.yaw_err_deg, label=f"{name[3:]}° yaw step")
    ax_yaw.axhspan(-YAW_SETTLE_DEG, YAW_SETTLE_DEG, color="tab:green", alpha=0.15)
    ax_yaw.set_xlabel("t (s)")
    ax_yaw.set_ylabel("yaw error (deg)")
    ax_yaw.legend()
    ax_yaw.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "step_responses.png", dpi=110)
    plt.close(fig)

    fig, (ax_p, ax_y) = plt.subplots(1, 2, figsize=(11, 4))
    ax_p.hist(100 * finals_pos_m, bins=40, color="tab:blue")
    ax_p.axvline(100 * SUCCESS_POS_M, color="tab:red", ls="--", label="5 cm")
    ax_p.set_xlabel("final position error after 5 s (cm)")
    ax_p.set_ylabel("episodes")
    ax_p.legend()
    ax_y.hist(finals_yaw_deg, bins=40, color="tab:orange")
    ax_y.axvline(SUCCESS_ATT_DEG, color="tab:red", ls="--", label="3°")
    ax_y.set_xlabel("final |yaw error| after 5 s (deg)")
    ax_y.legend()
    fig.tight_layout()
    fig.savefig(out / "error_histograms.png", dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """``canopy eval [--task hover|track] [--policy FILE] [--episodes N] [--out DIR] [--seed N]
    [--conditions NAME|FILE] [--no-integrator] [--pos-err-limit M] [--no-dob]``."""
    parser = argparse.ArgumentParser(prog="canopy eval", description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default=str(DEFAULT_POLICY_PATH), metavar="NAME|FILE",
                        help="a shipped policy by name (paper_hover, paper_track) or a .pt file "
                             "(default paper_hover)")
    parser.add_argument("--episodes", type=int, default=None,
                        help="random-start episodes (hover, default 200) or random "
                             "trajectories (track, default 50)")
    parser.add_argument("--out", type=Path, default=Path("runs/eval"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--conditions", default=DEFAULT_CONDITIONS, metavar="NAME|FILE.toml",
                        help=f"flight conditions: {', '.join(PRESETS)} or a TOML file "
                             f"(default {DEFAULT_CONDITIONS})")
    parser.add_argument("--task", choices=TASKS, default="hover",
                        help="hover: the still-target tests (default); track: random moving "
                             "references from held-back seeds and a 0.5 m/s circle")
    parser.add_argument("--no-integrator", dest="integrator", action="store_false",
                        help="fly without the controller's position integrator")
    parser.add_argument("--no-dob", dest="disturbance_observer", action="store_false",
                        help="fly without the controller's disturbance feed-forward (RL_DOB_EN "
                             "0; a track policy only)")
    parser.add_argument("--pos-err-limit", type=float, default=POS_ERR_LIMIT_M, metavar="M",
                        help="the largest position error the controller hands the policy, m "
                             f"(RL_POS_ERR_MAX; default {POS_ERR_LIMIT_M:g} as in flight, "
                             "0: none)")
    parser.add_argument("--starts", choices=STARTS, default="perturbed",
                        help="random starts level and at rest, or perturbed as in training "
                             "(tilt, velocity, body rates; default perturbed)")
    ns = parser.parse_args(argv)
    try:
        checked_pos_err_limit_m(ns.pos_err_limit)
    except ValueError as exc:
        parser.error(f"--pos-err-limit: {exc}")
    try:
        ns.policy = policy_path(ns.policy)
    except FileNotFoundError as exc:
        parser.error(str(exc))
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        load_conditions(ns.conditions)
    except ConditionsFileError as exc:
        parser.error(str(exc))
    if ns.task == "track":
        result = evaluate_track(ns.policy, episodes=ns.episodes or 50, seed=ns.seed,
                                out_dir=ns.out, conditions=ns.conditions,
                                integrator=ns.integrator, pos_err_limit_m=ns.pos_err_limit,
                                disturbance_observer=ns.disturbance_observer)
    else:
        result = evaluate(ns.policy, ns.episodes or 200, ns.out, ns.seed,
                          conditions=ns.conditions, starts=ns.starts, integrator=ns.integrator,
                          pos_err_limit_m=ns.pos_err_limit,
                          disturbance_observer=ns.disturbance_observer)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
