"""A compact, readable single-file PPO that trains the paper's hover policy in minutes on a CPU.

Why not Stable-Baselines3 (measured 2026-12-15 on a 2-core CI-class box, shared, load
1.4–3.4; ``python -m training.compare_sb3 --seconds 300``: SB3 2.9.2 ``PPO`` on the same
batched env through :mod:`training.sb3_adapter`, same sizes, schedule, curriculum and network,
the same check every 30 s; torch 2.13 CPU, one thread each, seed 0, run back to back):

=======  =====================  ==================  ===================  =====================
trainer  env steps/s, with      first check with    first check at       best check: success,
         learning and checks    ≥ 99 % success      every bar            hover RMS, 180° exc.
=======  =====================  ==================  ===================  =====================
canopy   64.5 k (19.5 M/302 s)  32 s / 2.0 M steps  127 s / 8.3 M steps  100 %, 1.0 mm, 3.5 cm
SB3 PPO  67.4 k (20.3 M/302 s)  not in 300 s        not in 300 s         91 %, 25.6 mm, 5.7 cm
=======  =====================  ==================  ===================  =====================

With ``--seconds 150 --order sb3,canopy`` the same day: canopy 50.3 k steps/s, ≥ 99 % at
32 s, every bar not within 150 s (best 100 %, 13.0 mm, 7.1 cm); SB3 62.5 k steps/s, never
≥ 99 % (best 95.7 %, 21.2 mm, 3.5 cm). SB3 steps 4–24 % faster, but its stock PPO
(symmetric critic, one grad-norm clip over both networks, no log-std floor) did not reach the
bars in either run, so this trainer stays and owns the batch layout. (Earlier, with
gym-pybullet-drones' PyBullet env, SB3 PPO ran at 49–146 env steps/s, ``reference/training.md``.)

The recipe is the calibration run "D/E" of ``reference/training.md``, plus three additions
that this project measured (see the report of issue 4):

- N = 1024 environments × T = 32 steps per rollout, minibatch 4096, 5 epochs (many small
  updates rather than few large ones);
- Adam (eps 1e-5), learning rate linear 1e-3 → 1e-4 over the budget;
- γ 0.99, GAE λ 0.95, clip 0.2, no entropy bonus, reward × 0.1, time-outs bootstrapped
  with V(s'), staggered episode clocks;
- actor = the paper's :class:`onboard.policy.ActorMlp` (17 → 64 → 64 → 4, tanh) with a
  state-independent log std starting at −0.7 and floored at ``log_std_min`` (−2.5), output
  layer initialised × 0.01;
- asymmetric critic (21 → 64 → 64 → 1, tanh) on the noise-free observation plus normalised
  rotor speeds; running observation normalisation for both (folded into the actor's first
  layer on export, so the shipped network takes raw observations);
- separate grad-norm clipping for actor and critic;
- start-radius curriculum: the start cylinder scales from ``curriculum_start_scale`` (0.3 m
  radius) to the full 2 m over ``curriculum_steps`` env steps;
- *added:* a share ``at_target_fraction`` (50 %) of the episodes starts at the target with a
  random target yaw (yaw steps in place: without it a 180° turn drifts 15–20 cm);
- *added:* the trim (:func:`trim_actor`): every exported checkpoint's steady-state offset
  (a constant few-cm body-frame bias of the fitted network, the "late degradation" of the
  calibration note) is measured in the nominal batched model and folded into the first-layer
  bias;
- *added:* a periodic deterministic check (:func:`training.evaluate.evaluate_batched`: batched
  env, observation noise on, level starts at rest in the full cylinder, 5 s, plus 179° yaw
  steps both ways) keeps the best checkpoint (:func:`training.evaluate.eval_score`: highest
  success rate, then the smallest worst ratio of hover RMS and yaw-step excursion to their
  bars, :mod:`training.bars`).

``--task track`` (:attr:`PpoArgs.task`) trains on moving references (:mod:`training.env`,
:mod:`training.trajectories`) with the ``track`` observation (:mod:`onboard.observation`),
and its check adds the batched tracking RMS
(:func:`training.evaluate.evaluate_track_batched`, bar :data:`training.bars.TRACK_RMSE_M`) to
the score. By default (``--init-policy auto``) it starts from the shipped ``paper_hover``
actor, whose observation equals ``track``'s for a still reference: the observation
normalisation is fixed to the starting actor's statistics and unfolded into its first layer
(:meth:`ActorCritic.warm_start`), the log std starts at ``warm_log_std``, the learning rate
is scaled by ``warm_lr_scale``, the actor stays
frozen for ``actor_warmup_iters`` iterations while the fresh critic learns, there is no
start-radius curriculum, and the starting actor is checked first, so it competes for the
best checkpoint.

Sections follow CleanRL's order: arguments (:class:`PpoArgs`, the only place a setting is
declared; the CLI is generated from its fields), networks, algorithm pieces (GAE, loss,
rollout, update) as module-level functions, the trim, then the training loop in
:func:`train`. Outputs beside ``out`` (:mod:`training.run_log`): ``<stem>.json`` metadata,
``<stem>_train.csv`` (per update, with the reward terms ``reward/<term>``) /
``<stem>_eval.csv`` logs and ``<stem>_reward.png`` (the paper's "evolution of the episode
reward").
"""

from __future__ import annotations

import argparse
import ast
import copy
import dataclasses
import inspect
import logging
import math
import os
import textwrap
import time
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from onboard.observation import (
    ANG_VEL,
    LIN_VEL,
    OBS_DIM,
    PAPER_OBSERVATION,
    POS_ERR,
    QUAT_ERR,
    TRACK_OBSERVATION,
)
from onboard.policy import DEFAULT_POLICY_PATH, ActorMlp, load_actor, save_policy
from protocol.provenance import git_rev
from training.env import CRITIC_OBS_DIM, EnvConfig, HoverVecEnv
from training.evaluate import eval_score, evaluate_batched, evaluate_track_batched
from training.reward import REWARD_WEIGHTS
from training.run_log import write_logs

logger = logging.getLogger(__name__)

DEFAULT_OUT = Path("runs/train/policy.pt")
"""Default weights file of ``canopy train``."""


# ================================================================== ARGUMENTS
@dataclass(frozen=True, slots=True)
class PpoArgs:
    """Every setting of a training run (the CLI's options; saved in the metadata JSON)."""

    seed: int = 0
    """Seed of torch and of the environments."""
    minutes: float | None = 3.0
    """Wall-clock budget, min (None: no time limit; ``--steps`` alone drops it); chosen with
    ``curriculum_steps`` by PyBullet evals over seeds (README, "The RL controller")."""
    steps: int | None = None
    """Env-step budget (None: no step limit); the run stops at the first budget reached."""
    out: Path = DEFAULT_OUT
    """Weights file to write (metadata and logs go beside it)."""
    num_envs: int = 1024
    """Parallel environments N."""
    rollout_steps: int = 32
    """Steps per environment per rollout T."""
    minibatch_size: int = 4096
    """Samples per gradient step."""
    epochs: int = 5
    """Passes over each rollout."""
    lr_start: float = 1e-3
    """Learning rate at the start (linear decay)."""
    lr_end: float = 1e-4
    """Learning rate at the end of the budget."""
    gamma: float = 0.99
    """Discount."""
    gae_lambda: float = 0.95
    """GAE λ."""
    clip_coef: float = 0.2
    """PPO ratio clip."""
    ent_coef: float = 0.0
    """Entropy bonus."""
    vf_coef: float = 0.5
    """Value-loss weight."""
    max_grad_norm_actor: float = 1.0
    """Grad-norm clip of the actor (and log std)."""
    max_grad_norm_critic: float = 1.0
    """Grad-norm clip of the critic."""
    reward_scale: float = 0.1
    """Factor on the paper's reward before learning."""
    init_log_std: float = -0.7
    """Initial (state-independent) log std of the action distribution."""
    log_std_min: float = -2.5
    """Floor of the log std."""
    curriculum_start_scale: float = 0.15
    """Start-cylinder scale at step 0 (0.15 × 2 m = 0.3 m radius)."""
    curriculum_steps: int = 4_000_000
    """Env steps over which the start cylinder grows to full size."""
    eval_every_s: float = 30.0
    """Wall-clock period of the checkpoint evaluation, s."""
    eval_episodes: int = 300
    """Episodes per checkpoint evaluation."""
    randomize: bool = True
    """Domain randomisation in the training env."""
    at_target_fraction: float = 0.5
    """Share of the training episodes that start at the target (yaw steps in place)."""
    trim: bool = True
    """Trim each exported checkpoint's steady-state offset (:func:`trim_actor`)."""
    torch_threads: int = 0
    """torch intra-op threads (0: one per core, at most :data:`MAX_AUTO_THREADS`); the update's
    small matrix products gain from a second core while the numpy env runs between them."""
    progress: bool = True
    """Show the tqdm progress bar."""
    task: str = "hover"
    """Training task: hover (the paper's still target) or track (moving references; the
    actor gets the track observation)."""
    track_fraction: float = 0.6
    """Track task: share of the training episodes with a moving reference (the others are the
    hover task's)."""
    init_policy: str = "auto"
    """Actor to start from: a weights file, none (from scratch) or auto (track: the shipped
    paper_hover, whose observation equals track's for a still reference; hover: none)."""
    warm_log_std: float = -2.3
    """Initial log std when starting from a trained actor."""
    warm_lr_scale: float = 0.2
    """Factor on the learning-rate schedule when starting from a trained actor."""
    actor_warmup_iters: int = 60
    """Iterations with the actor frozen (only the fresh critic learns) when starting from a
    trained actor (which also starts on the full start cylinder: no curriculum)."""


_CLI_ALIASES: dict[str, tuple[str, ...]] = {"torch_threads": ("--threads",)}
"""Extra option names kept for older command lines."""
_BUDGET = ("minutes", "steps")
"""Fields given on the command line as mutually exclusive options."""


def _field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (read from its source, as tyro does)."""
    body = typing.cast(ast.ClassDef, ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0])
    docs: dict[str, str] = {}
    for node, after in zip(body.body, body.body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = after.value.value
    return docs


def build_parser() -> argparse.ArgumentParser:
    """``canopy train``'s parser: one option per :class:`PpoArgs` field, help from its docstring.

    ``--minutes`` and ``--steps`` exclude each other; booleans get ``--x/--no-x``.
    """
    parser = argparse.ArgumentParser(prog="canopy train", description=__doc__.splitlines()[0])
    budget = parser.add_mutually_exclusive_group()
    hints = typing.get_type_hints(PpoArgs)
    docs = _field_docs(PpoArgs)
    for f in dataclasses.fields(PpoArgs):
        names = ("--" + f.name.replace("_", "-"), *_CLI_ALIASES.get(f.name, ()))
        text = f"{docs.get(f.name, '')} (default: {f.default})".replace("%", "%%")
        group = budget if f.name in _BUDGET else parser
        kind = hints[f.name]
        if kind is bool:
            group.add_argument(*names, dest=f.name, action=argparse.BooleanOptionalAction,
                               default=f.default, help=text)
        else:  # X or X | None: parse X
            base = next((t for t in typing.get_args(kind) if t is not type(None)), kind)
            group.add_argument(*names, dest=f.name, type=base, default=f.default, help=text)
    return parser


def parse_args(argv: Sequence[str] | None = None) -> PpoArgs:
    """:class:`PpoArgs` from a command line (``--steps`` without ``--minutes``: no time limit)."""
    ns = vars(build_parser().parse_args(argv))
    if ns["steps"] is not None:
        ns["minutes"] = None
    return PpoArgs(**ns)


MAX_AUTO_THREADS = 4
"""The most torch threads ``torch_threads = 0`` picks (64-wide layers gain little beyond)."""


def torch_threads(requested: int) -> int:
    """The torch intra-op thread count for a ``torch_threads`` setting (0: one per core)."""
    if requested < 0:
        raise ValueError(f"torch_threads must be ≥ 0, got {requested}")
    return requested or max(1, min(MAX_AUTO_THREADS, os.cpu_count() or 1))


def learning_rate(a: PpoArgs, progress: float) -> float:
    """The linear learning-rate schedule at ``progress`` ∈ [0, 1] of the budget."""
    return a.lr_start + (a.lr_end - a.lr_start) * progress


def curriculum_scale(a: PpoArgs, env_steps: int) -> float:
    """Start-cylinder scale after ``env_steps`` (linear to 1 over ``curriculum_steps``)."""
    return min(1.0, a.curriculum_start_scale + (1.0 - a.curriculum_start_scale)
               * env_steps / max(1, a.curriculum_steps))


# ================================================================== NETWORKS
class RunningNorm(nn.Module):
    """Running mean / variance of observations (parallel-batch update), as frozen buffers.

    Args:
        size: Observation size.
    """

    mean: torch.Tensor
    var: torch.Tensor
    count: torch.Tensor

    def __init__(self, size: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    def update(self, batch: torch.Tensor) -> None:
        """Fold a (B, size) batch into the statistics."""
        x = batch.reshape(-1, self.mean.shape[0]).to(torch.float64)
        b_mean, b_var, b_count = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean += delta * b_count / total
        self.var = (self.var * self.count + b_var * b_count
                    + delta**2 * self.count * b_count / total) / total
        self.count = total

    @property
    def std(self) -> torch.Tensor:
        """sqrt(var + 1e-8), float32."""
        return torch.sqrt(self.var + 1e-8).to(torch.float32)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(x − mean) / std."""
        return (x - self.mean.to(torch.float32)) / self.std


class _SigmoidTanh(torch.autograd.Function):
    """tanh as ``2·σ(2x) − 1`` (within 2e-7 of ``torch.tanh`` in float32), backward
    ``g·(1 − y²)`` from the saved output.

    Why not ``torch.tanh``: profiling one PPO update (``canopy train`` defaults, torch 2.13 CPU,
    AVX2) put a quarter of its time in ``torch.tanh`` — 0.9 ms for a 4096 × 64 block against
    0.3 ms for ``torch.sigmoid`` of the same block; this form is 0.44 ms. Training only: the
    exported actor is the paper's :class:`~onboard.policy.ActorMlp` with ``nn.Tanh``.
    """

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        y = torch.sigmoid(x * 2.0).mul_(2.0).sub_(1.0)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.addcmul(grad, grad * y, y, value=-1.0)


class FastTanh(nn.Module):
    """``nn.Tanh`` for training (:class:`_SigmoidTanh`); same function, to float32 precision."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """tanh of ``x``, elementwise."""
        return typing.cast(torch.Tensor, _SigmoidTanh.apply(x))


def swap_tanh(module: nn.Module, fast: bool = True) -> nn.Module:
    """``module`` with every ``nn.Tanh`` replaced by :class:`FastTanh` (``fast``), or every
    :class:`FastTanh` by ``nn.Tanh`` (in place)."""
    old, new = (nn.Tanh, FastTanh) if fast else (FastTanh, nn.Tanh)
    for name, child in module.named_children():
        if isinstance(child, old):
            setattr(module, name, new())
        else:
            swap_tanh(child, fast)
    return module


def _init_linear(layer: nn.Linear, gain: float) -> None:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)


class ActorCritic(nn.Module):
    """The paper's actor with a Gaussian head, and the asymmetric critic.

    Args:
        init_log_std: Initial log std of every action dimension.
    """

    def __init__(self, init_log_std: float) -> None:
        super().__init__()
        self.actor = typing.cast(ActorMlp, swap_tanh(ActorMlp()))
        self.critic = swap_tanh(nn.Sequential(
            nn.Linear(CRITIC_OBS_DIM, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(),
            nn.Linear(64, 1),
        ))
        linears = [m for m in self.actor.modules() if isinstance(m, nn.Linear)]
        for layer in linears[:-1]:
            _init_linear(layer, math.sqrt(2.0))
        _init_linear(linears[-1], 0.01)
        critic_linears = [m for m in self.critic.modules() if isinstance(m, nn.Linear)]
        for layer in critic_linears[:-1]:
            _init_linear(layer, math.sqrt(2.0))
        _init_linear(critic_linears[-1], 1.0)
        self.log_std = nn.Parameter(torch.full((4,), init_log_std))
        self.obs_norm = RunningNorm(OBS_DIM)
        self.critic_norm = RunningNorm(CRITIC_OBS_DIM)
        self.obs_norm_frozen = False

    def warm_start(self, actor: ActorMlp, obs: torch.Tensor) -> None:
        """Start from a trained (exported) actor: fix the observation normalisation to the
        statistics of ``obs`` (B, OBS_DIM) and unfold it, so that ``mean_action`` equals
        ``actor`` exactly (the inverse of :meth:`export_actor`); the normalisation stays frozen
        (updating it would change the function)."""
        self.obs_norm = RunningNorm(OBS_DIM)
        self.obs_norm.update(obs)
        self.obs_norm.var = torch.clamp(self.obs_norm.var, min=1e-4)  # last-action slots at 0
        self.obs_norm_frozen = True
        self.actor.load_state_dict(actor.state_dict())
        layer = self.actor.first_layer
        with torch.no_grad():
            mean = self.obs_norm.mean.to(torch.float32)
            layer.bias.add_(layer.weight @ mean)
            layer.weight.mul_(self.obs_norm.std)

    def value(self, critic_obs: torch.Tensor) -> torch.Tensor:
        """V(s) of (B, CRITIC_OBS_DIM) privileged observations, (B,)."""
        return self.critic(self.critic_norm(critic_obs)).squeeze(-1)

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """Mean action of (B, OBS_DIM) raw observations, (B, 4)."""
        return self.actor(self.obs_norm(obs))

    def distribution(self, obs: torch.Tensor, log_std_min: float) -> torch.distributions.Normal:
        """The Gaussian policy π(·|obs), log std floored at ``log_std_min``."""
        std = torch.exp(torch.clamp(self.log_std, min=log_std_min))
        return torch.distributions.Normal(self.mean_action(obs), std)

    def export_actor(self) -> ActorMlp:
        """A copy of the actor with the observation normalisation folded into its first layer.

        ``W'·x + b' = W·(x − μ)/σ + b`` with ``W' = W / σ`` (per input) and ``b' = b − W'·μ``.
        """
        actor = ActorMlp()  # with nn.Tanh: the shipped network, not the training twin
        actor.load_state_dict(self.actor.state_dict())
        layer = actor.first_layer
        with torch.no_grad():
            std = self.obs_norm.std
            mean = self.obs_norm.mean.to(torch.float32)
            layer.weight.div_(std)
            layer.bias.sub_(layer.weight @ mean)
        return actor.eval()


# ================================================================== ALGO LOGIC
def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_values: torch.Tensor,
    *,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimates over a (T, N) rollout.

    Args:
        rewards: (T, N) rewards r_t (with time-out bootstraps already added).
        values: (T, N) V(s_t).
        dones: (T, N) 1 where the episode ended after step t (terminated or truncated).
        last_values: (N,) V(s_T) of the observation after the rollout.
        gamma: Discount.
        gae_lambda: λ.

    Returns:
        ``(advantages, returns)``, each (T, N), ``returns = advantages + values``.
    """
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last_gae = torch.zeros_like(last_values)
    for t in reversed(range(steps)):
        next_values = last_values if t == steps - 1 else values[t + 1]
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_values * not_done - values[t]
        last_gae = delta + gamma * gae_lambda * not_done * last_gae
        advantages[t] = last_gae
    return advantages, advantages + values


def ppo_losses(
    new_log_prob: torch.Tensor,
    old_log_prob: torch.Tensor,
    advantages: torch.Tensor,
    new_values: torch.Tensor,
    returns: torch.Tensor,
    *,
    clip_coef: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Clipped surrogate policy loss, value loss and the approximate KL of a minibatch.

    Args:
        new_log_prob: (B,) log π_new(a|s).
        old_log_prob: (B,) log π_old(a|s).
        advantages: (B,) normalised advantages.
        new_values: (B,) V_new(s).
        returns: (B,) value targets.
        clip_coef: Ratio clip ε.

    Returns:
        ``(policy_loss, value_loss, approx_kl)``, scalars.
    """
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    surrogate = torch.max(-advantages * ratio,
                          -advantages * torch.clamp(ratio, 1 - clip_coef, 1 + clip_coef))
    policy_loss = surrogate.mean()
    value_loss = 0.5 * ((new_values - returns) ** 2).mean()
    approx_kl = ((ratio - 1) - log_ratio).mean()
    return policy_loss, value_loss, approx_kl


# ================================================================== TRIM
def measure_equilibrium(
    actor: nn.Module, *, num_envs: int = 32, seed: int = 0, settle_steps: int = 300,
    average_steps: int = 200,
) -> tuple[np.ndarray, bool]:
    """Where a deterministic actor settles when started at the target (nominal model, no noise).

    Args:
        actor: Maps (B, OBS_DIM) raw observations to mean actions.
        num_envs: Hovers flown in parallel (random target yaws).
        seed: Seed of the target yaws.
        settle_steps: Steps before averaging.
        average_steps: Steps averaged.

    Returns:
        ``(mean_obs, ok)``: the (OBS_DIM,) mean noise-free observation over the averaging
        window and all hovers, and whether every hover stayed up and agreed on it (per-hover
        spread of the body-frame position offset below 5 mm).
    """
    cfg = EnvConfig(num_envs=num_envs, episode_steps=settle_steps + average_steps + 1,
                    randomize=False, obs_noise=None, stagger=False, start_radius_m=0.0,
                    start_height_m=0.0, start_tilt_max_rad=0.0, start_speed_max_m_s=0.0,
                    start_rate_max_rad_s=0.0)
    env = HoverVecEnv(cfg, seed=seed)
    obs, _ = env.reset()
    total = np.zeros((num_envs, OBS_DIM))
    failed = np.zeros(num_envs, dtype=bool)
    with torch.inference_mode():
        for step in range(settle_steps + average_steps):
            obs, _, terminated, _, _ = env.step(actor(torch.from_numpy(obs)).numpy())
            failed |= terminated
            if step >= settle_steps:
                total += obs
    per_env = total / average_steps
    ok = (not failed.any()) and float(np.max(np.std(per_env[:, POS_ERR], axis=0))) < 0.005
    return per_env.mean(axis=0), ok


def trim_actor(actor: ActorMlp, *, iterations: int = 2, seed: int = 0) -> tuple[ActorMlp, dict]:
    """Remove the actor's steady-state offset by shifting its input (the trim).

    A policy without integral action settles where its output equals the hover action, which
    for a fitted network is a small constant offset in the *body* frame (the same at every
    yaw: a few cm of position error and a fraction of a degree of yaw). Measuring that
    equilibrium observation ``o*`` in the nominal batched model and using
    ``π'(o) = π(o + Δ)`` with ``Δ = o* − o_ideal`` on the position, attitude and velocity
    slices puts the equilibrium at zero error and keeps the local closed-loop dynamics. The
    shift is folded into the first layer's bias (``b += W·Δ``), so the network stays the
    paper's MLP. Repeated ``iterations`` times for the small nonlinear residual; skipped if
    the hovers do not settle consistently.

    Returns:
        ``(trimmed copy, facts)`` with the applied body-frame position offset (m), yaw offset
        (deg) and whether the trim was applied.
    """
    trimmed = copy.deepcopy(actor)
    layer = trimmed.first_layer
    ideal = np.zeros(OBS_DIM)
    ideal[QUAT_ERR] = (0.0, 0.0, 0.0, 1.0)
    shift = np.zeros(OBS_DIM)
    applied = False
    for _ in range(iterations):
        mean_obs, ok = measure_equilibrium(trimmed, seed=seed)
        if not ok:
            break
        delta = np.zeros(OBS_DIM)
        for part in (POS_ERR, QUAT_ERR, LIN_VEL, ANG_VEL):  # never the last action
            delta[part] = mean_obs[part] - ideal[part]
        with torch.no_grad():
            layer.bias.add_(layer.weight @ torch.tensor(delta, dtype=torch.float32))
        shift += delta
        applied = True
    if not applied:
        return actor, {"applied": False}
    facts = {
        "applied": True,
        "pos_offset_body_m": [round(float(v), 5) for v in shift[POS_ERR]],
        "yaw_offset_deg": round(math.degrees(2.0 * float(shift[QUAT_ERR][2])), 4),
    }
    return trimmed.eval(), facts


# ================================================================== ROLLOUT AND UPDATE
@dataclass(slots=True)
class RolloutBuffer:
    """One rollout, (T, N, ...) tensors: observations, critic observations, actions, log
    probabilities, rewards (scaled, time-outs bootstrapped), dones and values."""

    obs: torch.Tensor
    cobs: torch.Tensor
    act: torch.Tensor
    logp: torch.Tensor
    rew: torch.Tensor
    done: torch.Tensor
    val: torch.Tensor

    @classmethod
    def zeros(cls, steps: int, envs: int) -> RolloutBuffer:
        """Empty storage for ``steps`` × ``envs`` samples."""
        return cls(torch.zeros((steps, envs, OBS_DIM)), torch.zeros((steps, envs, CRITIC_OBS_DIM)),
                   torch.zeros((steps, envs, 4)), *(torch.zeros((steps, envs)) for _ in range(4)))


@dataclass(slots=True)
class RolloutStats:
    """What a rollout tells the log: mean step reward, mean weighted contribution of each
    reward term (they sum to the step reward) and the finished episodes' returns and lengths."""

    step_reward: float
    reward_terms: dict[str, float]
    ep_returns: list[float]
    ep_lengths: list[float]


def collect_rollout(
    agent: ActorCritic, env: HoverVecEnv, buf: RolloutBuffer, *, obs: torch.Tensor,
    cobs: torch.Tensor, a: PpoArgs,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, RolloutStats]:
    """Fill ``buf`` with T steps of the stochastic policy from ``(obs, cobs)``.

    Returns:
        ``(obs, cobs, last_values, stats)``: the observations after the rollout, V of them
        (N,), and the rollout's statistics.
    """
    steps = buf.obs.shape[0]
    reward_sum = 0.0
    term_sums = dict.fromkeys(REWARD_WEIGHTS, 0.0)
    ep_returns: list[float] = []
    ep_lengths: list[float] = []
    with torch.no_grad():
        for t in range(steps):
            dist = agent.distribution(obs, a.log_std_min)
            action = dist.sample()
            buf.obs[t], buf.cobs[t], buf.act[t] = obs, cobs, action
            buf.logp[t] = dist.log_prob(action).sum(-1)
            buf.val[t] = agent.value(cobs)
            next_obs, reward, terminated, truncated, info = env.step(action.numpy())
            reward_sum += float(reward.mean())
            terms = typing.cast(dict[str, np.ndarray], info["reward_terms"])
            for key, weight in REWARD_WEIGHTS.items():
                term_sums[key] += weight * float(terms[key].mean())
            r = torch.from_numpy(reward) * a.reward_scale
            if truncated.any():  # bootstrap time-outs with V(s') of the final observation
                idx = torch.from_numpy(np.flatnonzero(truncated))
                final_cobs = torch.from_numpy(typing.cast(np.ndarray, info["final_critic_obs"]))
                r[idx] += a.gamma * agent.value(final_cobs[idx])
            buf.rew[t] = r
            buf.done[t] = torch.from_numpy((terminated | truncated).astype(np.float32))
            if "episode_return" in info:
                ep_returns += typing.cast(np.ndarray, info["episode_return"]).tolist()
                ep_lengths += typing.cast(np.ndarray, info["episode_length"]).tolist()
            obs = torch.from_numpy(next_obs)
            cobs = torch.from_numpy(typing.cast(np.ndarray, info["critic_obs"]))
        last_values = agent.value(cobs)
    stats = RolloutStats(reward_sum / steps, {k: v / steps for k, v in term_sums.items()},
                         ep_returns, ep_lengths)
    return obs, cobs, last_values, stats


def ppo_update(
    agent: ActorCritic, optimizer: torch.optim.Optimizer, buf: RolloutBuffer, *,
    advantages: torch.Tensor, returns: torch.Tensor, a: PpoArgs,
) -> dict[str, float]:
    """``epochs`` passes of minibatch PPO over one rollout (under the normalisation it was
    collected with), then the log-std floor and the normalisation update.

    Returns:
        The last minibatch's ``policy`` and ``value`` losses and approximate ``kl``.

    Raises:
        FloatingPointError: A loss is not finite.
    """
    actor_params = [*agent.actor.parameters(), agent.log_std]
    critic_params = list(agent.critic.parameters())
    b_obs, b_cobs = buf.obs.reshape(-1, OBS_DIM), buf.cobs.reshape(-1, CRITIC_OBS_DIM)
    b_act, b_logp = buf.act.reshape(-1, 4), buf.logp.reshape(-1)
    b_adv, b_ret = advantages.reshape(-1), returns.reshape(-1)
    batch = b_obs.shape[0]
    for _ in range(a.epochs):
        perm = torch.randperm(batch)
        for lo in range(0, batch, a.minibatch_size):
            mb = perm[lo:lo + a.minibatch_size]
            dist = agent.distribution(b_obs[mb], a.log_std_min)
            new_logp = dist.log_prob(b_act[mb]).sum(-1)
            adv = b_adv[mb]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            policy_loss, value_loss, approx_kl = ppo_losses(
                new_logp, b_logp[mb], adv, agent.value(b_cobs[mb]), b_ret[mb],
                clip_coef=a.clip_coef)
            loss = policy_loss + a.vf_coef * value_loss - a.ent_coef * dist.entropy().mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(actor_params, a.max_grad_norm_actor)
            nn.utils.clip_grad_norm_(critic_params, a.max_grad_norm_critic)
            optimizer.step()
    with torch.no_grad():
        agent.log_std.clamp_(min=a.log_std_min)
    if not agent.obs_norm_frozen:
        agent.obs_norm.update(buf.obs)  # the next rollout uses the new statistics
    agent.critic_norm.update(buf.cobs)
    losses = {"policy": float(policy_loss.detach()), "value": float(value_loss.detach()),
              "kl": float(approx_kl.detach())}
    if not all(math.isfinite(v) for v in losses.values()):
        raise FloatingPointError(f"non-finite PPO loss: {losses}")
    return losses


# ================================================================== TRAINING LOOP
def _policy_observations(actor: ActorMlp, env: HoverVecEnv, steps: int = 64) -> torch.Tensor:
    """(steps·N, OBS_DIM) observations of ``actor`` flying ``env`` deterministically (the
    statistics a warm start fixes its normalisation to)."""
    obs_np, _ = env.reset()
    seen = []
    with torch.inference_mode():
        for _ in range(steps):
            seen.append(torch.from_numpy(obs_np))
            obs_np = env.step(actor(torch.from_numpy(obs_np)).numpy())[0]
    return torch.cat(seen)



def run_metadata(
    a: PpoArgs, *, env_steps: int, iterations: int, wall_s: float, best: dict[str, Any],
    eval_rows: Sequence[dict[str, float]], losses: dict[str, float],
) -> dict[str, Any]:
    """What ``<out stem>.json`` records of a run: seed, budget used, the best and the final
    check, the trim, the last losses, the git revision, the torch version and every setting."""
    spec = TRACK_OBSERVATION if a.task == "track" else PAPER_OBSERVATION
    interface = ("paper: 17 obs (pos err, err quat, lin vel, ang vel, last action) -> 4 rpm"
                 if a.task != "track" else "track: 17 obs (pos err, err quat, vel err to v*, "
                 "body-rate err to yaw rate, last action) -> 4 rpm")
    return {
        "policy": Path(a.out).stem,
        "task": a.task,
        "observation": spec.to_dict(),
        "init_policy": str(initial_policy(a)) if initial_policy(a) is not None else None,
        "interface": interface,
        "network": "MLP 17-64-64-4 tanh, observation normalisation folded into layer 1",
        "seed": a.seed,
        "env_steps": env_steps,
        "iterations": iterations,
        "wall_time_s": round(wall_s, 2),
        "steps_per_s": round(env_steps / wall_s, 1),
        "best_eval": best.get("row"),
        "trim": best.get("trim"),
        "final_eval": eval_rows[-1] if eval_rows else None,
        "final_losses": losses,
        "git_rev": git_rev() or "unknown",
        "torch": torch.__version__,
        "settings": {**dataclasses.asdict(a), "out": str(a.out)},
    }


def initial_policy(a: PpoArgs) -> Path | None:
    """The weights file a run starts its actor from (:attr:`PpoArgs.init_policy`), or None."""
    if a.init_policy == "auto":
        return DEFAULT_POLICY_PATH if a.task == "track" else None
    return None if a.init_policy == "none" else Path(a.init_policy)


def train(args: PpoArgs | None = None) -> dict[str, Any]:
    """Train the paper's policy from scratch with PPO and save the best checkpoint.

    Args:
        args: Every setting (defaults: :class:`PpoArgs`); ``minutes`` and ``steps`` are the
            budgets (at least one of them).

    Returns:
        The metadata written to ``<out stem>.json`` (seed, steps, wall time, eval numbers,
        git revision, losses, settings).
    """
    a = args if args is not None else PpoArgs()
    if a.minutes is None and a.steps is None:
        raise ValueError("a training run needs a budget: minutes or steps")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(a.seed)
    torch.set_num_threads(torch_threads(a.torch_threads))
    time_budget_s = a.minutes * 60.0 if a.minutes is not None else math.inf
    step_budget = a.steps if a.steps is not None else math.inf

    # ---- env, agent, storage
    env = HoverVecEnv(EnvConfig(num_envs=a.num_envs, randomize=a.randomize,
                                at_target_fraction=a.at_target_fraction, task=a.task,
                                track_fraction=a.track_fraction),
                      seed=a.seed)
    init_path = initial_policy(a)
    env.start_scale = a.curriculum_start_scale if init_path is None else 1.0
    agent = ActorCritic(a.init_log_std if init_path is None else a.warm_log_std)
    actor_params = [*agent.actor.parameters(), agent.log_std]
    groups: list[dict[str, Any]] = [{"params": actor_params},
                                    {"params": list(agent.critic.parameters())}]
    optimizer = torch.optim.Adam(groups, lr=a.lr_start, eps=1e-5)
    buf = RolloutBuffer.zeros(a.rollout_steps, a.num_envs)
    obs_np, info = env.reset()
    obs = torch.from_numpy(obs_np)
    cobs = torch.from_numpy(typing.cast(np.ndarray, info["critic_obs"]))
    agent.critic_norm.update(cobs)
    if init_path is None:
        agent.obs_norm.update(obs)
    else:
        agent.warm_start(load_actor(init_path), _policy_observations(load_actor(init_path), env))
        obs_np, info = env.reset()
        obs = torch.from_numpy(obs_np)
        cobs = torch.from_numpy(typing.cast(np.ndarray, info["critic_obs"]))
    warmup = a.actor_warmup_iters if init_path is not None else 0

    train_rows: list[dict[str, float]] = []
    eval_rows: list[dict[str, float]] = []
    best: dict[str, Any] = {"score": (-1.0, -1e9)}
    env_steps = 0
    iteration = 0
    start = time.perf_counter()
    last_eval = start
    pbar = tqdm(total=1000, disable=not a.progress, unit="‰", desc=f"PPO seed {a.seed}")
    losses = {"policy": float("nan"), "value": float("nan"), "kl": float("nan")}

    def progress() -> float:
        return min(1.0, max((time.perf_counter() - start) / time_budget_s,
                            env_steps / step_budget))

    def run_check() -> None:
        exported = agent.export_actor()
        trim_facts: dict[str, Any] = {"applied": False}
        if a.trim:
            exported, trim_facts = trim_actor(exported, seed=a.seed)
        result = evaluate_batched(exported, a.eval_episodes, seed=10_000 + a.seed)
        if a.task == "track":
            result.update(evaluate_track_batched(exported, 128, seed=20_000 + a.seed))
        row = {"env_steps": float(env_steps), "wall_s": time.perf_counter() - start,
               "start_scale": env.start_scale, **result,
               "trimmed": float(trim_facts["applied"])}
        eval_rows.append(row)
        logger.info("eval at %.1f M steps: %s", env_steps / 1e6, result)
        # The check always flies the full cylinder, so a checkpoint from before the
        # curriculum ends competes on equal terms.
        score = eval_score(result)
        if score > best["score"]:
            best.update(score=score, actor=exported, row=row, trim=trim_facts)
            save_policy(out, exported)  # so an interrupted run still leaves its best

    if init_path is not None:
        run_check()  # the starting actor competes: a run never returns worse than its start
        last_eval = time.perf_counter()
    while progress() < 1.0:
        lr = learning_rate(a, progress()) * (1.0 if init_path is None else a.warm_lr_scale)
        for k, group in enumerate(optimizer.param_groups):
            group["lr"] = 0.0 if k == 0 and iteration < warmup else lr
        # a trained actor starts on the full start cylinder (no curriculum to forget it in)
        env.start_scale = curriculum_scale(a, env_steps) if init_path is None else 1.0

        # ---- rollout, advantages, update
        obs, cobs, last_values, stats = collect_rollout(agent, env, buf, obs=obs, cobs=cobs, a=a)
        env_steps += a.rollout_steps * a.num_envs
        advantages, returns = compute_gae(buf.rew, buf.val, buf.done, last_values,
                                          gamma=a.gamma, gae_lambda=a.gae_lambda)
        losses = ppo_update(agent, optimizer, buf, advantages=advantages, returns=returns, a=a)

        # ---- logging
        iteration += 1
        wall = time.perf_counter() - start
        row = {
            "iteration": float(iteration), "env_steps": float(env_steps), "wall_s": wall,
            "steps_per_s": env_steps / wall, "step_reward": stats.step_reward,
            **{f"reward/{k}": v for k, v in stats.reward_terms.items()},
            "ep_return": float(np.mean(stats.ep_returns)) if stats.ep_returns else float("nan"),
            "ep_length": float(np.mean(stats.ep_lengths)) if stats.ep_lengths else float("nan"),
            "policy_loss": losses["policy"], "value_loss": losses["value"],
            "approx_kl": losses["kl"], "log_std": float(agent.log_std.detach().mean()),
            "start_scale": env.start_scale, "lr": lr,
        }
        train_rows.append(row)
        pbar.n = int(1000 * progress())
        pbar.set_postfix(rew=f"{row['step_reward']:.3f}", ep=f"{row['ep_return']:.1f}",
                         sps=f"{row['steps_per_s'] / 1e3:.0f}k", r=f"{env.start_scale:.2f}",
                         ok=f"{100 * eval_rows[-1]['success_rate']:.0f}%" if eval_rows else "-")
        pbar.refresh()
        if time.perf_counter() - last_eval >= a.eval_every_s:
            run_check()
            last_eval = time.perf_counter()
            write_logs(out, train_rows, eval_rows)
    pbar.close()
    run_check()
    wall_s = time.perf_counter() - start

    metadata = run_metadata(a, env_steps=env_steps, iterations=iteration, wall_s=wall_s,
                            best=best, eval_rows=eval_rows, losses=losses)
    save_policy(out, best["actor"], metadata)
    write_logs(out, train_rows, eval_rows, plot=True)
    return metadata


def main(argv: Sequence[str] | None = None) -> int:
    """``canopy train [--seed N] [--minutes M | --steps N] [--out FILE] [--<setting> ...]``."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    meta = train(args)
    best = meta.get("best_eval") or {}
    print(f"saved {args.out} after {meta['env_steps']} steps in {meta['wall_time_s']:.0f} s "
          f"({meta['steps_per_s']:.0f} steps/s); best eval success "
          f"{100 * best.get('success_rate', 0.0):.1f} %, median error "
          f"{100 * best.get('pos_err_p50_m', float('nan')):.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
