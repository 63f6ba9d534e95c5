"""Throughput of the batched training env beside the PyBullet vehicle, in the same run.

``python -m training.bench [--seconds S] [--num-envs N ...]`` prints (and returns) env steps/s
of :class:`training.env.HoverVecEnv` (dynamics, observations with noise, reward, auto-reset)
and of one :class:`sim_bridge.physics.VehicleSim` (PyBullet, one vehicle, 5 substeps per step,
hover command), and their ratio. The issue asks for both numbers from the same benchmark run.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Sequence

import numpy as np

from protocol.airframe import CRAZYFLIE_21
from sim_bridge.physics import VehicleSim
from training.env import EnvConfig, HoverVecEnv

logger = logging.getLogger(__name__)


def batched_env_steps_per_s(num_envs: int, seconds: float, seed: int = 0) -> float:
    """Env steps/s of :class:`HoverVecEnv` with N environments and random actions."""
    env = HoverVecEnv(EnvConfig(num_envs=num_envs), seed=seed)
    env.reset()
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-0.1, 0.1, (16, num_envs, 4))
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.step(actions[steps % 16])
        steps += 1
    return steps * num_envs / (time.perf_counter() - start)


def pybullet_steps_per_s(seconds: float) -> float:
    """Control steps/s of one PyBullet :class:`VehicleSim` commanded at hover."""
    sim = VehicleSim(CRAZYFLIE_21)
    hover = (CRAZYFLIE_21.hover_rpm,) * 4
    try:
        sim.reset((0.0, 0.0, 1.5), motor_rpm=hover)
        steps = 0
        start = time.perf_counter()
        while time.perf_counter() - start < seconds:
            sim.step(hover)
            steps += 1
        return steps / (time.perf_counter() - start)
    finally:
        sim.close()


def benchmark(seconds: float = 3.0, num_envs: Sequence[int] = (1024, 4096)) -> dict[str, float]:
    """Both throughputs and the ratios, measured back to back.

    Returns:
        ``pybullet_single_steps_per_s``, ``batched_<N>_steps_per_s`` and ``ratio_<N>``.
    """
    result = {"pybullet_single_steps_per_s": pybullet_steps_per_s(seconds)}
    for n in num_envs:
        sps = batched_env_steps_per_s(n, seconds)
        result[f"batched_{n}_steps_per_s"] = sps
        result[f"ratio_{n}"] = sps / result["pybullet_single_steps_per_s"]
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """Print the benchmark as JSON."""
    parser = argparse.ArgumentParser(prog="training.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096])
    ns = parser.parse_args(argv)
    print(json.dumps({k: round(v, 1) for k, v in benchmark(ns.seconds, ns.num_envs).items()},
                     indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
