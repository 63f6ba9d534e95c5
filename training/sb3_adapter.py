"""Stable-Baselines3 ``VecEnv`` view of :class:`training.env.HoverVecEnv` (the benchmark's).

SB3 trains on its own ``VecEnv`` type, not on a gymnasium ``VectorEnv``, so this is SB3's view
of the same batched env whose gymnasium views live in :mod:`training.gym` (the spaces come from
there; SB3 can also train on the registered single env, ``canopy/CrazyflieHover-v0``).
Needs the optional extra ``sb3`` (``pip install .[sb3]``); :mod:`training.compare_sb3` uses
it. The batched env already follows SB3's shapes; the adapter only renames:
``done = terminated | truncated``, and per finished environment ``info["terminal_observation"]``
(from ``final_obs``), ``info["TimeLimit.truncated"]`` and the Monitor-style ``info["episode"]``.
Rewards are multiplied by ``reward_scale`` (canopy's trainer learns on the paper's reward × 0.1).
The privileged critic observation is not passed on: SB3's stock PPO has a symmetric critic.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from training.env import HoverVecEnv
from training.gym import action_space, observation_space


class HoverSb3VecEnv(VecEnv):
    """SB3 ``VecEnv`` over one :class:`HoverVecEnv` (auto-reset, N environments).

    Args:
        env: The batched environment (its ``start_scale`` stays settable for a curriculum).
        reward_scale: Factor on the paper's reward.
    """

    def __init__(self, env: HoverVecEnv, reward_scale: float = 1.0) -> None:
        self.env = env
        self.render_mode = None
        super().__init__(
            num_envs=env.num_envs,
            observation_space=observation_space(),
            action_space=action_space(),
        )
        self.reward_scale = reward_scale
        self._actions: npt.NDArray[np.float32] | None = None

    def reset(self) -> npt.NDArray[np.float32]:
        """Reset every environment (seeded once, on the first call, by :meth:`seed`)."""
        seed = self._seeds[0]
        obs, _ = self.env.reset(seed=seed)
        self._reset_seeds()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Store the (N, 4) actions for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """Step every environment; SB3's ``(obs, rewards, dones, infos)``."""
        if self._actions is None:
            raise RuntimeError("step_wait() before step_async()")
        obs, rew, terminated, truncated, info = self.env.step(self._actions)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            final_obs: npt.NDArray[np.float32] = info["final_obs"]  # type: ignore[assignment]
            returns: npt.NDArray[np.float64] = info["episode_return"]  # type: ignore[assignment]
            lengths: npt.NDArray[np.int64] = info["episode_length"]  # type: ignore[assignment]
            for k, i in enumerate(np.flatnonzero(done)):
                infos[i] = {"terminal_observation": final_obs[i],
                            "TimeLimit.truncated": bool(truncated[i]),
                            "episode": {"r": float(returns[k]), "l": int(lengths[k])}}
        return obs, rew * self.reward_scale, done, infos

    def close(self) -> None:
        """Nothing to release."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The batched env's attribute (else the adapter's), once per requested index."""
        owner = self.env if hasattr(self.env, attr_name) else self
        return [getattr(owner, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the batched env (shared by every index)."""
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call a method of the batched env once."""
        return [getattr(self.env, method_name)(*method_args, **method_kwargs)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """No gymnasium wrappers here."""
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """No rendering."""
        return [None]
