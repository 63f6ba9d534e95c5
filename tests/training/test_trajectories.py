"""The tracking task's random trajectories and the batched env's moving references."""

from __future__ import annotations

import math

import numpy as np

from onboard.observation import LIN_VEL, TRACK_ACC_LEAD_S
from protocol.frames import rotation_matrix_from_quat_xyzw
from training.env import EnvConfig, HoverVecEnv
from training.reward import reward_terms
from training.trajectories import KINDS, circle, sample_trajectories

CENTER = (0.0, 0.0, 1.5)


def test_that_trajectories_stay_in_the_documented_bounds_and_are_consistent() -> None:
    sut = sample_trajectories(np.random.default_rng(0), CENTER, 2000)
    t = np.linspace(0.0, 20.0, 401)[:, None]

    refs = [sut.at(np.full(len(sut), tk)) for tk in t[:, 0]]
    vel = np.stack([r.vel_world_m_s for r in refs])
    pos = np.stack([r.pos_world_m for r in refs])
    assert set(np.unique(sut.kind)) == set(range(len(KINDS)))
    assert np.max(np.linalg.norm(vel[..., :2], axis=-1)) <= 1.0 + 1e-9
    assert np.max(np.abs(vel[..., 2])) <= 0.3 + 1e-9
    assert np.max(np.abs(sut.yaw_rate_rad_s)) <= math.radians(60.0) + 1e-12
    orbit = sut.kind == KINDS.index("orbit")
    assert np.all((sut.amp_m[orbit, 0, 0] >= 0.3) & (sut.amp_m[orbit, 0, 0] <= 1.5))
    assert np.all(np.abs(pos[..., 2] - 1.5) <= 0.3 + 1e-9)
    hold = sut.kind == KINDS.index("hold")
    assert np.all(vel[:, hold] == 0.0) and np.all(sut.yaw_rate_rad_s[hold] == 0.0)
    # v* and a* are the time derivatives of p* and v*
    h = 1e-5
    a, b = sut.at(np.full(len(sut), 3.0)), sut.at(np.full(len(sut), 3.0 + h))
    np.testing.assert_allclose((b.pos_world_m - a.pos_world_m) / h, a.vel_world_m_s, atol=1e-4)
    np.testing.assert_allclose((b.vel_world_m_s - a.vel_world_m_s) / h, a.acc_world_m_s2,
                               atol=1e-4)


def test_that_the_circle_runs_at_its_speed_and_radius() -> None:
    sut = circle(CENTER, 1.0, 0.5)

    ref = sut.at(np.array([0.0, 1.0, 4.0]))

    np.testing.assert_allclose(np.linalg.norm(ref.pos_world_m[:, :2], axis=1), 1.0)
    np.testing.assert_allclose(np.linalg.norm(ref.vel_world_m_s, axis=1), 0.5)
    np.testing.assert_allclose(ref.pos_world_m[0], (1.0, 0.0, 1.5), atol=1e-12)


def test_that_the_track_env_moves_its_references_and_rewards_the_error_to_them() -> None:
    cfg = EnvConfig(num_envs=256, task="track", stagger=False, obs_noise=None)
    sut = HoverVecEnv(cfg, seed=0)
    obs, _ = sut.reset()
    start_err = np.linalg.norm(sut.sim.pos_world_m - sut.target_pos_world_m, axis=1)
    moving = np.linalg.norm(sut.target_vel_world_m_s, axis=1) > 0.0
    before = sut.target_pos_world_m.copy()

    obs, _, _, _, info = sut.step(np.zeros((256, 4)))

    assert 0.3 < moving.mean() < 0.9  # the track share, the rest hover episodes
    assert np.max(start_err[moving]) <= cfg.track_start_radius_m + 1e-9
    assert np.all(np.linalg.norm(sut.target_pos_world_m[moving] - before[moving], axis=1) > 0.0)
    terms = reward_terms(sut.sim.pos_world_m, sut.sim.vel_world_m_s, sut.sim.quat_world_xyzw,
                         sut.target_pos_world_m, sut.target_quat_world_xyzw, np.zeros((256, 4)),
                         np.zeros((256, 4)), target_vel_world_m_s=sut.target_vel_world_m_s)
    np.testing.assert_allclose(info["reward_terms"]["velocity"], terms["velocity"])
    # the velocity slot is the (leading) velocity error in the body frame
    rot_t = np.swapaxes(rotation_matrix_from_quat_xyzw(sut.sim.quat_world_xyzw), 1, 2)
    lead = sut.target_vel_world_m_s + TRACK_ACC_LEAD_S * sut.target_acc_world_m_s2
    expected = np.einsum("nij,nj->ni", rot_t, sut.sim.vel_world_m_s - lead)
    np.testing.assert_allclose(obs[:, LIN_VEL], expected, atol=1e-6)
