"""The batched vector environment: shapes, episodes, auto-reset, termination vs truncation."""

from __future__ import annotations

import math

import numpy as np

from onboard.observation import OBS_DIM, POS_ERR, observation_from_state
from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21
from training.env import CRITIC_OBS_DIM, BatchedQuadrotor, EnvConfig, HoverVecEnv


def test_that_reset_and_step_follow_the_vecenv_shape_conventions() -> None:
    sut = HoverVecEnv(EnvConfig(num_envs=8), seed=0)

    obs, info = sut.reset()
    obs2, reward, terminated, truncated, info2 = sut.step(np.zeros((8, 4)))

    assert obs.shape == (8, OBS_DIM) and obs.dtype == np.float32
    assert info["critic_obs"].shape == (8, CRITIC_OBS_DIM)  # type: ignore[union-attr]
    assert obs2.shape == (8, OBS_DIM) and reward.shape == (8,) and reward.dtype == np.float32
    assert terminated.shape == (8,) and terminated.dtype == np.bool_
    assert truncated.shape == (8,) and truncated.dtype == np.bool_
    assert np.all(np.isfinite(obs2)) and np.all(np.isfinite(reward))
    assert set(info2["reward_terms"]) == {  # type: ignore[arg-type]
        "survival", "pos_xy", "pos_z", "velocity", "geodesic", "smoothness"}


def test_that_starts_lie_in_the_documented_cylinder() -> None:
    cfg = EnvConfig(num_envs=2000, randomize=True)
    sut = HoverVecEnv(cfg, seed=1)

    sut.reset()

    err = sut.sim.pos_world_m - sut.target_pos_world_m
    assert np.max(np.hypot(err[:, 0], err[:, 1])) <= cfg.start_radius_m
    assert np.max(np.abs(err[:, 2])) <= cfg.start_height_m / 2
    assert np.max(np.hypot(err[:, 0], err[:, 1])) > 0.9 * cfg.start_radius_m
    assert np.all(np.abs(sut.sim.vel_world_m_s) <= cfg.start_speed_max_m_s)
    assert np.all(np.abs(sut.sim.omega_body_rad_s) <= cfg.start_rate_max_rad_s)
    assert np.min(sut.target_yaw_rad) < -3.0 and np.max(sut.target_yaw_rad) > 3.0
    mass_rel = sut.sim.mass_kg / CRAZYFLIE_21.mass_kg - 1.0
    assert 0.02 < np.max(np.abs(mass_rel)) <= cfg.mass_rel


def test_that_a_time_out_truncates_and_does_not_terminate() -> None:
    cfg = EnvConfig(num_envs=4, episode_steps=5, stagger=False, randomize=False, obs_noise=None,
                    start_radius_m=0.0, start_height_m=0.0, start_tilt_max_rad=0.0,
                    start_speed_max_m_s=0.0, start_rate_max_rad_s=0.0)
    sut = HoverVecEnv(cfg, seed=2)
    sut.reset()

    for _ in range(4):
        _, _, terminated, truncated, _ = sut.step(np.zeros((4, 4)))
        assert not terminated.any() and not truncated.any()
    _, _, terminated, truncated, info = sut.step(np.zeros((4, 4)))

    assert truncated.all() and not terminated.any()
    assert np.all(sut.episode_step == 0)  # auto-reset
    assert info["final_obs"].shape == (4, OBS_DIM)  # type: ignore[union-attr]
    assert np.all(info["episode_length"] == 5)  # type: ignore[operator]


def test_that_falling_terminates_and_auto_resets() -> None:
    cfg = EnvConfig(num_envs=3, stagger=False, randomize=False, obs_noise=None,
                    start_tilt_max_rad=0.0, start_speed_max_m_s=0.0, start_rate_max_rad_s=0.0)
    sut = HoverVecEnv(cfg, seed=3)
    sut.reset()
    ended = np.zeros(3, dtype=bool)

    for _ in range(300):  # motors at half hover speed: the vehicle falls
        _, _, terminated, truncated, _ = sut.step(-np.ones((3, 4)))
        assert not truncated.any()
        ended |= terminated

    assert ended.all()


def test_that_the_staggered_clocks_spread_the_time_outs() -> None:
    sut = HoverVecEnv(EnvConfig(num_envs=256), seed=4)

    sut.reset()

    assert len(np.unique(sut.episode_step)) > 100


def test_that_the_env_observation_is_the_flight_observation_of_the_same_state() -> None:
    cfg = EnvConfig(num_envs=5, obs_noise=None)
    sut = HoverVecEnv(cfg, seed=5)
    sut.reset()
    sut.step(np.full((5, 4), 0.1))

    obs, _ = sut.observations()

    for i in range(5):
        state = sut.sim.state(i)
        expected = observation_from_state(state, sut.target_pos_world_m[i],
                                          float(sut.target_yaw_rad[i]), sut.last_action[i])
        np.testing.assert_allclose(obs[i], expected, atol=1e-6)


def test_that_zero_action_hovers_the_nominal_vehicle() -> None:
    sut = BatchedQuadrotor(2)
    hover = CRAZYFLIE_21.hover_rpm
    sut.reset(pos_world_m=np.zeros((2, 3)) + 1.0, quat_world_xyzw=[[0, 0, 0, 1]] * 2,
              vel_world_m_s=np.zeros((2, 3)), omega_body_rad_s=np.zeros((2, 3)),
              motor_rpm=np.full((2, 4), hover))

    for _ in range(100):
        sut.step(np.full((2, 4), hover))

    np.testing.assert_allclose(sut.pos_world_m, 1.0, atol=1e-9)


def test_that_a_motor_free_fall_follows_half_g_t_squared() -> None:
    sut = BatchedQuadrotor(1)
    sut.reset(pos_world_m=[[0, 0, 10.0]], quat_world_xyzw=[[0, 0, 0, 1]],
              vel_world_m_s=[[0, 0, 0]], omega_body_rad_s=[[0, 0, 0]], motor_rpm=[[0] * 4])
    steps = 100

    for _ in range(steps):
        sut.step(np.zeros((1, 4)))

    t = steps * CONTROL_DT_S
    # semi-implicit Euler over n substeps: ½·g·t²·(1 + 1/n)
    n = round(t / (CONTROL_DT_S / 5))
    expected_drop = 0.5 * CRAZYFLIE_21.gravity_m_s2 * t * t * (1 + 1 / n)
    assert math.isclose(10.0 - sut.pos_world_m[0, 2], expected_drop, rel_tol=1e-9)
    assert abs(sut.pos_world_m[0, POS_ERR][0]) < 1e-12


def test_that_a_still_episode_after_a_moving_one_starts_about_the_still_target() -> None:
    """track: an episode that gets a still reference must not inherit the previous episode's
    moving p*, v*, a* or ψ̇* (neither for its start position nor for its first observation)."""
    cfg = EnvConfig(num_envs=64, task="track", track_fraction=1.0, stagger=False,
                    episode_steps=50)
    sut = HoverVecEnv(cfg, seed=1)
    sut.reset()
    for _ in range(40):  # the references move away from the centre
        sut.step(np.zeros((64, 4)))
    assert np.abs(sut.target_vel_world_m_s).max() > 0.05
    sut.config = EnvConfig(num_envs=64, task="track", track_fraction=0.0, stagger=False,
                           episode_steps=50, start_radius_m=0.5, start_height_m=0.4)
    sut.start_scale = 1.0
    sut._sample_starts(np.arange(64))  # every new episode is still

    centre = np.asarray(cfg.target_pos_world_m)
    assert np.allclose(sut.target_pos_world_m, centre)
    assert np.all(sut.target_vel_world_m_s == 0.0) and np.all(sut.target_acc_world_m_s2 == 0.0)
    assert np.all(sut.target_yaw_rate_rad_s == 0.0)
    offsets = sut.sim.pos_world_m - centre
    assert np.all(np.hypot(offsets[:, 0], offsets[:, 1]) <= 0.5 + 1e-9)
    assert np.all(np.abs(offsets[:, 2]) <= 0.2 + 1e-9)


def test_that_a_seeded_track_reset_does_not_depend_on_the_episodes_before_it() -> None:
    sut = HoverVecEnv(EnvConfig(num_envs=64, task="track", stagger=False), seed=0)

    first, _ = sut.reset(seed=5)
    start = sut.sim.pos_world_m.copy()
    sut.reset(seed=6)  # other episodes in between: other moving references, other holds
    again, _ = sut.reset(seed=5)

    assert np.array_equal(first, again)
    assert np.array_equal(start, sut.sim.pos_world_m)
    # the still references of the new episodes hold the target from their first observation
    still = np.all(sut.target_vel_world_m_s == 0.0, axis=1)
    assert still.any() and np.all(sut.target_pos_world_m[still] == EnvConfig().target_pos_world_m)
