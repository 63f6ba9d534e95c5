"""The trainer's outputs beside the weights file: CSV logs and the episode-reward plot."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path


def write_csv(path: Path, rows: Sequence[dict[str, float]]) -> None:
    """One row per dict, the header from the first row's keys (nothing written for no rows)."""
    if not rows:
        return
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def plot_reward(train_rows: Sequence[dict[str, float]], eval_rows: Sequence[dict[str, float]],
                path: Path) -> None:
    """The paper's "evolution of the episode reward": mean training episode reward against env
    steps, with the check's success rate on a second axis."""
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


def write_logs(out: Path, train_rows: Sequence[dict[str, float]],
               eval_rows: Sequence[dict[str, float]], *, plot: bool = False) -> None:
    """``<stem>_train.csv`` and ``<stem>_eval.csv`` beside ``out`` (and ``<stem>_reward.png``)."""
    write_csv(out.with_name(out.stem + "_train.csv"), train_rows)
    write_csv(out.with_name(out.stem + "_eval.csv"), eval_rows)
    if plot and train_rows:
        plot_reward(train_rows, eval_rows, out.with_name(out.stem + "_reward.png"))
