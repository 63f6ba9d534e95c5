"""The RL policy: network shape, weights file round trip, deterministic action, controller."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import torch

from onboard.action import action_to_rpm
from onboard.controllers.base import Controller, Reference
from onboard.disturbance import DisturbanceObserver
from onboard.observation import OBS_DIM, PAPER_NOISE, observation_from_state
from onboard.policy import (
    DEFAULT_POLICY_PATH,
    INTEGRATOR_ACTIVE_ERR_M,
    INTEGRATOR_ACTIVE_VEL_ERR_M_S,
    POS_ERR_LIMIT_M,
    ActorMlp,
    Policy,
    RlController,
    load_actor,
    load_metadata,
    policy_path,
    save_policy,
)
from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21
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


# ------------------------------------------------------------------ the reference governor
def test_that_a_far_reference_is_seen_at_the_limit_along_the_line_to_it() -> None:
    # The state is at (0.1, -0.2, 1.4); 3 m east and 4 m up is 5 m away (a 3-4-5 triangle).
    far = Reference((3.1, -0.2, 5.4), 0.3, vel_world_m_s=(0.2, 0.0, 0.0))
    at_limit = Reference((0.1 + 0.6 * 1.5, -0.2, 1.4 + 0.8 * 1.5), 0.3,
                         vel_world_m_s=(0.2, 0.0, 0.0))
    near = Reference((0.1 + 0.3, -0.2, 1.4 + 0.4), 0.3)  # 0.5 m: within the limit

    def rpm(limit_m: float, reference: Reference) -> tuple[float, ...]:
        sut = RlController(integrator_enabled=False, pos_err_limit_m=limit_m)
        return sut.compute(_state(), reference, 0.0)

    np.testing.assert_allclose(rpm(1.5, far), rpm(0.0, at_limit), rtol=0.0, atol=1e-9)
    assert rpm(1.5, near) == rpm(0.0, near)  # inside the limit: untouched
    assert rpm(0.0, far) != rpm(0.0, at_limit)  # 0: no limit, the whole error is seen
    assert RlController().pos_err_limit_m == POS_ERR_LIMIT_M == 1.0  # on by default


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_that_a_bad_error_limit_is_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="pos_err_limit_m"):
        RlController(pos_err_limit_m=bad)
    sut = RlController()
    with pytest.raises(ValueError, match="pos_err_limit_m"):
        sut.pos_err_limit_m = bad
    assert sut.pos_err_limit_m == POS_ERR_LIMIT_M


def test_that_a_non_finite_state_still_reaches_the_monitor_as_non_finite() -> None:
    hover = (CRAZYFLIE_21.hover_rpm,) * 4
    broken = VehicleState(0, 0.0, (float("nan"), -0.2, 1.4), (0.0, 0.0, 0.0),
                          (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), hover)

    out = RlController().compute(broken, Reference((3.0, 0.0, 1.0)), 0.0)  # 2.9 m away

    assert not any(np.isfinite(out))  # the runtime-assurance monitor sees it


# ------------------------------------------------------------------ the one-observation path
def _torch_reference(actor: ActorMlp, obs: np.ndarray) -> np.ndarray:
    """The torch actor's clipped mean action, float32, the module called as in training."""
    with torch.no_grad():
        return np.clip(actor(torch.tensor(obs, dtype=torch.float32)).numpy(), -1.0, 1.0)


@pytest.mark.parametrize("weights", ["random", "paper_hover", "paper_track"])
def test_that_the_single_forward_equals_the_torch_actor(weights: str) -> None:
    if weights == "random":
        torch.manual_seed(4)
        actor = ActorMlp()
    else:
        actor = load_actor(policy_path(weights))
    sut = Policy(actor, single_thread=False)
    rng = np.random.default_rng(8)
    # flight-sized observations (cm, small angles) and wide ones (saturating the tanh)
    obs = np.vstack([rng.normal(scale=0.05, size=(200, OBS_DIM)),
                     rng.normal(scale=1.0, size=(200, OBS_DIM))])

    actions = np.array([sut.act_single(tuple(o.tolist())) for o in obs])

    np.testing.assert_allclose(actions, _torch_reference(actor, obs), rtol=0.0, atol=1e-6)
    assert all(type(a) is float for a in sut.act_single(tuple(obs[0].tolist())))


def test_that_the_single_forward_passes_a_nan_through_and_checks_the_size() -> None:
    sut = Policy(ActorMlp(), single_thread=False)
    obs = [0.0] * OBS_DIM
    obs[3] = float("nan")

    assert all(np.isnan(sut.act_single(obs)))
    with pytest.raises(ValueError):
        sut.act_single([0.0] * (OBS_DIM - 1))


def _batched_step(policy: Policy, state: VehicleState, reference: Reference, *,
                  target_pos_world_m: np.ndarray, last_action: np.ndarray,
                  rng: np.random.Generator | None,
                  disturbance_m_s2: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """One RL tick through the batched builder and the torch actor (the training path);
    the ``track`` acceleration is the reference's less the horizontal disturbance estimate."""
    feed_forward: dict[str, object] = {}
    if policy.observation.tracks:
        ax, ay, az = reference.acc_world_m_s2 or (0.0, 0.0, 0.0)
        feed_forward = {"target_vel_world_m_s": reference.vel_world_m_s or (0.0, 0.0, 0.0),
                        "target_yaw_rate_rad_s": reference.yaw_rate_enu_rad_s or 0.0,
                        "target_acc_world_m_s2": (ax - disturbance_m_s2[0],
                                                  ay - disturbance_m_s2[1], az)}
    obs = observation_from_state(state, target_pos_world_m, reference.yaw_enu_rad, last_action,
                                 noise=None if rng is None else PAPER_NOISE, rng=rng,
                                 **feed_forward)  # type: ignore[arg-type]
    return policy.act(obs)


@pytest.mark.parametrize("weights", ["paper_hover", "paper_track"])
@pytest.mark.parametrize("noisy", [False, True])
def test_that_the_rl_controller_flies_the_batched_training_path(weights: str, noisy: bool) -> None:
    policy = Policy.load(policy_path(weights), single_thread=False)
    rng = np.random.default_rng(21)
    sut = RlController(policy, noise=PAPER_NOISE if noisy else None,
                       rng=np.random.default_rng(5) if noisy else None)
    rng_batched = np.random.default_rng(5) if noisy else None
    integrated = 0.0
    twin = DisturbanceObserver(CRAZYFLIE_21)  # what the controller's observer should estimate
    estimated = 0.0

    for tick in range(60):
        # near the reference (the integrator runs) and now and then far from it (it does not)
        pos = np.array([0.2, -0.1, 1.2]) + rng.normal(scale=0.3 if tick % 7 == 0 else 0.02,
                                                       size=3)
        quat = np.array([0.0, 0.0, 0.0, 1.0]) + rng.normal(scale=0.05, size=4)
        quat /= np.linalg.norm(quat)
        state = VehicleState(tick, tick * 0.01, tuple(pos.tolist()),
                             tuple(rng.normal(scale=0.005, size=3).tolist()), tuple(quat.tolist()),
                             tuple(rng.normal(scale=0.2, size=3).tolist()),
                             (CRAZYFLIE_21.hover_rpm,) * 4)
        reference = Reference((0.2, -0.1, 1.2), float(rng.uniform(-3.0, 3.0)),
                              vel_world_m_s=tuple(rng.normal(scale=0.003, size=3).tolist()),
                              acc_world_m_s2=tuple(rng.normal(scale=0.5, size=3).tolist()),
                              yaw_rate_enu_rad_s=float(rng.normal(scale=0.5)))
        last_action = np.array(sut.last_action)
        integrator_before = np.array(sut.integrator_m)

        rpm = sut.compute(state, reference, tick * 0.01)
        disturbance = (twin.update(tick * 0.01, state.vel_world_m_s, state.quat_world_xyzw)
                       if policy.observation.tracks else (0.0, 0.0))

        err = np.asarray(reference.pos_world_m) - pos
        vel_err = np.asarray(state.vel_world_m_s) - np.asarray(reference.vel_world_m_s)
        expected_integrator = integrator_before
        if (np.linalg.norm(err) < INTEGRATOR_ACTIVE_ERR_M
                and np.linalg.norm(vel_err) < INTEGRATOR_ACTIVE_VEL_ERR_M_S):
            expected_integrator = np.clip(integrator_before + sut.integrator_gain_per_s * err
                                          * CONTROL_DT_S, -sut.integrator_limit_m,
                                          sut.integrator_limit_m)
        np.testing.assert_array_equal(sut.integrator_m, expected_integrator)
        target = np.asarray(reference.pos_world_m) + expected_integrator
        expected = _batched_step(policy, state, reference, target_pos_world_m=target,
                                 last_action=last_action, rng=rng_batched,
                                 disturbance_m_s2=disturbance)
        np.testing.assert_allclose(sut.last_action, expected, rtol=0.0, atol=1e-6)
        np.testing.assert_allclose(rpm, action_to_rpm(sut.last_action), rtol=0.0, atol=1e-9)
        if policy.observation.tracks:
            twin.commanded(rpm)
        integrated = max(integrated, float(np.max(np.abs(sut.integrator_m))))
        estimated = max(estimated, float(np.max(np.abs(disturbance))))
    assert integrated > 0.0  # the shift entered the observation
    assert (estimated > 0.0) == policy.observation.tracks  # so did the disturbance estimate
