"""`canopy campaign`'s pure parts: the file, the grid and its sample, the resume decision, the
results (fake reports here only: the summariser's input), the pool-vs-Ray comparison."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from canopy.campaign import (
    NUMBER_KEYS,
    CampaignFileError,
    RunSpec,
    campaign_grid,
    compare_runs,
    finished_report,
    full_grid,
    load_campaign,
    loads_campaign,
    prepare_run,
    report_row,
    summary_table,
    write_results,
)
from canopy.cli import main
from canopy.fly import INTERRUPTED, REPORT_KEYS, write_report

GRID = """
[campaign]
scenarios = ["circle", "scan"]
conditions = ["paper", "breeze"]
controllers = ["rl", "pid"]
policies = ["paper_track", "paper_hover"]
seeds = [0, 1, 2]
"""


def _problems(text: str, tmp_path: Path | None = None) -> str:
    with pytest.raises(CampaignFileError) as info:
        loads_campaign(text, "c.toml", tmp_path)
    return str(info.value)


def test_that_the_grid_is_the_product_and_policies_multiply_only_rl() -> None:
    campaign = loads_campaign(GRID, "study.toml")
    grid = full_grid(campaign)
    # 2 scenarios x 2 conditions x (rl x 2 policies + pid) x 3 seeds
    assert len(grid) == 2 * 2 * 3 * 3
    assert {(r.controller, r.policy) for r in grid} == {
        ("rl", "paper_track"), ("rl", "paper_hover"), ("pid", None)}
    assert len({r.run_id for r in grid}) == len(grid)
    assert campaign.name == "study" and campaign.out_dir == Path("runs/campaign-study")
    assert campaign.speed == 4.0 and campaign_grid(campaign) == grid


def test_that_a_sample_is_a_reproducible_subset_in_grid_order() -> None:
    text = GRID + "sample = 7\n"
    first = campaign_grid(loads_campaign(text))
    assert len(first) == 7 and first == campaign_grid(loads_campaign(text))
    grid = full_grid(loads_campaign(text))
    assert [grid.index(r) for r in first] == sorted(grid.index(r) for r in first)
    others = [campaign_grid(loads_campaign(text + f"sample_seed = {s}\n")) for s in range(1, 6)]
    assert any(o != first for o in others)


@pytest.mark.parametrize(("text", "expected"), [
    ("[campaign]\nseeds = [0]\n", "campaign.scenarios: required field is missing"),
    ('[campaign]\nscenarios = ["circle"]\nseeds = [0]\nbogus = 1\n', "campaign.bogus: unknown key"),
    ('[campaign]\nscenarios = ["circle"]\nseeds = [0]\ncontrollers = ["mpc"]\n',
     "campaign.controllers[0]"),
    ('[campaign]\nscenarios = ["circle", "nowhere"]\nseeds = [0]\n',
     "campaign.scenarios[1]: 'nowhere' is neither a shipped scenario"),
    ('[campaign]\nscenarios = ["circle"]\nseeds = [0]\nconditions = ["gale"]\n',
     "campaign.conditions[0]: invalid flight conditions gale:\n  <name>: not a preset"),
    ('[campaign]\nscenarios = ["circle"]\nseeds = [0]\npolicies = ["nope"]\n',
     "campaign.policies[0]: no policy"),
    ('[campaign]\nscenarios = ["circle"]\nseeds = [0, 1, 0]\n', "campaign.seeds[2]: '0' again"),
    ('[campaign]\nscenarios = ["circle"]\nseeds = [-1]\n', "campaign.seeds[0]"),
    ('[campaign]\nscenarios = ["circle"]\nseeds = [0]\nspeed = -2.0\n', "campaign.speed"),
    ('[campaign]\nscenarios = ["circle"]\nseeds = [0]\nspeed = "fast"\n', "campaign.speed"),
    ('[campaign]\nscenarios = ["circle"]\nseeds = [0, 1]\nsample = 3\n',
     "campaign.sample: must be <= the grid's 2 runs (got 3)"),
    ("[campaign\n", "<toml>: not valid TOML"),
    ("scenarios = []\n", "campaign: required field is missing"),
])
def test_that_a_bad_campaign_file_is_refused_naming_the_field(text: str, expected: str) -> None:
    assert expected in _problems(text)


def test_that_files_are_relative_to_the_campaign_and_a_bad_mission_is_named(
        tmp_path: Path) -> None:
    (tmp_path / "hop.toml").write_text(
        'name = "hop"\nforest = "missing.toml"\n[start]\nposition_m = [1.0, 1.0]\n'
        '[[task]]\nkind = "inspect"\ntargets = [{ position_m = [2.0, 1.0, 1.0], yaw_deg = 0.0 }]\n')
    (tmp_path / "c.toml").write_text('[campaign]\nscenarios = ["hop.toml"]\nseeds = [0]\n')
    with pytest.raises(CampaignFileError) as info:
        load_campaign(tmp_path / "c.toml")
    assert "campaign.scenarios[0]: invalid mission" in str(info.value)
    assert "forest" in str(info.value)


def test_that_canopy_campaign_exits_2_on_a_bad_file(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[campaign]\nscenarios = ["circle"]\nseeds = "three"\n')
    assert main(["campaign", str(path)]) == 2
    assert "campaign.seeds" in capsys.readouterr().err
    assert main(["campaign", str(tmp_path / "absent.toml")]) == 2
    assert "<file>: cannot be read" in capsys.readouterr().err


SPEC = RunSpec(scenario="circle", scenario_target="circle", conditions="paper",
               conditions_target="paper", controller="pid", policy=None, policy_target=None,
               seed=1)


def _report(**changes: Any) -> dict[str, Any]:
    report: dict[str, Any] = dict.fromkeys(REPORT_KEYS)
    report.update(scenario="circle", controller="pid", completed=True, failure=None,
                  fallback_engaged=False, collisions=0)
    report.update(changes)
    return report


def test_that_only_a_whole_uninterrupted_report_of_the_same_run_counts_as_finished(
        tmp_path: Path) -> None:
    run_dir = tmp_path / SPEC.run_id
    assert finished_report(run_dir, SPEC) is None  # never flown
    prepare_run(run_dir, SPEC)
    assert finished_report(run_dir, SPEC) is None  # started, no report
    (run_dir / "report.json").write_text('{"scenario": "circ')  # cut short by a crash
    assert finished_report(run_dir, SPEC) is None
    write_report(run_dir / "report.json", _report(failure=INTERRUPTED, completed=False))
    assert finished_report(run_dir, SPEC) is None  # landed on Ctrl-C: fly it again
    partial = _report()
    del partial["min_clearance_m"]
    write_report(run_dir / "report.json", partial)
    assert finished_report(run_dir, SPEC) is None  # not every key
    write_report(run_dir / "report.json", _report(
        completed=False, failure="the stack did not come up within 60 s"))
    assert finished_report(run_dir, SPEC) is None  # it never flew (a loaded machine): again
    write_report(run_dir / "report.json", _report(completed=False, failure="collision (1)"))
    assert finished_report(run_dir, SPEC)["failure"] == "collision (1)"  # a failed run is done
    other = RunSpec(**{**SPEC.to_dict(), "seed": 2})
    assert finished_report(run_dir, other) is None  # the folder holds another run
    (run_dir / "stale.txt").write_text("x")
    prepare_run(run_dir, SPEC)  # flying again starts from an empty folder
    assert sorted(p.name for p in run_dir.iterdir()) == ["run.json"]


def _row(condition: str, seed: int, rmse: float | None, *, ok: bool = True,
         view: list[float | None] | None = None) -> dict[str, Any]:
    spec = RunSpec(**{**SPEC.to_dict(), "conditions": condition, "seed": seed})
    return report_row(spec, _report(completed=ok, failure=None if ok else "timeout",
                                    tracking_err_rmse_m=rmse, view_pose_err_m=view,
                                    duration_sim_s=50.0 + seed))


def test_that_the_summary_gives_pass_rate_median_and_quartiles_per_cell() -> None:
    rows = [_row("paper", s, v) for s, v in enumerate([0.01, 0.02, 0.03, 0.04, 0.05])]
    rows += [_row("breeze", 0, 0.1, ok=False), _row("breeze", 1, 0.3)]
    text = summary_table(rows)
    lines = text.splitlines()
    assert lines[0].startswith("| scenario | condition | controller | policy | runs | passed |")
    breeze, paper = lines[2], lines[3]  # cells sorted
    assert "| breeze |" in breeze and "| 2 | 1/2 (50 %) |" in breeze
    assert "0.200 [0.150–0.250]" in breeze  # numpy's linear percentiles of 0.1, 0.3
    assert "| 5 | 5/5 (100 %) |" in paper and "0.030 [0.020–0.040]" in paper
    assert "52.0 [51.0–53.0]" in paper  # sim s over seeds 0..4
    assert paper.count("–") >= 3  # metrics that do not apply (no view poses, ...)


def test_that_a_per_target_metric_is_its_worst_and_never_reached_is_infinite() -> None:
    assert _row("paper", 0, 0.1, view=[0.02, 0.05])["view_pose_err_m"] == 0.05
    assert math.isinf(_row("paper", 0, 0.1, view=[0.02, None])["view_pose_err_m"])
    assert "never" in summary_table([_row("paper", 0, 0.1, view=[None])])


def test_that_the_results_are_one_parquet_row_per_run_with_the_whole_report(
        tmp_path: Path) -> None:
    rows = [_row("paper", 0, 0.01), _row("paper", 1, None, ok=False)]
    write_results(rows, tmp_path)
    table = pq.read_table(tmp_path / "results.parquet")
    assert table.num_rows == 2
    assert {"scenario", "condition", "controller", "policy", "seed", "passed",
            *NUMBER_KEYS, "report_json"} <= set(table.column_names)
    assert table["passed"].to_pylist() == [True, False]
    assert table["tracking_err_rmse_m"].to_pylist() == [0.01, None]
    assert json.loads(table["report_json"][1].as_py())["failure"] == "timeout"
    assert (tmp_path / "metrics.png").stat().st_size > 10_000
    assert "| 2 | 1/2 (50 %) |" in (tmp_path / "summary.md").read_text()
    write_results([], tmp_path)  # an interrupted campaign with nothing finished yet
    assert pq.read_table(tmp_path / "results.parquet").num_rows == 0


def test_that_comparing_two_campaigns_finds_a_changed_verdict_or_metric() -> None:
    a = [_row("paper", 0, 0.0100), _row("paper", 1, 0.0200)]
    same = [_row("paper", 0, 0.0102), _row("paper", 1, 0.0199)]  # within 10 % + 2 mm
    assert compare_runs(a, same) == []
    verdict = [_row("paper", 0, 0.0100, ok=False), _row("paper", 1, 0.0200)]
    assert any("passed" in p for p in compare_runs(a, verdict))
    metric = [_row("paper", 0, 0.0100), _row("paper", 1, 0.0400)]
    assert compare_runs(a, metric) == [
        f"{a[1]['run_id']}: tracking_err_rmse_m 0.02 vs 0.04 beyond the band"]
    assert compare_runs(a, a[:1]) == [f"{a[1]['run_id']}: only in the first"]
