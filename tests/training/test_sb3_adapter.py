"""The SB3 VecEnv adapter of the benchmark (skipped without the optional ``sb3`` extra)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from onboard.observation import OBS_DIM
from training.env import EnvConfig, HoverVecEnv
from training.sb3_adapter import HoverSb3VecEnv


def test_that_finished_episodes_carry_their_last_observation_and_time_out_flag() -> None:
    env = HoverVecEnv(EnvConfig(num_envs=8, episode_steps=3, stagger=False), seed=0)
    sut = HoverSb3VecEnv(env, reward_scale=0.1)
    sut.seed(0)
    obs = sut.reset()
    assert obs.shape == (8, OBS_DIM)

    for _ in range(3):
        obs, rew, done, infos = sut.step(np.zeros((8, 4), dtype=np.float32))

    assert done.all() and rew.shape == (8,) and np.all(rew <= 0.101 + 1e-6)
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert all(info["terminal_observation"].shape == (OBS_DIM,) for info in infos)
    assert all(info["episode"]["l"] == 3 for info in infos)
