"""``canopy eval`` core: flies in PyBullet and writes eval.json with exactly the issue's keys."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from onboard.policy import ActorMlp, save_policy
from training.evaluate import EVAL_KEYS, evaluate


def test_that_eval_writes_the_issue_keys_and_plots(tmp_path: Path) -> None:
    torch.manual_seed(0)
    policy = save_policy(tmp_path / "p.pt", ActorMlp())

    result = evaluate(policy, episodes=2, out_dir=tmp_path / "eval", seed=0)

    written = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert tuple(written) == EVAL_KEYS
    assert set(EVAL_KEYS) == {
        "episodes", "success_rate", "final_pos_err_p50_m", "final_pos_err_p95_m",
        "final_yaw_err_p95_deg", "hover_pos_rms_m", "hover_yaw_rms_deg", "yaw180_settle_s",
        "yaw180_pos_excursion_m", "step_1m_overshoot_m", "crashes", "policy", "noise"}
    assert written["episodes"] == 2 and 0.0 <= written["success_rate"] <= 1.0
    assert written["noise"]["pos_err_m"] > 0.0
    assert result["policy"] == str(policy)
    for name in ("step_responses.png", "error_histograms.png", "eval_details.json"):
        assert (tmp_path / "eval" / name).exists()
