"""Gymnasium views of the batched training environment, and the registered single envs.

Importing this module registers two environments with gymnasium:

- ``canopy/CrazyflieHover-v0``: the paper's hover-to-target task (``EnvConfig(task="hover")``);
- ``canopy/CrazyflieTrack-v0``: tracking moving references (``EnvConfig(task="track")``, the
  task ``canopy train --task track`` learns).

``gymnasium.make(ID)`` gives a :class:`CrazyflieEnv` (one vehicle); ``gymnasium.make_vec(ID,
num_envs=N)`` gives a :class:`CrazyflieVectorEnv` — N vehicles stepped together in numpy
(:class:`training.env.HoverVecEnv`), not N copies of the single env. Without importing this
module first, ``gymnasium.make("training.gym:canopy/CrazyflieHover-v0")`` imports it.
Keyword arguments of ``make``/``make_vec`` override fields of :class:`training.env.EnvConfig`
(``episode_steps=200``, ``randomize=False``, ``obs_noise=None`` …); ``reward_scale``
multiplies the reward (canopy's trainer learns on the paper's reward × 0.1).

Spaces (one vehicle): observation ``Box(-inf, inf, (17,), float32)`` — the paper's
observation (:mod:`onboard.observation`: position error, error quaternion, linear and
angular velocity, position error, velocity and rates in the body frame, and the last
action), unbounded because velocities are; action ``Box(-1, 1, (4,), float32)``, mapped to
rotor speeds by ``rpm_i = rpm_hover·(1 + a_i/2)``. One step is one 100 Hz control tick
(10 ms of sim time). The reward is the paper's (per step, at most 1.01).

Episodes: the env ends an episode itself — ``terminated`` when the position error exceeds
3 m, the body touches the ground or it flips; ``truncated`` after ``episode_steps`` (500 =
5 s) — so no ``TimeLimit`` wrapper is registered. The single env's episode clock starts at 0
on each reset (no staggering); the vector env staggers the first episodes' clocks as the
trainer does (``stagger=True``), so time-outs do not come in lock-step.

Vector env autoreset: ``AutoresetMode.SAME_STEP`` (``metadata["autoreset_mode"]``): where an
episode ended, the step returns the *new* episode's first observation, and the ended
episode's last one in ``info["final_obs"]`` (an object array, ``info["_final_obs"]`` its
mask), with ``info["final_info"]["episode"]`` = ``{"r": return, "l": length}``. Every step's
info also carries ``critic_obs`` (the privileged, noise-free observation plus normalised rotor
speeds, ``(N, 21)``) and the named ``reward_terms``, each key with its ``_key`` mask as
gymnasium's vector infos do.

Seeding: one numpy Generator drives the whole batch (starts, randomisation, noise);
``reset(seed=s)`` re-seeds it, so a seeded reset and the steps after it repeat exactly.
Stable-Baselines3 takes its own ``VecEnv`` rather than a gymnasium ``VectorEnv``: its view of
the same batched env is :mod:`training.sb3_adapter` (the spaces come from here).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from onboard.observation import ACT_DIM, OBS_DIM
from training.env import EnvConfig, HoverVecEnv

HOVER_ID = "canopy/CrazyflieHover-v0"
TRACK_ID = "canopy/CrazyflieTrack-v0"
ENV_IDS = {HOVER_ID: "hover", TRACK_ID: "track"}
"""Each registered environment id and its :attr:`training.env.EnvConfig.task`."""

ObsArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


def observation_space() -> spaces.Box:
    """One vehicle's observation space: the paper's 17-vector, float32, unbounded."""
    return spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)


def action_space() -> spaces.Box:
    """One vehicle's action space: four normalised rotor commands in [−1, 1], float32."""
    return spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)


def _config(task: str, config: EnvConfig | None, overrides: dict[str, Any]) -> EnvConfig:
    """The episode design: ``config`` (or the task's defaults) with ``overrides`` applied."""
    if config is not None and config.task != task:
        raise ValueError(f"config.task is {config.task!r} but the environment's task is "
                         f"{task!r}")
    base = config if config is not None else EnvConfig(task=task)
    try:
        return dataclasses.replace(base, **overrides)
    except TypeError as exc:  # an unknown field
        raise TypeError(f"not a field of EnvConfig: {exc}") from None


def _seed_of(seed: int | list[int] | None) -> int | None:
    """The batch's seed: one Generator serves every vehicle, so a list gives its first."""
    if isinstance(seed, list | tuple):
        return int(seed[0]) if seed else None
    return seed


class CrazyflieEnv(gymnasium.Env[npt.NDArray[Any], npt.NDArray[Any]]):
    """One Crazyflie 2.1 in the paper's training set-up, as a gymnasium ``Env``.

    Args:
        task: ``hover`` or ``track`` (see :class:`training.env.EnvConfig`).
        config: The episode design (``num_envs`` and ``stagger`` are set to 1 and False);
            None: ``EnvConfig(task=task)``.
        reward_scale: Factor on the paper's reward.
        render_mode: Kept as :attr:`render_mode`; the env renders nothing (``render_modes``
            is empty, and :meth:`render` is gymnasium's unimplemented one).
        **overrides: Fields of :class:`training.env.EnvConfig` to change.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium's declaration)

    def __init__(self, task: str = "hover", *, config: EnvConfig | None = None,
                 reward_scale: float = 1.0, render_mode: str | None = None,
                 **overrides: Any) -> None:
        self.render_mode = render_mode  # kept as asked (SB3 asks for rgb_array); none renders
        cfg = _config(task, config, {**overrides, "num_envs": 1, "stagger": False})
        self.env = HoverVecEnv(cfg)
        self._seeded = False
        self.reward_scale = reward_scale
        self.observation_space = observation_space()
        self.action_space = action_space()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[ObsArray, dict[str, Any]]:
        """Start a new episode; ``seed`` re-seeds the environment's Generator.

        Returns:
            ``(obs (17,) float32, info)`` with ``info["critic_obs"]`` (21,).
        """
        super().reset(seed=seed)
        if seed is None and not self._seeded:  # unseeded: a seed drawn from gymnasium's
            seed = int(self.np_random.integers(2**32))
        self._seeded = True
        obs, info = self.env.reset(seed=seed)
        critic: ObsArray = info["critic_obs"]  # type: ignore[assignment]
        return obs[0].copy(), {"critic_obs": critic[0].copy()}

    def step(self, action: npt.ArrayLike
             ) -> tuple[ObsArray, float, bool, bool, dict[str, Any]]:
        """One 100 Hz control tick with ``action`` (4,), clipped to [−1, 1].

        Returns:
            ``(obs, reward, terminated, truncated, info)``; where the episode ended, ``obs`` is
            its last observation (call :meth:`reset` next). ``info`` has ``critic_obs`` and
            the named ``reward_terms`` (unscaled).
        """
        a = np.asarray(action, dtype=np.float64).reshape(1, ACT_DIM)
        obs, rew, terminated, truncated, info = self.env.step(a)
        done = bool(terminated[0] or truncated[0])
        if done:
            obs = info["final_obs"]  # type: ignore[assignment]
            critic: ObsArray = info["final_critic_obs"]  # type: ignore[assignment]
        else:
            critic = info["critic_obs"]  # type: ignore[assignment]
        terms: dict[str, npt.NDArray[np.float64]] = info["reward_terms"]  # type: ignore[assignment]
        out = {"critic_obs": critic[0].copy(),
               "reward_terms": {k: float(v[0]) for k, v in terms.items()}}
        return (obs[0].copy(), float(rew[0]) * self.reward_scale, bool(terminated[0]),
                bool(truncated[0]), out)


def _masked(values: dict[str, Any], mask: BoolArray) -> dict[str, Any]:
    """Gymnasium's vector-info layout: every key beside its ``_key`` mask (dicts recursively)."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        out[key] = _masked(value, mask) if isinstance(value, dict) else value
        out[f"_{key}"] = mask.copy()
    return out


class CrazyflieVectorEnv(VectorEnv[npt.NDArray[Any], npt.NDArray[Any], npt.NDArray[Any]]):
    """N Crazyflies stepped together (:class:`training.env.HoverVecEnv`) as a ``VectorEnv``.

    Args:
        num_envs: N.
        task: ``hover`` or ``track``.
        config: The episode design (its ``num_envs`` is replaced by ``num_envs``); None:
            ``EnvConfig(task=task)``.
        reward_scale: Factor on the paper's reward.
        render_mode: Kept as :attr:`render_mode`; nothing is rendered.
        **overrides: Fields of :class:`training.env.EnvConfig` to change.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 (gymnasium's declaration)
        "autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1024, task: str = "hover", *,
                 config: EnvConfig | None = None, reward_scale: float = 1.0,
                 render_mode: str | None = None, **overrides: Any) -> None:
        self.render_mode = render_mode  # kept as asked; nothing is rendered
        self.env = HoverVecEnv(_config(task, config, {**overrides, "num_envs": num_envs}))
        self._seeded = False
        self.num_envs = num_envs
        self.reward_scale = reward_scale
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[ObsArray, dict[str, Any]]:
        """Start every episode afresh; ``seed`` re-seeds the batch's Generator.

        Returns:
            ``(obs (N, 17) float32, info)`` with ``critic_obs`` (N, 21) and its mask.
        """
        s = _seed_of(seed)
        super().reset(seed=s)
        if s is None and not self._seeded:  # unseeded: a seed drawn from gymnasium's
            s = int(self.np_random.integers(2**32))
        self._seeded = True
        obs, info = self.env.reset(seed=s)
        return obs, _masked({"critic_obs": info["critic_obs"]},
                            np.ones(self.num_envs, dtype=np.bool_))

    def step(self, actions: npt.ArrayLike
             ) -> tuple[ObsArray, npt.NDArray[np.float32], BoolArray, BoolArray, dict[str, Any]]:
        """One control tick for every vehicle; finished episodes restart in the same step.

        Args:
            actions: (N, 4), clipped to [−1, 1].

        Returns:
            ``(obs, rewards, terminations, truncations, info)``, see the module docstring.
        """
        obs, rew, terminated, truncated, info = self.env.step(actions)
        everyone = np.ones(self.num_envs, dtype=np.bool_)
        out = _masked({"critic_obs": info["critic_obs"], "reward_terms": info["reward_terms"]},
                      everyone)
        done = terminated | truncated
        if done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            last: ObsArray = info["final_obs"]  # type: ignore[assignment]
            last_critic: ObsArray = info["final_critic_obs"]  # type: ignore[assignment]
            for i in np.flatnonzero(done):
                final_obs[i] = last[i].copy()
            returns = np.zeros(self.num_envs)
            lengths = np.zeros(self.num_envs, dtype=np.int64)
            returns[done] = np.asarray(info["episode_return"]) * self.reward_scale
            lengths[done] = np.asarray(info["episode_length"])
            out["final_obs"], out["_final_obs"] = final_obs, done.copy()
            out["final_info"] = _masked(
                {"critic_obs": np.where(done[:, None], last_critic, 0.0).astype(np.float32),
                 "episode": {"r": returns, "l": lengths}}, done)
            out["_final_info"] = done.copy()
        return obs, rew * np.float32(self.reward_scale), terminated, truncated, out


def register_envs() -> None:
    """Register :data:`ENV_IDS` with gymnasium (once; importing this module does it)."""
    for env_id, task in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(id=env_id, entry_point="training.gym:CrazyflieEnv",
                           vector_entry_point="training.gym:CrazyflieVectorEnv",
                           kwargs={"task": task})


register_envs()
