"""The gymnasium views of the batched env: registration, env checker, vector autoreset, SB3."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from onboard.observation import OBS_DIM
from training.env import CRITIC_OBS_DIM
from training.gym import ENV_IDS, HOVER_ID, TRACK_ID, CrazyflieEnv, CrazyflieVectorEnv

UNBOUNDED_OBSERVATION = "observation space m"
"""The env checker's only notes ("A Box observation space minimum/maximum value is infinity"):
the velocities in the observation have no bound, so neither has its Box."""


def test_that_importing_training_gym_registers_the_hover_and_track_envs() -> None:
    for env_id, task in ((HOVER_ID, "hover"), (TRACK_ID, "track")):
        spec = gymnasium.spec(env_id)
        assert spec.kwargs == {"task": task} and spec.vector_entry_point is not None
    assert set(ENV_IDS) == {"canopy/CrazyflieHover-v0", "canopy/CrazyflieTrack-v0"}


@pytest.mark.parametrize("env_id", [HOVER_ID, TRACK_ID])
def test_that_each_registered_env_passes_gymnasiums_env_checker(env_id: str) -> None:
    env = gymnasium.make(env_id)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # raises on any failed check

    assert isinstance(env.unwrapped, CrazyflieEnv)
    assert env.unwrapped.env.config.task == ENV_IDS[env_id]
    notes = [str(w.message) for w in caught]
    assert all(UNBOUNDED_OBSERVATION in note for note in notes), notes
    env.close()


def test_that_a_single_episode_ends_on_its_last_observation() -> None:
    env = gymnasium.make(HOVER_ID, episode_steps=3, obs_noise=None, randomize=False,
                         reward_scale=0.1)
    obs, info = env.reset(seed=0)
    assert obs.shape == (OBS_DIM,) and info["critic_obs"].shape == (CRITIC_OBS_DIM,)

    steps = [env.step(np.zeros(4, dtype=np.float32)) for _ in range(3)]

    assert [(s[2], s[3]) for s in steps] == [(False, False), (False, False), (False, True)]
    last, previous = steps[-1][0], steps[-2][0]
    # the ended episode's own last observation, not the next episode's first
    assert np.max(np.abs(last[:3] - previous[:3])) < 0.05
    sut = env.unwrapped
    assert isinstance(sut, CrazyflieEnv)
    assert not np.array_equal(last, sut.env.observations()[0][0])
    assert all(0.0 < float(s[1]) <= 0.101 + 1e-6 for s in steps)  # the paper's reward × 0.1


def test_that_make_vec_gives_the_batched_env_with_same_step_autoreset() -> None:
    envs = gymnasium.make_vec(TRACK_ID, num_envs=8, episode_steps=3, stagger=False)
    assert isinstance(envs, CrazyflieVectorEnv) and envs.num_envs == 8
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP

    obs, info = envs.reset(seed=3)
    assert obs.shape == (8, OBS_DIM) and obs in envs.observation_space
    assert info["critic_obs"].shape == (8, CRITIC_OBS_DIM) and info["_critic_obs"].all()
    envs.action_space.seed(3)
    for _ in range(3):
        obs, rew, terminated, truncated, info = envs.step(envs.action_space.sample())

    done = terminated | truncated
    assert done.all() and rew.shape == (8,) and obs in envs.observation_space
    assert np.array_equal(info["_final_obs"], done) and info["_final_info"].all()
    assert all(info["final_obs"][i].shape == (OBS_DIM,) for i in range(8))
    episode = info["final_info"]["episode"]
    assert np.all(episode["l"][truncated] == 3) and np.all(episode["l"] >= 1)
    assert np.all(np.isfinite(episode["r"]))
    assert set(info["reward_terms"]) >= {"survival", "pos_xy", "_survival"}
    envs.close()


def test_that_a_seeded_vector_reset_repeats() -> None:
    envs = gymnasium.make_vec(HOVER_ID, num_envs=4)
    assert isinstance(envs, CrazyflieVectorEnv)

    first, _ = envs.reset(seed=11)
    envs.step(np.zeros((4, 4), dtype=np.float32))
    again, _ = envs.reset(seed=[11, 12, 13, 14])  # one Generator for the batch: the first seed

    assert np.array_equal(first, again)


@pytest.mark.filterwarnings("ignore:.*render_mode='rgb_array'")  # SB3's default ask; unused
def test_that_sb3_ppo_runs_a_few_updates_on_the_registered_env() -> None:
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = PPO("MlpPolicy", HOVER_ID, n_steps=64, batch_size=32, n_epochs=2, seed=0,
                    device="cpu", policy_kwargs={"net_arch": [32, 32]})
        before = [p.detach().clone() for p in model.policy.parameters()]
        model.learn(total_timesteps=192)
    finally:
        torch.set_num_threads(threads)

    assert model.num_timesteps == 192
    assert model._n_updates == 3 * 2  # three rollouts of 64 steps, two epochs each
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters(),
                                                     strict=True))
    assert model.env is not None
    assert model.env.get_attr("spec")[0].id == HOVER_ID
