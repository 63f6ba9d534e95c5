"""Fixtures shared by the system tests: a forest inspection mission and its stack."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from canopy.supervisor import StackConfig
from ground_station.forest_gen import generate_forest
from protocol.forest import dump_forest

TARGETS = [(8.0, 2.0, 1.0, 0.0), (8.0, 8.0, 1.2, 90.0), (2.0, 8.0, 0.8, 180.0)]


def write_forest_mission(folder: Path) -> Path:
    """A 50-trunk 10 m forest and a four-target inspection mission in ``folder``."""
    clear = [(1.0, 1.0)] + [(x, y) for x, y, _z, _yaw in TARGETS]
    forest = generate_forest(3, 50, 10.0, (0.15, 0.25), 1.0, clear_xy_m=clear,
                             clear_radius_m=0.9)
    (folder / "forest.toml").write_text(dump_forest(forest))
    targets = ",\n  ".join(f"{{ position_m = [{x}, {y}, {z}], yaw_deg = {yaw} }}"
                           for x, y, z, yaw in TARGETS)
    (folder / "mission.toml").write_text(f"""
name = "four-targets"
forest = "forest.toml"
[start]
position_m = [1.0, 1.0]
[[task]]
kind = "inspect"
dwell_s = 1.0
targets = [
  {targets},
  {{ trunk = 0, altitude_m = 1.0 }},
]
""")
    return folder / "mission.toml"


def mission_stack_config(tmp_path: Path, endpoint: str, namespace: str,
                         **changes: Any) -> StackConfig:
    """A PID stack with the recorder for the mission of :func:`write_forest_mission`."""
    config = StackConfig(endpoint=endpoint, namespace=namespace, speed=None,
                         forest=str(tmp_path / "forest.toml"), controller="pid",
                         spawn=(1.0, 1.0, 0.0), log_dir=tmp_path / "logs", log_level="info",
                         record_dir=tmp_path / "flight",
                         extra_args={"ground_station": ("--leg-budget", "0.3", "--no-gateway")})
    return dataclasses.replace(config, **changes)




@pytest.fixture
def forest_mission(tmp_path: Path) -> Path:
    """The mission file of :func:`write_forest_mission`, written into ``tmp_path``."""
    return write_forest_mission(tmp_path)


@pytest.fixture
def mission_stack(tmp_path: Path, zenoh_endpoint: str,
                  namespace: str) -> Callable[..., StackConfig]:
    """``mission_stack(**changes)``: the stack of :func:`mission_stack_config`, fields changed."""
    return lambda **changes: mission_stack_config(tmp_path, zenoh_endpoint, namespace, **changes)
