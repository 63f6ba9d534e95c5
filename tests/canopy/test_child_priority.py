"""The CPU priority the supervisor asks of each child (the lockstep pair and the recorder yield
to the ground station)."""

from __future__ import annotations

from pathlib import Path

from canopy.supervisor import StackConfig, child_nice


def test_that_the_lockstep_pair_and_the_recorders_yield_and_the_ground_station_does_not(
        tmp_path: Path) -> None:
    config = StackConfig(vehicles=2, record_dir=tmp_path)
    nice = {name: child_nice(name) for name in config.processes}
    assert set(nice) == {"sim_bridge", "onboard@cf1", "onboard@cf2", "ground_station",
                         "canopy.recorder@cf1", "canopy.recorder@cf2"}
    assert nice["ground_station"] == 0
    assert nice["sim_bridge"] == nice["onboard@cf1"] == nice["onboard@cf2"] == 5
    assert nice["canopy.recorder@cf1"] == nice["canopy.recorder@cf2"] == 5
    one = StackConfig(record_dir=tmp_path, foxglove_port=8765)
    assert {name: child_nice(name) for name in one.processes} == {
        "sim_bridge": 5, "onboard": 5, "ground_station": 0, "canopy.recorder": 5,
        "canopy.foxglove_bridge": 0}
