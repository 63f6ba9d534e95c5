"""``canopy plan`` of a fleet mission: fleet.json, one plan.json per vehicle, the top view."""

from __future__ import annotations

import json
from pathlib import Path

from canopy.mission_cli import plan_to_dir
from canopy.scenarios import scenario_path


def test_that_canopy_plan_writes_every_vehicles_plan(tmp_path: Path) -> None:
    assert plan_to_dir(scenario_path("fleet-gap"), tmp_path, 0.5, 1) == 0
    fleet = json.loads((tmp_path / "fleet.json").read_text())
    assert fleet["min_separation_m"] >= 0.5 and fleet["makespan_s"] > 0
    assert fleet["baseline_makespan_s"] > 0 and [v["vid"] for v in fleet["vehicles"]] == \
        ["cf1", "cf2"]
    for v in fleet["vehicles"]:
        plan = json.loads((tmp_path / v["vid"] / "plan.json").read_text())
        assert plan == v["plan"] and plan["legs"][-1]["label"] == "return to start"
    assert (tmp_path / "plan_top_view.png").stat().st_size > 10_000
