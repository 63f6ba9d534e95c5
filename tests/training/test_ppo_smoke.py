"""PPO trainer: a CI smoke run (seconds, finite losses, a loadable file), GAE, export, trim."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from onboard.observation import OBS_DIM, POS_ERR
from onboard.policy import DEFAULT_POLICY_PATH, Policy, load_actor
from training.ppo import (
    MAX_AUTO_THREADS,
    ActorCritic,
    FastTanh,
    PpoArgs,
    build_parser,
    compute_gae,
    measure_equilibrium,
    parse_args,
    torch_threads,
    train,
    trim_actor,
)
from training.reward import REWARD_WEIGHTS


def test_that_a_short_training_run_saves_a_policy_that_loads(tmp_path: Path) -> None:
    out = tmp_path / "policy.pt"
    args = PpoArgs(seed=0, minutes=None, steps=64 * 16 * 4, out=out, num_envs=64,
                   rollout_steps=16, minibatch_size=256, epochs=2, eval_every_s=1e9,
                   eval_episodes=8, progress=False)

    meta = train(args)

    assert meta["env_steps"] == 64 * 16 * 4
    assert all(math.isfinite(v) for v in meta["final_losses"].values())
    assert json.loads(out.with_suffix(".json").read_text())["seed"] == 0
    for suffix in ("_train.csv", "_eval.csv", "_reward.png"):
        assert (tmp_path / f"policy{suffix}").exists()
    header = (tmp_path / "policy_train.csv").read_text().splitlines()[0].split(",")
    assert {f"reward/{k}" for k in REWARD_WEIGHTS} <= set(header)
    action = Policy.load(out, single_thread=False).act(np.zeros(OBS_DIM))
    assert action.shape == (4,) and np.all(np.isfinite(action))


def test_that_the_command_line_is_generated_from_the_settings() -> None:
    sut = parse_args(["--seed", "3", "--steps", "5000", "--out", "x/p.pt", "--threads", "2",
                      "--no-progress", "--num-envs", "128", "--no-trim"])

    assert sut == PpoArgs(seed=3, minutes=None, steps=5000, out=Path("x/p.pt"), torch_threads=2,
                          progress=False, num_envs=128, trim=False)
    assert parse_args([]) == PpoArgs()
    assert parse_args(["--minutes", "0.5"]).minutes == 0.5
    assert "Parallel environments N." in build_parser().format_help()
    with pytest.raises(SystemExit):
        parse_args(["--minutes", "1", "--steps", "10"])


def test_that_the_exported_actor_folds_the_observation_normalisation() -> None:
    torch.manual_seed(0)
    sut = ActorCritic(init_log_std=-0.7)
    sut.obs_norm.update(torch.randn(1000, OBS_DIM) * 3.0 + 1.0)
    obs = torch.randn(7, OBS_DIM)

    exported = sut.export_actor()

    torch.testing.assert_close(exported(obs), sut.mean_action(obs), atol=1e-5, rtol=1e-5)


def test_that_the_training_tanh_equals_torch_tanh_and_its_gradient() -> None:
    x = (torch.randn(4096, 64) * 3.0).requires_grad_()
    grad = torch.randn(4096, 64)

    fast, exact = FastTanh()(x), torch.tanh(x)

    torch.testing.assert_close(fast, exact, atol=3e-7, rtol=0.0)
    (g_fast,) = torch.autograd.grad(fast, x, grad)
    (g_exact,) = torch.autograd.grad(exact, x, grad)
    torch.testing.assert_close(g_fast, g_exact, atol=2e-6, rtol=0.0)
    assert torch.all(FastTanh()(torch.tensor([-1e4, 1e4])) == torch.tensor([-1.0, 1.0]))


def test_that_training_uses_the_fast_tanh_and_exports_the_papers_network() -> None:
    sut = ActorCritic(init_log_std=-0.7)

    exported = sut.export_actor()

    assert any(isinstance(m, FastTanh) for m in sut.actor.modules())
    assert any(isinstance(m, FastTanh) for m in sut.critic.modules())
    assert not any(isinstance(m, FastTanh) for m in exported.modules())
    assert sum(isinstance(m, torch.nn.Tanh) for m in exported.modules()) == 2


def test_that_torch_threads_zero_means_one_per_core_within_the_cap(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    assert torch_threads(0) == 2
    monkeypatch.setattr("os.cpu_count", lambda: 64)
    assert torch_threads(0) == MAX_AUTO_THREADS
    assert torch_threads(3) == 3
    with pytest.raises(ValueError, match="torch_threads"):
        torch_threads(-1)


def test_that_gae_matches_a_hand_computation_and_stops_at_episode_ends() -> None:
    rewards = torch.tensor([[1.0], [1.0], [1.0]])
    values = torch.tensor([[0.5], [0.5], [0.5]])
    dones = torch.tensor([[0.0], [1.0], [0.0]])
    last = torch.tensor([2.0])

    adv, ret = compute_gae(rewards, values, dones, last, gamma=0.9, gae_lambda=0.5)

    d2 = 1.0 + 0.9 * 2.0 - 0.5  # last step bootstraps from last value
    d1 = 1.0 - 0.5  # episode ended after step 1: no bootstrap
    d0 = 1.0 + 0.9 * 0.5 - 0.5
    expected = torch.tensor([[d0 + 0.45 * d1], [d1], [d2]])
    torch.testing.assert_close(adv, expected)
    torch.testing.assert_close(ret, expected + values)


@pytest.mark.skipif(not DEFAULT_POLICY_PATH.exists(), reason="no shipped policy yet")
def test_that_the_trim_removes_a_steady_state_offset() -> None:
    actor = load_actor(DEFAULT_POLICY_PATH)
    biased = copy.deepcopy(actor)
    offset = torch.zeros(OBS_DIM)
    offset[POS_ERR] = torch.tensor([0.03, -0.02, 0.01])  # the policy now hovers 3.7 cm off
    with torch.no_grad():
        biased.first_layer.bias.add_(biased.first_layer.weight @ offset)
    before, _ = measure_equilibrium(biased)

    sut, facts = trim_actor(biased)

    after, ok = measure_equilibrium(sut, seed=1)
    assert facts["applied"] and ok
    assert np.linalg.norm(before[POS_ERR]) > 0.02
    assert np.linalg.norm(after[POS_ERR]) < 0.002


def test_that_a_short_track_run_starts_from_the_hover_policy_and_names_its_observation(
    tmp_path: Path,
) -> None:
    out = tmp_path / "track.pt"
    args = PpoArgs(seed=0, minutes=None, steps=64 * 16 * 3, out=out, num_envs=64,
                   rollout_steps=16, minibatch_size=256, epochs=1, eval_every_s=1e9,
                   eval_episodes=8, progress=False, task="track", actor_warmup_iters=1)

    meta = train(args)

    assert meta["task"] == "track" and meta["observation"] == {"kind": "track", "version": 1}
    assert meta["init_policy"] == str(DEFAULT_POLICY_PATH)
    assert math.isfinite(meta["best_eval"]["track_rmse_m"])
    assert Policy.load(out, single_thread=False).observation.kind == "track"
