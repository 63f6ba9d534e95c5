"""Stable-Baselines3 PPO against canopy's PPO on the same batched env, same wall budget.

``python -m training.compare_sb3 [--seconds 150] [--seed 0] [--out runs/compare_sb3]`` trains
canopy's :func:`training.ppo.train` and then SB3's ``PPO`` (needs the ``sb3`` extra), one after
the other, each for ``--seconds`` of wall time on one torch thread, and prints a table: env
steps/s *with learning* (rollouts, updates and the periodic checks included) and the wall time
and env steps to the first in-training check that meets every bar (:mod:`training.bars`).

Both learners get the same env recipe: :class:`training.env.HoverVecEnv` with domain
randomisation, half of the episodes at the target, the start-radius curriculum, reward × 0.1,
time-outs bootstrapped; the same sizes (N = 1024, T = 32, minibatch 4096, 5 epochs), Adam with
the learning rate linear 1e-3 → 1e-4 over the wall budget, γ, λ, clip, value weight, a
17 → 64 → 64 → 4 tanh actor with log std starting at −0.7, orthogonal init, running
observation normalisation (SB3: ``VecNormalize``). The same check every 30 s: the actor with
its normalisation folded in, trimmed (:func:`training.ppo.trim_actor`), flown by
:func:`training.evaluate.evaluate_batched` (300 episodes plus the yaw steps). What stays
SB3's own: a symmetric critic (no privileged observation), one grad-norm clip over both
networks, no log-std floor.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from onboard.policy import ActorMlp
from training.bars import SUCCESS_RATE_MIN, meets_bars
from training.env import EnvConfig, HoverVecEnv
from training.evaluate import eval_score, evaluate_batched
from training.ppo import PpoArgs, curriculum_scale, learning_rate, torch_threads, train, trim_actor

logger = logging.getLogger(__name__)


def _first(rows: Sequence[dict[str, float]], every_bar: bool) -> str:
    """Wall time and env steps of the first check at the bar(s), or "not reached"."""
    hit = next((r for r in rows if (meets_bars(r) if every_bar
                                    else r["success_rate"] >= SUCCESS_RATE_MIN)), None)
    return f"{hit['wall_s']:.0f} s / {hit['env_steps'] / 1e6:.1f} M" if hit else "not reached"


def run_canopy(seconds: float, seed: int, out_dir: Path) -> dict[str, Any]:
    """canopy's trainer for ``seconds`` of wall time; its eval rows and throughput."""
    out = out_dir / "canopy" / "policy.pt"
    meta = train(PpoArgs(seed=seed, minutes=seconds / 60.0, out=out, progress=False))
    with out.with_name(out.stem + "_eval.csv").open() as fh:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    return {"trainer": "canopy", "env_steps": meta["env_steps"], "wall_s": meta["wall_time_s"],
            "eval_rows": rows}


def _export_sb3_actor(model: Any, venv: Any) -> ActorMlp:
    """SB3's actor as the paper's :class:`ActorMlp`, ``VecNormalize`` folded into layer 1."""
    actor = ActorMlp()
    net = model.policy.mlp_extractor.policy_net
    linears = [m for m in actor.net if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for dst, src in zip(linears, (net[0], net[2], model.policy.action_net), strict=True):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
        std = torch.tensor(np.sqrt(venv.obs_rms.var + venv.epsilon), dtype=torch.float32)
        mean = torch.tensor(venv.obs_rms.mean, dtype=torch.float32)
        layer = actor.first_layer
        layer.weight.div_(std)
        layer.bias.sub_(layer.weight @ mean)
    return actor.eval()


def run_sb3(seconds: float, seed: int, args: PpoArgs | None = None) -> dict[str, Any]:
    """SB3 PPO on :class:`training.sb3_adapter.HoverSb3VecEnv` for ``seconds`` of wall time."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from training.sb3_adapter import HoverSb3VecEnv

    a = args if args is not None else PpoArgs(seed=seed)
    torch.set_num_threads(torch_threads(a.torch_threads))
    env = HoverVecEnv(EnvConfig(num_envs=a.num_envs, randomize=a.randomize,
                                at_target_fraction=a.at_target_fraction), seed=seed)
    venv = VecNormalize(HoverSb3VecEnv(env, reward_scale=a.reward_scale), norm_obs=True,
                        norm_reward=False, clip_obs=1e9, gamma=a.gamma, epsilon=1e-8)
    clock = {"start": time.perf_counter()}

    def lr(_progress_remaining: float) -> float:
        return learning_rate(a, min(1.0, (time.perf_counter() - clock["start"]) / seconds))

    rows: list[dict[str, float]] = []

    class Budget(BaseCallback):
        def _on_training_start(self) -> None:
            clock["start"] = self.last_eval = time.perf_counter()

        def _on_rollout_start(self) -> None:
            env.start_scale = curriculum_scale(a, self.num_timesteps)
            if time.perf_counter() - self.last_eval >= a.eval_every_s:
                self.check()
                self.last_eval = time.perf_counter()

        def check(self) -> None:
            actor, _ = trim_actor(_export_sb3_actor(self.model, venv), seed=seed)
            result = evaluate_batched(actor, a.eval_episodes, seed=10_000 + seed)
            rows.append({"env_steps": float(self.num_timesteps),
                         "wall_s": time.perf_counter() - clock["start"], **result})

        def _on_step(self) -> bool:
            return time.perf_counter() - clock["start"] < seconds

    model = PPO("MlpPolicy", venv, learning_rate=lr, n_steps=a.rollout_steps,
                batch_size=a.minibatch_size, n_epochs=a.epochs, gamma=a.gamma,
                gae_lambda=a.gae_lambda, clip_range=a.clip_coef, ent_coef=a.ent_coef,
                vf_coef=a.vf_coef, max_grad_norm=a.max_grad_norm_actor, seed=seed, device="cpu",
                policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]},
                               "activation_fn": nn.Tanh, "log_std_init": a.init_log_std})
    callback = Budget()
    model.learn(total_timesteps=10**12, callback=callback)
    callback.check()  # the final check, as canopy's trainer does
    wall_s = time.perf_counter() - clock["start"]
    return {"trainer": "sb3", "env_steps": int(model.num_timesteps), "wall_s": wall_s,
            "eval_rows": rows}


def _fmt(v: float, scale: float = 1.0, digits: int = 1) -> str:
    return f"{v * scale:.{digits}f}" if math.isfinite(v) else "–"


def table(results: Sequence[dict[str, Any]]) -> str:
    """Markdown table of :func:`run_canopy` / :func:`run_sb3` results."""
    lines = ["| trainer | env steps | wall s | env steps/s (with learning) | checks | "
             "first check ≥ 99 % success: wall / steps | first check at every bar: wall / "
             "steps | best check: success %, hover RMS mm, 180° excursion cm |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        rows = r["eval_rows"]
        best = max(rows, key=eval_score) if rows else {}
        lines.append(
            f"| {r['trainer']} | {r['env_steps'] / 1e6:.2f} M | {r['wall_s']:.0f} | "
            f"{r['env_steps'] / r['wall_s']:.0f} | {len(rows)} | {_first(rows, False)} | "
            f"{_first(rows, True)} | "
            f"{_fmt(best.get('success_rate', math.nan), 100)}, "
            f"{_fmt(best.get('hover_rms_m', math.nan), 1e3)}, "
            f"{_fmt(best.get('yaw180_excursion_m', math.nan), 100)} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run both trainers back to back and print the table (and write ``compare.json``)."""
    parser = argparse.ArgumentParser(prog="training.compare_sb3",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=150.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/compare_sb3"))
    parser.add_argument("--order", default="canopy,sb3",
                        help="trainers to run, in this order (canopy, sb3 or both)")
    parser.add_argument("--table-only", action="store_true",
                        help="print the table of an earlier run's compare.json in --out")
    ns = parser.parse_args(argv)
    if ns.table_only:
        print(table(json.loads((ns.out / "compare.json").read_text())))
        return 0
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    ns.out.mkdir(parents=True, exist_ok=True)
    runners = {"canopy": lambda: run_canopy(ns.seconds, ns.seed, ns.out),
               "sb3": lambda: run_sb3(ns.seconds, ns.seed)}
    results = [runners[name]() for name in ns.order.split(",")]
    (ns.out / "compare.json").write_text(json.dumps(results, indent=2) + "\n")
    print(table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
