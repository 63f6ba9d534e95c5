"""The shipped scenarios: every mission loads, and the forests are what their seeds generate.

The fleet scenarios load as fleets here; they are planned in tests/ground_station/test_fleet.py.
"""

from __future__ import annotations

import itertools

import pytest

from canopy.scenarios import (
    FLEET_SCENARIOS,
    GAP_CENTRE_Y_M,
    GAP_WALL_X_M,
    SCENARIO_DIR,
    SCENARIOS,
    build_forests,
    scenario_path,
)
from ground_station.mission import load_mission
from protocol.forest import dump_forest, load_forest, loads_forest


@pytest.mark.parametrize("name", SCENARIOS + FLEET_SCENARIOS)
def test_that_each_shipped_scenario_loads_under_its_own_name(name: str) -> None:
    mission = load_mission(scenario_path(name))
    assert mission.name == name
    assert mission.is_fleet == (name in FLEET_SCENARIOS)


def test_that_the_fleet_scenarios_are_what_issue_15_asks_for() -> None:
    forest = load_mission(scenario_path("fleet-forest"))
    assert forest.vehicles == 4 and len(forest.tasks[0].targets) == 16  # type: ignore[union-attr]
    assert forest.forest_path.name == "paper_forest.toml"
    xs = sorted(s.xy_m[0] for s in forest.start_poses)
    assert all(s.xy_m[1] == 1.0 for s in forest.start_poses)  # side by side, one corner
    assert max(xs) < 3.0 and min(b - a for a, b in itertools.pairwise(xs)) >= 0.5
    gap = load_mission(scenario_path("fleet-gap"))
    assert gap.vehicles == 2
    west, east = (s.xy_m[0] for s in gap.start_poses)
    targets = gap.tasks[0].targets  # type: ignore[union-attr]
    # Each vehicle's target lies on the other side of the wall.
    assert west < GAP_WALL_X_M < east
    assert [t.vehicle for t in targets] == [1, 2]
    assert targets[0].pos_world_m[0] > GAP_WALL_X_M > targets[1].pos_world_m[0]
    trunks = gap.forest.trunks
    assert all(t.x_m == GAP_WALL_X_M and t.height_m >= gap.forest.bounds_m.z_m[1]
               for t in trunks)
    free = sorted(t.y_m for t in trunks)
    widest = max(b - a - 2 * 0.2 for a, b in itertools.pairwise(free))
    assert widest == pytest.approx(0.8)  # the one gap: 0.8 m between trunk surfaces
    assert any(a < GAP_CENTRE_Y_M < b and b - a > 1.0 for a, b in itertools.pairwise(free))


def test_that_the_shipped_forests_are_regenerated_by_their_seeds() -> None:
    for filename, forest in build_forests().items():
        shipped = load_forest(SCENARIO_DIR / filename)
        assert shipped == loads_forest(dump_forest(forest)), filename


def test_that_the_paper_forest_matches_the_paper() -> None:
    forest = load_forest(SCENARIO_DIR / "paper_forest.toml")
    assert len(forest.trunks) == 200
    assert forest.bounds_m.x_m == (0.0, 20.0) and forest.bounds_m.y_m == (0.0, 20.0)
    assert all(0.15 <= t.radius_m <= 0.25 and t.height_m == 2.0 for t in forest.trunks)


def test_that_unknown_scenarios_are_refused() -> None:
    with pytest.raises(KeyError, match="unknown scenario"):
        scenario_path("moon")
