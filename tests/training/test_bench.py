"""python -m training.bench: the env/PyBullet throughputs and the trainer's profile."""

from __future__ import annotations

import json

import pytest
import torch

from training import bench, ppo


def test_that_the_trainer_profile_times_every_phase_of_an_iteration() -> None:
    small = ppo.PpoArgs(num_envs=64, rollout_steps=8, minibatch_size=256, epochs=1)

    sut = bench.trainer_profile(1, threads=1, settings=small)

    assert set(sut) == {"steps_per_s", "env_ms", "rollout_torch_ms", "gae_ms", "update_ms"}
    assert all(v > 0 for v in sut.values())
    assert torch.get_num_threads() >= 1


def test_that_the_before_set_up_flies_torch_tanh() -> None:
    agent = ppo.ActorCritic(-0.7)

    ppo.swap_tanh(agent, fast=False)

    assert not any(isinstance(m, ppo.FastTanh) for m in agent.modules())
    assert sum(isinstance(m, torch.nn.Tanh) for m in agent.modules()) == 4


def test_that_the_command_prints_the_throughputs_and_the_speedup(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bench, "trainer_profile", lambda iterations, **kw: {
        "steps_per_s": 2.0 if kw.get("fast_tanh", True) else 1.0, "env_ms": 1.0,
        "rollout_torch_ms": 1.0, "gae_ms": 1.0, "update_ms": 1.0})

    assert bench.main(["--seconds", "0.05", "--num-envs", "16", "--iterations", "1"]) == 0

    out = json.loads(capsys.readouterr().out)
    assert out["trainer_speedup"] == 2.0
    assert out["batched_16_steps_per_s"] > 0 and out["pybullet_single_steps_per_s"] > 0
    with pytest.raises(SystemExit):
        bench.main(["--iterations", "-1"])
