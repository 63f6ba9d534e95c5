"""A compact, readable single-file PPO that trains the paper's hover policy in minutes on a CPU.

Why not Stable-Baselines3: it is not installed in this project, and the measurements decided
it: SB3 PPO + gym-pybullet-drones ran at 49–146 env steps/s on this machine
(``reference/training.md``), while this trainer on the batched numpy env of
:mod:`training.env` runs at ≈ 38–40 k env steps/s end to end (rollout, update and periodic
evaluation included; one torch thread, on the shared 2-core machine), so the trainer owns the
batch layout.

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
- *added:* a periodic deterministic evaluation (batched env, observation noise on, level
  starts at rest in the full cylinder, 5 s, plus 179° yaw steps both ways) keeps the best
  checkpoint: highest success rate, then the smallest worst ratio of hover RMS and yaw-step
  excursion to their bars.

Sections follow CleanRL's order: arguments, networks, algorithm pieces (GAE, loss) as
module-level functions, trim and evaluation, then the training loop in :func:`train`.
Outputs beside ``out``: ``<stem>.json`` metadata, ``<stem>_train.csv`` / ``<stem>_eval.csv``
logs and ``<stem>_reward.png`` (the paper's "evolution of the episode reward").
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import logging
import math
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from onboard.observation import ANG_VEL, LIN_VEL, OBS_DIM, POS_ERR, QUAT_ERR
from onboard.policy import ActorMlp, save_policy
from training.env import CRITIC_OBS_DIM, EnvConfig, HoverVecEnv
from training.reward import geodesic_angle_rad

logger = logging.getLogger(__name__)

DEFAULT_OUT = Path("runs/train/policy.pt")
"""Default weights file of ``canopy train``."""


# ================================================================== ARGUMENTS
@dataclass(frozen=True, slots=True)
class PpoArgs:
    """Every setting of a training run (saved in the metadata JSON)."""

    seed: int = 0
    """Seed of torch and of the environments."""
    minutes: float | None = 7.0
    """Wall-clock budget, min (None: no time limit)."""
    steps: int | None = None
    """Env-step budget (None: no step limit); the run stops at the first budget reached."""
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
    curriculum_steps: int = 8_000_000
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
    torch_threads: int = 1
    """torch intra-op threads."""
    progress: bool = True
    """Show the tqdm progress bar."""


_DEFAULTS = PpoArgs()


# ================================================================== NETWORKS
class RunningNorm(nn.Module):
    """Running mean / variance of observations (parallel-batch update), as frozen buffers.

    Args:
        size: Observation size.
    """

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
        self.actor = ActorMlp()
        self.critic = nn.Sequential(
            nn.Linear(CRITIC_OBS_DIM, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(),
            nn.Linear(64, 1),
        )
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
        actor = copy.deepcopy(self.actor)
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


# ================================================================== EVALUATION
def evaluate_batched(
    actor: nn.Module, episodes: int, seed: int, episode_steps: int = 500,
    yaw_step_episodes: int = 16,
) -> dict[str, float]:
    """Fly a deterministic actor in the batched env (noise on, no randomisation, no auto-reset).

    Two parts: ``episodes`` level, resting starts in the full cylinder with random target yaw
    (as ``canopy eval``), and ``yaw_step_episodes`` 180° yaw steps at the target.

    Args:
        actor: Maps (B, OBS_DIM) raw observations to mean actions.
        episodes: Random-start episodes (flown in parallel).
        seed: Seed of the starts and the noise.
        episode_steps: Length, control steps (500 = 5 s).
        yaw_step_episodes: 180° yaw-step episodes (0: skip).

    Returns:
        ``success_rate`` (not terminated, final error < 5 cm and attitude < 3°),
        ``pos_err_p50_m``, ``pos_err_p95_m``, ``att_err_p95_deg``, ``hover_rms_m`` (position
        error RMS over the last second), ``terminated_rate`` and ``yaw180_excursion_m`` (the
        largest position error during the yaw steps).
    """
    cfg = EnvConfig(num_envs=episodes, episode_steps=episode_steps + 1, randomize=False,
                    stagger=False, start_tilt_max_rad=0.0, start_speed_max_m_s=0.0,
                    start_rate_max_rad_s=0.0)
    env = HoverVecEnv(cfg, seed=seed)
    obs, _ = env.reset()
    failed = np.zeros(episodes, dtype=bool)
    sq_err = np.zeros(episodes)
    last_second = 100
    with torch.inference_mode():
        for step in range(episode_steps):
            action = actor(torch.from_numpy(obs)).numpy()
            obs, _, terminated, _, _ = env.step(action)
            failed |= terminated
            if step >= episode_steps - last_second:
                err = env.sim.pos_world_m - env.target_pos_world_m
                sq_err += np.sum(err * err, axis=1)
    err = np.linalg.norm(env.sim.pos_world_m - env.target_pos_world_m, axis=1)
    att = np.degrees(geodesic_angle_rad(env.sim.quat_world_xyzw, env.target_quat_world_xyzw))
    ok = ~failed & (err < 0.05) & (att < 3.0)
    alive = ~failed
    result = {
        "success_rate": float(ok.mean()),
        "pos_err_p50_m": float(np.median(err[alive])) if alive.any() else float("nan"),
        "pos_err_p95_m": float(np.percentile(err[alive], 95)) if alive.any() else float("nan"),
        "att_err_p95_deg": float(np.percentile(att[alive], 95)) if alive.any() else float("nan"),
        "hover_rms_m": float(np.sqrt(np.mean(sq_err[alive]) / last_second))
        if alive.any() else float("nan"),
        "terminated_rate": float(failed.mean()),
        "yaw180_excursion_m": float("nan"),
    }
    if yaw_step_episodes > 0:
        result["yaw180_excursion_m"] = _yaw_step_excursion(actor, yaw_step_episodes, seed)
    return result


def _yaw_step_excursion(actor: nn.Module, episodes: int, seed: int, steps: int = 300) -> float:
    """Largest position error while turning about 180° in place (level, resting start at the
    target): half of the episodes turn 179° one way, half the other (both ways round matter,
    and at exactly 180° the noise picks one)."""
    cfg = EnvConfig(num_envs=episodes, episode_steps=steps + 1, randomize=False, stagger=False,
                    start_radius_m=0.0, start_height_m=0.0)
    env = HoverVecEnv(cfg, seed=seed + 1)
    env.reset()
    start_yaw = env.rng.uniform(-math.pi, math.pi, episodes)
    half = 0.5 * start_yaw
    quat = np.stack([np.zeros(episodes), np.zeros(episodes), np.sin(half), np.cos(half)], axis=1)
    env.sim.reset(pos_world_m=env.target_pos_world_m, quat_world_xyzw=quat,
                  vel_world_m_s=np.zeros((episodes, 3)), omega_body_rad_s=np.zeros((episodes, 3)),
                  motor_rpm=np.full((episodes, 4), env.params.hover_rpm))
    turn = np.where(np.arange(episodes) % 2 == 0, 1.0, -1.0) * (math.pi - math.radians(1.0))
    target_yaw = start_yaw + turn
    env.target_yaw_rad[:] = target_yaw
    env.target_quat_world_xyzw[:] = np.stack(
        [np.zeros(episodes), np.zeros(episodes), np.sin(target_yaw / 2), np.cos(target_yaw / 2)],
        axis=1)
    obs, _ = env.observations()
    worst = np.zeros(episodes)
    with torch.inference_mode():
        for _ in range(steps):
            obs, _, terminated, _, _ = env.step(actor(torch.from_numpy(obs)).numpy())
            err = np.linalg.norm(env.sim.pos_world_m - env.target_pos_world_m, axis=1)
            worst = np.maximum(worst, np.where(terminated, np.inf, err))
    return float(np.max(worst))


def _eval_score(result: dict[str, float]) -> tuple[float, float]:
    """Higher is better: success rate first, then the worst ratio of a precision number to its
    bar: the position RMS over the last second (hover precision, bar 1 cm) and the 180° yaw-step
    excursion (bar 5 cm)."""
    ratios = [result["hover_rms_m"] / 0.01]
    if math.isfinite(result.get("yaw180_excursion_m", float("nan"))):
        ratios.append(result["yaw180_excursion_m"] / 0.05)
    worst = max(ratios)
    return (result["success_rate"], -worst if math.isfinite(worst) else -1e9)


def _git_rev() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, check=False, cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _plot_reward(train_rows: list[dict[str, float]], eval_rows: list[dict[str, float]],
                 path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    steps = [r["env_steps"] / 1e6 for r in train_rows if math.isfinite(r["ep_return"])]
    rets = [r["ep_return"] for r in train_rows if math.isfinite(r["ep_return"])]
    ax.plot(steps, rets, color="tab:blue", label="mean episode reward (training)")
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel("episode reward (paper's reward, sum over ≤ 5 s)")
    ax.grid(True, alpha=0.3)
    if eval_rows:
        ax2 = ax.twinx()
        ax2.plot([r["env_steps"] / 1e6 for r in eval_rows],
                 [100 * r["success_rate"] for r in eval_rows], "o-", color="tab:green",
                 label="eval success (%)")
        ax2.set_ylabel("eval success, %")
        ax2.set_ylim(-2, 102)
        ax2.legend(loc="lower right")
    ax.legend(loc="upper left")
    ax.set_title("Evolution of the episode reward")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _write_csv(path: Path, rows: list[dict[str, float]]) -> None:
    if not rows:
        return
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


# ================================================================== TRAINING LOOP
def train(
    seed: int = 0,
    minutes: float | None = None,
    steps: int | None = None,
    out: str | Path = DEFAULT_OUT,
    args: PpoArgs | None = None,
) -> dict[str, Any]:
    """Train the paper's policy from scratch with PPO and save the best checkpoint.

    Args:
        seed: Seed of torch and the environments.
        minutes: Wall-clock budget, min (None with ``steps`` None: the default budget).
        steps: Env-step budget (None: none).
        out: Weights file to write (metadata and logs go beside it).
        args: Every other setting (defaults: :class:`PpoArgs`).

    Returns:
        The metadata written to ``<out stem>.json`` (seed, steps, wall time, eval numbers,
        git revision, losses, settings).
    """
    base = args if args is not None else PpoArgs()
    if minutes is None and steps is None:
        minutes = base.minutes
    a = dataclasses.replace(base, seed=seed, minutes=minutes, steps=steps)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.torch_threads)
    time_budget_s = a.minutes * 60.0 if a.minutes is not None else math.inf
    step_budget = a.steps if a.steps is not None else math.inf

    env = HoverVecEnv(EnvConfig(num_envs=a.num_envs, randomize=a.randomize,
                                at_target_fraction=a.at_target_fraction), seed=a.seed)
    env.start_scale = a.curriculum_start_scale
    agent = ActorCritic(a.init_log_std)
    optimizer = torch.optim.Adam(agent.parameters(), lr=a.lr_start, eps=1e-5)
    actor_params = [*agent.actor.parameters(), agent.log_std]
    critic_params = list(agent.critic.parameters())

    T, N = a.rollout_steps, a.num_envs
    obs_buf = torch.zeros((T, N, OBS_DIM))
    cobs_buf = torch.zeros((T, N, CRITIC_OBS_DIM))
    act_buf = torch.zeros((T, N, 4))
    logp_buf = torch.zeros((T, N))
    rew_buf = torch.zeros((T, N))
    done_buf = torch.zeros((T, N))
    val_buf = torch.zeros((T, N))

    obs_np, info = env.reset()
    obs = torch.from_numpy(obs_np)
    cobs = torch.from_numpy(info["critic_obs"])  # type: ignore[arg-type]
    agent.obs_norm.update(obs)
    agent.critic_norm.update(cobs)

    train_rows: list[dict[str, float]] = []
    eval_rows: list[dict[str, float]] = []
    best: dict[str, Any] = {"score": (-1.0, -1e9)}
    env_steps = 0
    iteration = 0
    ep_returns: list[float] = []
    ep_lengths: list[float] = []
    start = time.perf_counter()
    last_eval = start
    pbar = tqdm(total=None if a.minutes is None and a.steps is None else 1000,
                disable=not a.progress, unit="‰", desc=f"PPO seed {a.seed}")
    losses = {"policy": float("nan"), "value": float("nan"), "kl": float("nan")}

    def progress() -> float:
        return min(1.0, max((time.perf_counter() - start) / time_budget_s,
                            env_steps / step_budget))

    def run_eval() -> None:
        exported = agent.export_actor()
        trim_facts: dict[str, Any] = {"applied": False}
        if a.trim:
            exported, trim_facts = trim_actor(exported, seed=a.seed)
        result = evaluate_batched(exported, a.eval_episodes, seed=10_000 + a.seed)
        row = {"env_steps": float(env_steps), "wall_s": time.perf_counter() - start,
               "start_scale": env.start_scale, **result,
               "trimmed": float(trim_facts["applied"])}
        eval_rows.append(row)
        logger.info("eval at %.1f M steps: %s", env_steps / 1e6, result)
        # The checkpoint eval always flies the full cylinder, so a checkpoint from before the
        # curriculum ends competes on equal terms.
        score = _eval_score(result)
        if score > best["score"]:
            best.update(score=score, actor=exported, row=row, trim=trim_facts)
            save_policy(out, exported)  # so an interrupted run still leaves its best

    while progress() < 1.0:
        frac = progress()
        lr = a.lr_start + (a.lr_end - a.lr_start) * frac
        for group in optimizer.param_groups:
            group["lr"] = lr
        env.start_scale = min(1.0, a.curriculum_start_scale + (1.0 - a.curriculum_start_scale)
                              * env_steps / max(1, a.curriculum_steps))

        # ---- rollout
        rollout_rewards = 0.0
        with torch.no_grad():
            for t in range(T):
                dist = agent.distribution(obs, a.log_std_min)
                action = dist.sample()
                obs_buf[t], cobs_buf[t], act_buf[t] = obs, cobs, action
                logp_buf[t] = dist.log_prob(action).sum(-1)
                val_buf[t] = agent.value(cobs)
                next_obs, reward, terminated, truncated, info = env.step(action.numpy())
                rollout_rewards += float(reward.mean())
                r = torch.from_numpy(reward) * a.reward_scale
                if truncated.any():  # bootstrap time-outs with V(s') of the final observation
                    idx = torch.from_numpy(np.flatnonzero(truncated))
                    final_cobs = torch.from_numpy(info["final_critic_obs"])[idx]  # type: ignore[arg-type]
                    r[idx] += a.gamma * agent.value(final_cobs)
                rew_buf[t] = r
                done_buf[t] = torch.from_numpy((terminated | truncated).astype(np.float32))
                if "episode_return" in info:
                    ep_returns += list(info["episode_return"])  # type: ignore[call-overload]
                    ep_lengths += list(info["episode_length"])  # type: ignore[call-overload]
                obs = torch.from_numpy(next_obs)
                cobs = torch.from_numpy(info["critic_obs"])  # type: ignore[arg-type]
            last_values = agent.value(cobs)
        env_steps += T * N
        advantages, returns = compute_gae(rew_buf, val_buf, done_buf, last_values,
                                          gamma=a.gamma, gae_lambda=a.gae_lambda)

        # ---- update (with the normalisation the rollout was collected under)
        b_obs, b_cobs = obs_buf.reshape(-1, OBS_DIM), cobs_buf.reshape(-1, CRITIC_OBS_DIM)
        b_act, b_logp = act_buf.reshape(-1, 4), logp_buf.reshape(-1)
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
        agent.obs_norm.update(obs_buf)  # the next rollout uses the new statistics
        agent.critic_norm.update(cobs_buf)
        losses = {"policy": float(policy_loss.detach()), "value": float(value_loss.detach()),
                  "kl": float(approx_kl.detach())}
        if not all(math.isfinite(v) for v in losses.values()):
            raise FloatingPointError(f"non-finite PPO loss at iteration {iteration}: {losses}")

        # ---- logging
        iteration += 1
        wall = time.perf_counter() - start
        row = {
            "iteration": float(iteration), "env_steps": float(env_steps), "wall_s": wall,
            "steps_per_s": env_steps / wall, "step_reward": rollout_rewards / T,
            "ep_return": float(np.mean(ep_returns)) if ep_returns else float("nan"),
            "ep_length": float(np.mean(ep_lengths)) if ep_lengths else float("nan"),
            "policy_loss": losses["policy"], "value_loss": losses["value"],
            "approx_kl": losses["kl"], "log_std": float(agent.log_std.detach().mean()),
            "start_scale": env.start_scale, "lr": lr,
        }
        train_rows.append(row)
        ep_returns, ep_lengths = [], []
        pbar.n = int(1000 * progress())
        pbar.set_postfix(rew=f"{row['step_reward']:.3f}", ep=f"{row['ep_return']:.1f}",
                         sps=f"{row['steps_per_s'] / 1e3:.0f}k", r=f"{env.start_scale:.2f}",
                         ok=f"{100 * eval_rows[-1]['success_rate']:.0f}%" if eval_rows else "-")
        pbar.refresh()
        if time.perf_counter() - last_eval >= a.eval_every_s:
            run_eval()
            last_eval = time.perf_counter()
            _write_csv(out.with_name(out.stem + "_train.csv"), train_rows)
            _write_csv(out.with_name(out.stem + "_eval.csv"), eval_rows)
    pbar.close()
    run_eval()
    wall_s = time.perf_counter() - start

    metadata: dict[str, Any] = {
        "policy": out.stem,
        "interface": "paper: 17 obs (pos err, err quat, lin vel, ang vel, last action) -> 4 rpm",
        "network": "MLP 17-64-64-4 tanh, observation normalisation folded into layer 1",
        "seed": a.seed,
        "env_steps": env_steps,
        "iterations": iteration,
        "wall_time_s": round(wall_s, 2),
        "steps_per_s": round(env_steps / wall_s, 1),
        "best_eval": best.get("row"),
        "trim": best.get("trim"),
        "final_eval": eval_rows[-1] if eval_rows else None,
        "final_losses": losses,
        "git_rev": _git_rev(),
        "torch": torch.__version__,
        "settings": dataclasses.asdict(a),
    }
    save_policy(out, best["actor"], metadata)
    _write_csv(out.with_name(out.stem + "_train.csv"), train_rows)
    _write_csv(out.with_name(out.stem + "_eval.csv"), eval_rows)
    if train_rows:
        _plot_reward(train_rows, eval_rows, out.with_name(out.stem + "_reward.png"))
    return metadata


def main(argv: Sequence[str] | None = None) -> int:
    """``canopy train [--seed N] [--minutes M | --steps N] [--out FILE]``."""
    parser = argparse.ArgumentParser(prog="canopy train", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--minutes", type=float, default=None,
                        help=f"wall-clock budget (default {_DEFAULTS.minutes} min)")
    budget.add_argument("--steps", type=int, default=None, help="env-step budget")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--threads", type=int, default=_DEFAULTS.torch_threads)
    parser.add_argument("--no-progress", action="store_true")
    ns = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = PpoArgs(torch_threads=ns.threads, progress=not ns.no_progress)
    meta = train(ns.seed, minutes=ns.minutes, steps=ns.steps, out=ns.out, args=args)
    best = meta.get("best_eval") or {}
    print(f"saved {ns.out} after {meta['env_steps']} steps in {meta['wall_time_s']:.0f} s "
          f"({meta['steps_per_s']:.0f} steps/s); best eval success "
          f"{100 * best.get('success_rate', 0.0):.1f} %, median error "
          f"{100 * best.get('pos_err_p50_m', float('nan')):.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
