"""``canopy eval``: fly a policy in the PyBullet vehicle, in-process, with observation noise on.

The same cores as the SIL fly here: :class:`sim_bridge.physics.VehicleSim` (PyBullet, 500 Hz,
motor lag) and :class:`onboard.policy.RlController` (the shared observation builder, the
policy, the shared action mapping), with the paper's observation noise
(:data:`onboard.observation.PAPER_NOISE`). No randomisation of the vehicle: it is the nominal
Crazyflie of :mod:`protocol.airframe`.

Tests flown (target at ``TARGET_POS_WORLD_M``, world ENU):

- **random starts** (``episodes`` of them, 5 s each): position uniform in the training
  cylinder (radius 2 m, height 2 m, centred on the target), level, at rest, rotors at hover,
  random yaw, target yaw uniform in [−180°, 180°). Success: no crash, and after 5 s the
  position error is below 5 cm and the attitude error (geodesic, yaw included) below 3°.
  A crash is a collision, a position error above 3 m, or a flip (body z below the horizon).
- **hover**: start at the target, 10 s; RMS position and yaw error over the last 5 s
  (``HOVER_RUNS`` runs with different target yaws, pooled).
- **yaw steps**: start at the target with yaw = target + 90° and + 180°, 5 s; settle time =
  the first time after which the yaw error stays within 3°; excursion = the largest position
  error during the run.
- **1 m steps** in x, y and z: start 1 m short of the target along the axis, 5 s;
  overshoot = how far past the target the vehicle goes along the step direction (worst axis).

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

from onboard.controllers.base import Reference
from onboard.observation import PAPER_NOISE
from onboard.policy import DEFAULT_POLICY_PATH, Policy, RlController
from protocol.airframe import CONTROL_RATE_HZ, CRAZYFLIE_21
from sim_bridge.physics import VehicleSim

logger = logging.getLogger(__name__)

TARGET_POS_WORLD_M = (0.0, 0.0, 1.5)
"""Target of every test, world ENU, m (as in training)."""
EPISODE_S = 5.0
"""Length of a random-start episode and of a step test, s."""
HOVER_S = 10.0
"""Length of a hover run, s (RMS over its second half)."""
HOVER_RUNS = 4
"""Hover runs (target yaws 0°, 90°, 180°, −90°)."""
SUCCESS_POS_M = 0.05
"""Final position error of a successful episode, m."""
SUCCESS_ATT_DEG = 3.0
"""Final attitude error of a successful episode, deg."""
CRASH_POS_ERR_M = 3.0
"""Position error counted as a crash (the training termination), m."""
YAW_SETTLE_DEG = 3.0
"""Yaw band of the settle time, deg."""

EVAL_KEYS = (
    "episodes", "success_rate", "final_pos_err_p50_m", "final_pos_err_p95_m",
    "final_yaw_err_p95_deg", "hover_pos_rms_m", "hover_yaw_rms_deg", "yaw180_settle_s",
    "yaw180_pos_excursion_m", "step_1m_overshoot_m", "crashes", "policy", "noise",
)
"""The keys of ``eval.json`` (issue 4, item 7)."""


def _quat_from_yaw(yaw_rad: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw_rad / 2.0), math.cos(yaw_rad / 2.0))


def _wrap_deg(angle_deg: npt.ArrayLike) -> npt.NDArray[np.float64]:
    a = np.asarray(angle_deg, dtype=np.float64)
    return (a + 180.0) % 360.0 - 180.0


def _yaw_deg(quat_xyzw: Sequence[float]) -> float:
    x, y, z, w = quat_xyzw
    return math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _att_err_deg(quat_xyzw: Sequence[float], target_yaw_rad: float) -> float:
    tx, ty, tz, tw = _quat_from_yaw(target_yaw_rad)
    dot = abs(tx * quat_xyzw[0] + ty * quat_xyzw[1] + tz * quat_xyzw[2] + tw * quat_xyzw[3])
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


@dataclasses.dataclass(slots=True)
class Flight:
    """One flown test: time series at 100 Hz (after each control tick).

    Attributes:
        t_s: (K,) sim time, s.
        pos_err_world_m: (K, 3) position minus target, world ENU, m.
        yaw_err_deg: (K,) yaw minus target yaw, wrapped to [−180, 180), deg.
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
) -> Flight:
    """Fly one test in the PyBullet vehicle from a level, resting start with rotors at hover.

    Args:
        sim: The vehicle (reset here).
        controller: The RL controller (reset here).
        start_pos_world_m: Start position, world ENU, m.
        start_yaw_rad: Start yaw, ENU, rad.
        target_yaw_rad: Reference yaw, ENU, rad.
        duration_s: Flight time, s.
        target_pos_world_m: Reference position, world ENU, m.

    Returns:
        The time series; the flight stops early on a crash.
    """
    hover = (sim.params.hover_rpm,) * 4
    state = sim.reset(start_pos_world_m, start_yaw_rad, motor_rpm=hover)
    controller.reset()
    reference = Reference(target_pos_world_m, target_yaw_rad)
    target = np.asarray(target_pos_world_m)
    steps = round(duration_s * CONTROL_RATE_HZ)
    t_s, pos_err, yaw_err, att_err = [], [], [], []
    crashed = False
    target_yaw_deg = math.degrees(target_yaw_rad)
    for _ in range(steps):
        state = sim.step(controller.compute(state, reference, state.t_sim_s))
        truth = sim.true_state()
        err = np.asarray(truth.pos_world_m) - target
        q = truth.quat_world_xyzw
        t_s.append(truth.t_sim_s)
        pos_err.append(err)
        yaw_err.append(float(_wrap_deg(_yaw_deg(q) - target_yaw_deg)))
        att_err.append(_att_err_deg(q, target_yaw_rad))
        body_z_up = 1.0 - 2.0 * (q[0] * q[0] + q[1] * q[1])
        if truth.collision or np.linalg.norm(err) > CRASH_POS_ERR_M or body_z_up < 0.0:
            crashed = True
            break
    return Flight(np.asarray(t_s), np.asarray(pos_err), np.asarray(yaw_err),
                  np.asarray(att_err), crashed)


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
) -> dict[str, Any]:
    """Evaluate a policy in PyBullet and write ``eval.json``, details and plots to ``out_dir``.

    Args:
        policy_path: Weights file (:func:`onboard.policy.save_policy` format).
        episodes: Random-start episodes.
        out_dir: Output folder (created).
        seed: Seed of the starts and of the observation noise.

    Returns:
        The contents of ``eval.json`` (keys :data:`EVAL_KEYS`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    noise_rng = np.random.default_rng([seed, 1])
    controller = RlController(Policy.load(policy_path), CRAZYFLIE_21, noise=PAPER_NOISE,
                              rng=noise_rng)
    sim = VehicleSim(CRAZYFLIE_21)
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
            flight = fly(sim, controller, start_pos_world_m=tuple(start),  # type: ignore[arg-type]
                         start_yaw_rad=rng.uniform(-math.pi, math.pi),
                         target_yaw_rad=rng.uniform(-math.pi, math.pi), duration_s=EPISODE_S)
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
            yaw = wrap_rad(k * math.pi / 2.0)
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
            steps[f"step_{name}"] = fly(sim, controller, start_pos_world_m=tuple(start),  # type: ignore[arg-type]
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
        "noise": dataclasses.asdict(PAPER_NOISE),
    }
    details = {
        "seed": seed,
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


def wrap_rad(angle_rad: float) -> float:
    """Wrap an angle to [−π, π), rad."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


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
    """``canopy eval [--policy FILE] [--episodes N] [--out DIR] [--seed N]``."""
    parser = argparse.ArgumentParser(prog="canopy eval", description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, default=DEFAULT_POLICY_PATH)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--out", type=Path, default=Path("runs/eval"))
    parser.add_argument("--seed", type=int, default=0)
    ns = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    result = evaluate(ns.policy, ns.episodes, ns.out, ns.seed)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
