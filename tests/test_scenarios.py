"""The shipped scenarios: every mission loads, and the forests are what their seeds generate."""

from __future__ import annotations

import pytest

from canopy.scenarios import SCENARIO_DIR, SCENARIOS, build_forests, scenario_path
from ground_station.mission import load_mission
from protocol.forest import dump_forest, load_forest, loads_forest


@pytest.mark.parametrize("name", SCENARIOS)
def test_that_each_shipped_scenario_loads_under_its_own_name(name: str) -> None:
    mission = load_mission(scenario_path(name))
    assert mission.name == name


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
