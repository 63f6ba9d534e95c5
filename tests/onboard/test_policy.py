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


# ------------------------------------------------------------------ observation kinds
def _save_with_observation(tmp_path: Path, observation: object) -> Path:
    torch.manual_seed(0)
    meta = {} if observation is None else {"observation": observation}
    return save_policy(tmp_path / "p.pt", ActorMlp(), meta)


def test_that_a_policy_without_the_observation_field_is_paper_v1(tmp_path: Path) -> None:
    sut = Policy.load(_save_with_observation(tmp_path, None), single_thread=False)

    assert sut.observation.to_dict() == {"kind": "paper", "version": 1}
    assert Policy.load(DEFAULT_POLICY_PATH, single_thread=False).observation.kind == "paper"


@pytest.mark.parametrize("observation", [{"kind": "track", "version": 7},
                                         {"kind": "pixels", "version": 1}, "track"])
def test_that_a_policy_of_an_unbuilt_observation_is_refused(
    tmp_path: Path, observation: object
) -> None:
    path = _save_with_observation(tmp_path, observation)

    with pytest.raises(ValueError, match="refusing policy"):
        Policy.load(path)


def test_that_a_track_policy_sees_the_reference_velocity_and_a_paper_one_does_not(
    tmp_path: Path,
) -> None:
    track = Policy.load(_save_with_observation(tmp_path, {"kind": "track", "version": 1}),
                        single_thread=False)
    paper = Policy.load(DEFAULT_POLICY_PATH, single_thread=False)
    still = Reference((0.1, -0.2, 1.4))
    moving = Reference((0.1, -0.2, 1.4), vel_world_m_s=(0.5, 0.0, 0.0), yaw_rate_enu_rad_s=0.5)

    def rpm(policy: Policy, reference: Reference) -> tuple[float, ...]:
        return RlController(policy, integrator_enabled=False).compute(_state(), reference, 0.0)

    assert rpm(track, still) != rpm(track, moving)
    assert rpm(paper, still) == rpm(paper, moving)


# ------------------------------------------------------------------ the integrator
def test_that_the_integrator_is_on_by_default_clamped_conditional_and_reset() -> None:
    sut = RlController(integrator_gain_per_s=50.0, integrator_limit_m=0.02)
    near = Reference((0.1 + 0.05, -0.2, 1.4))  # 5 cm east of the state

    assert sut.integrator_enabled
    for _ in range(100):
        sut.compute(_state(), near, 0.0)
    np.testing.assert_allclose(sut.integrator_m, [0.02, 0.0, 0.0])  # clamped
    sut.reset()
    np.testing.assert_array_equal(sut.integrator_m, np.zeros(3))
    sut.compute(_state(), Reference((2.0, -0.2, 1.4)), 0.0)  # far: no integration
    np.testing.assert_array_equal(sut.integrator_m, np.zeros(3))
    sut.compute(_state(), near, 0.0)
    sut.integrator_enabled = False  # RL_INT_EN = 0: off, and cleared
    sut.compute(_state(), near, 0.0)
    np.testing.assert_array_equal(sut.integrator_m, np.zeros(3))
    with pytest.raises(ValueError, match="integrator_gain_per_s"):
        RlController(integrator_gain_per_s=-1.0)
