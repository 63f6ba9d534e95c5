"""``canopy eval`` core: flies in PyBullet and writes eval.json with exactly the issue's keys."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from onboard.policy import DEFAULT_POLICY_PATH, ActorMlp, save_policy
from training.evaluate import (
    EVAL_KEYS,
    TRACK_EVAL_KEYS,
    TRACK_EVAL_SEED_BASE,
    evaluate,
    evaluate_track,
)


def test_that_eval_writes_the_issue_keys_and_plots(tmp_path: Path) -> None:
    torch.manual_seed(0)
    policy = save_policy(tmp_path / "p.pt", ActorMlp())

    result = evaluate(policy, episodes=2, out_dir=tmp_path / "eval", seed=0)

    written = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert tuple(written) == EVAL_KEYS
    assert set(EVAL_KEYS) == {
        "episodes", "success_rate", "final_pos_err_p50_m", "final_pos_err_p95_m",
        "final_yaw_err_p95_deg", "hover_pos_rms_m", "hover_yaw_rms_deg", "yaw180_settle_s",
        "yaw180_pos_excursion_m", "step_1m_overshoot_m", "crashes", "policy", "noise",
        "conditions", "starts"}
    assert written["episodes"] == 2 and 0.0 <= written["success_rate"] <= 1.0
    assert written["noise"]["pos_m"] > 0.0  # the paper conditions are the default
    assert written["conditions"]["name"] == "paper" and written["starts"] == "perturbed"
    assert result["policy"] == str(policy)
    for name in ("step_responses.png", "error_histograms.png", "eval_details.json"):
        assert (tmp_path / "eval" / name).exists()


def test_that_the_shipped_policy_meets_the_success_bar_on_perturbed_starts(
        tmp_path: Path) -> None:
    from onboard.policy import DEFAULT_POLICY_PATH
    from training.bars import HOVER_RMS_M

    result = evaluate(DEFAULT_POLICY_PATH, episodes=8, out_dir=tmp_path / "eval", seed=11,
                      conditions="paper", starts="perturbed")
    assert result["success_rate"] == 1.0 and result["crashes"] == 0
    assert result["hover_pos_rms_m"] < HOVER_RMS_M


def test_that_a_mismatched_airframe_is_flown_by_the_simulator_only(tmp_path: Path) -> None:
    from onboard.policy import DEFAULT_POLICY_PATH

    nominal = evaluate(DEFAULT_POLICY_PATH, episodes=1, out_dir=tmp_path / "a", seed=2,
                       conditions="ideal", starts="level")
    heavy = evaluate(DEFAULT_POLICY_PATH, episodes=1, out_dir=tmp_path / "b", seed=2,
                     conditions="mismatch", starts="level")
    assert heavy["conditions"]["airframe"]["mass_scale"] == 1.03
    # the policy has no integral action: the heavier, weaker airframe hovers off target
    assert heavy["hover_pos_rms_m"] > 3 * nominal["hover_pos_rms_m"]


def test_that_eval_track_writes_its_keys(tmp_path: Path) -> None:
    result = evaluate_track(DEFAULT_POLICY_PATH, episodes=1, out_dir=tmp_path / "track", seed=0)

    written = json.loads((tmp_path / "track" / "eval.json").read_text())
    assert tuple(written) == TRACK_EVAL_KEYS
    assert written["task"] == "track" and written["episodes"] == 1
    assert written["observation"] == {"kind": "paper", "version": 1}
    assert written["trajectory_seed"] == TRACK_EVAL_SEED_BASE
    for key in ("track_rmse_m", "track_pos_err_p95_m", "circle_0p5_rmse_m"):
        assert math.isfinite(written[key]) and written[key] >= 0.0
    assert result["integrator"] is True
