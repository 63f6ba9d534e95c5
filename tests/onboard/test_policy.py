"""The RL policy: network shape, weights file round trip, deterministic action, controller."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import torch

from onboard.controllers.base import Controller, Reference
from onboard.observation import OBS_DIM
from onboard.policy import (
    DEFAULT_POLICY_PATH,
    ActorMlp,
    Policy,
    RlController,
    load_actor,
    load_metadata,
    save_policy,
)
from protocol.airframe import CRAZYFLIE_21
from protocol.messages import VehicleState


def _state() -> VehicleState:
    hover = (CRAZYFLIE_21.hover_rpm,) * 4
    return VehicleState(0, 0.0, (0.1, -0.2, 1.4), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                        (0.0, 0.0, 0.0), hover)


def test_that_the_actor_is_the_papers_17_64_64_4_tanh_mlp() -> None:
    sut = ActorMlp()

    shapes = [tuple(p.shape) for p in sut.parameters()]

    assert shapes == [(64, 17), (64,), (64, 64), (64,), (4, 64), (4,)]
    assert sum(isinstance(m, torch.nn.Tanh) for m in sut.modules()) == 2


def test_that_a_saved_policy_loads_with_the_same_actions(tmp_path: Path) -> None:
    torch.manual_seed(0)
    actor = ActorMlp()
    path = save_policy(tmp_path / "p.pt", actor, {"seed": 3})
    obs = np.random.default_rng(0).normal(size=(5, OBS_DIM))

    sut = Policy.load(path)

    with torch.no_grad():
        expected = np.clip(actor(torch.tensor(obs, dtype=torch.float32)).numpy(), -1, 1)
    np.testing.assert_allclose(sut.act(obs), expected, atol=1e-6)
    assert sut.act(obs[0]).shape == (4,)
    assert load_metadata(path) == {"seed": 3}
    assert path.stat().st_size < 1_000_000


def test_that_a_foreign_file_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "x.pt"
    torch.save({"hello": 1}, path)

    with pytest.raises(ValueError, match="not a canopy-policy"):
        load_actor(path)


def test_that_the_rl_controller_implements_the_controller_interface_deterministically(
    tmp_path: Path,
) -> None:
    torch.manual_seed(1)
    path = save_policy(tmp_path / "p.pt", ActorMlp())
    sut = RlController(Policy.load(path))
    reference = Reference((0.0, 0.0, 1.5), 0.3)

    first = sut.compute(_state(), reference, 0.0)
    sut.reset()
    again = sut.compute(_state(), reference, 0.0)

    assert isinstance(sut, Controller)
    assert first == again
    assert all(0.5 * CRAZYFLIE_21.hover_rpm <= r <= 1.5 * CRAZYFLIE_21.hover_rpm for r in first)


@pytest.mark.skipif(not DEFAULT_POLICY_PATH.exists(), reason="no shipped policy yet")
def test_that_the_shipped_policy_loads_and_is_small() -> None:
    sut = Policy.load(DEFAULT_POLICY_PATH)

    action = sut.act(np.zeros(OBS_DIM))

    assert action.shape == (4,) and np.all(np.isfinite(action))
    assert DEFAULT_POLICY_PATH.stat().st_size < 1_000_000
    assert load_metadata(DEFAULT_POLICY_PATH)["seed"] is not None


def test_that_one_inference_takes_well_under_a_millisecond() -> None:
    sut = Policy(ActorMlp())
    obs = np.zeros(OBS_DIM)
    for _ in range(50):
        sut.act(obs)

    start = time.perf_counter()
    for _ in range(500):
        sut.act(obs)
    per_call_s = (time.perf_counter() - start) / 500

    assert per_call_s < 1e-3  # the benchmark target is 50 µs; CI machines vary
