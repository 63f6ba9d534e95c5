"""Throughput of the batched training env beside the PyBullet vehicle, and of the trainer.

``python -m training.bench [--seconds S] [--num-envs N ...] [--iterations K]`` prints (and
returns) env steps/s of :class:`training.env.HoverVecEnv` (dynamics, observations with noise,
reward, auto-reset) and of one :class:`sim_bridge.physics.VehicleSim` (PyBullet, one vehicle,
5 substeps per step, hover command), and their ratio; then the trainer's profile
(:func:`trainer_profile`: K PPO iterations with the default settings, the time per iteration in
the env, the rollout's torch part, GAE and the update) for the default set-up and, in the same
run, for the one before the profiling work (one torch thread, ``torch.tanh``), and the ratio.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from collections.abc import Sequence

import numpy as np
import torch

from protocol.airframe import CRAZYFLIE_21
from sim_bridge.physics import VehicleSim
from training import ppo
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


def trainer_profile(iterations: int = 10, *, threads: int = 0, fast_tanh: bool = True,
                    seed: int = 0, settings: ppo.PpoArgs | None = None) -> dict[str, float]:
    """Time ``iterations`` PPO iterations of the default hover run (after one warm-up).

    Args:
        iterations: Iterations timed (each: rollout of T × N steps, GAE, update).
        threads: torch threads (:func:`training.ppo.torch_threads`; 0: one per core).
        fast_tanh: The training tanh (:class:`training.ppo.FastTanh`) or ``torch.tanh``.
        seed: Seed of torch and of the env.
        settings: The run's sizes and hyper-parameters (default: :class:`~training.ppo.PpoArgs`'
            defaults; ``torch_threads`` is ``threads``).

    Returns:
        ``steps_per_s`` (env steps per wall second over the timed iterations) and the ms per
        iteration of ``env_ms``, ``rollout_torch_ms`` (sampling, log-probabilities, values),
        ``gae_ms`` and ``update_ms``.
    """
    a = dataclasses.replace(settings or ppo.PpoArgs(), torch_threads=threads, progress=False)
    previous = torch.get_num_threads()
    torch.set_num_threads(ppo.torch_threads(threads))
    torch.manual_seed(seed)
    try:
        env = HoverVecEnv(EnvConfig(num_envs=a.num_envs, randomize=a.randomize,
                                    at_target_fraction=a.at_target_fraction), seed=seed)
        env.start_scale = a.curriculum_start_scale
        agent = ppo.ActorCritic(a.init_log_std)
        if not fast_tanh:
            ppo.swap_tanh(agent, fast=False)
        optimizer = torch.optim.Adam(
            [{"params": [*agent.actor.parameters(), agent.log_std]},
             {"params": list(agent.critic.parameters())}], lr=a.lr_start, eps=1e-5)
        buf = ppo.RolloutBuffer.zeros(a.rollout_steps, a.num_envs)
        obs_np, info = env.reset()
        obs = torch.from_numpy(obs_np)
        cobs = torch.from_numpy(info["critic_obs"])
        agent.critic_norm.update(cobs)
        agent.obs_norm.update(obs)
        spent = dict.fromkeys(("env", "rollout", "gae", "update"), 0.0)
        step = env.step

        def timed_step(action: np.ndarray) -> tuple[object, ...]:
            t = time.perf_counter()
            out = step(action)
            spent["env"] += time.perf_counter() - t
            return out

        env.step = timed_step  # type: ignore[method-assign,assignment]
        start = 0.0
        for it in range(iterations + 1):
            if it == 1:  # the first iteration warms up allocators and caches
                spent = dict.fromkeys(spent, 0.0)
                start = time.perf_counter()
            t0 = time.perf_counter()
            obs, cobs, last, _ = ppo.collect_rollout(agent, env, buf, obs=obs, cobs=cobs, a=a)
            t1 = time.perf_counter()
            adv, ret = ppo.compute_gae(buf.rew, buf.val, buf.done, last, gamma=a.gamma,
                                       gae_lambda=a.gae_lambda)
            t2 = time.perf_counter()
            ppo.ppo_update(agent, optimizer, buf, advantages=adv, returns=ret, a=a)
            t3 = time.perf_counter()
            spent["rollout"] += t1 - t0
            spent["gae"] += t2 - t1
            spent["update"] += t3 - t2
        wall = time.perf_counter() - start
    finally:
        torch.set_num_threads(previous)
    per_it = 1e3 / iterations
    return {"steps_per_s": iterations * a.rollout_steps * a.num_envs / wall,
            "env_ms": spent["env"] * per_it,
            "rollout_torch_ms": (spent["rollout"] - spent["env"]) * per_it,
            "gae_ms": spent["gae"] * per_it, "update_ms": spent["update"] * per_it}


def benchmark(seconds: float = 3.0, num_envs: Sequence[int] = (1024, 4096),
              iterations: int = 10) -> dict[str, float]:
    """Both throughputs and the ratios, measured back to back.

    Returns:
        ``pybullet_single_steps_per_s``, ``batched_<N>_steps_per_s`` and ``ratio_<N>``; with
        ``iterations`` > 0 also ``trainer_<key>`` (:func:`trainer_profile`, the defaults),
        ``trainer_before_<key>`` (one thread, ``torch.tanh``) and ``trainer_speedup``.
    """
    result = {"pybullet_single_steps_per_s": pybullet_steps_per_s(seconds)}
    for n in num_envs:
        sps = batched_env_steps_per_s(n, seconds)
        result[f"batched_{n}_steps_per_s"] = sps
        result[f"ratio_{n}"] = sps / result["pybullet_single_steps_per_s"]
    if iterations > 0:
        now = trainer_profile(iterations)
        before = trainer_profile(iterations, threads=1, fast_tanh=False)
        result |= {f"trainer_{k}": v for k, v in now.items()}
        result |= {f"trainer_before_{k}": v for k, v in before.items()}
        result["trainer_speedup"] = now["steps_per_s"] / before["steps_per_s"]
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """Print the benchmark as JSON."""
    parser = argparse.ArgumentParser(prog="training.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096])
    parser.add_argument("--iterations", type=int, default=10,
                        help="PPO iterations of each trainer profile (0: skip it)")
    ns = parser.parse_args(argv)
    if ns.iterations < 0:
        parser.error("--iterations must be ≥ 0")
    result = benchmark(ns.seconds, ns.num_envs, ns.iterations)
    print(json.dumps({k: round(v, 3 if k == "trainer_speedup" else 1)
                      for k, v in result.items()}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
