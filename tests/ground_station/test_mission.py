"""Mission files: valid ones load, every kind of bad one is refused with a clear message."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ground_station.mission import (
    DEFAULT_INFLATION_M,
    CircleTask,
    HelixTask,
    InspectTask,
    MissionFileError,
    PoseTarget,
    TrunkTarget,
    load_mission,
    loads_mission,
    orbit_centre,
    resolve_target,
)
from protocol.forest import Bounds, Forest, Trunk, dump_forest

FOREST = Forest(bounds_m=Bounds(x_m=(0.0, 10.0), y_m=(0.0, 10.0), z_m=(0.0, 3.0)),
                trunks=(Trunk(x_m=5.0, y_m=5.0, radius_m=0.2, height_m=2.0, name="oak"),
                        Trunk(x_m=2.0, y_m=8.0, radius_m=0.15, height_m=2.0)))

GOOD = """
name = "demo"
forest = "forest.toml"
[start]
position_m = [1.0, 1.0]
yaw_deg = 90.0
[[task]]
kind = "inspect"
dwell_s = 2.0
targets = [{ position_m = [8.0, 2.0, 1.0], yaw_deg = 45.0 },
           { trunk = "oak", distance_m = 1.0, altitude_m = 1.2 },
           { trunk = 1, altitude_m = 0.8, bearing_deg = 180.0 }]
[[task]]
kind = "scan"
position_m = [3.0, 3.0, 1.0]
[[task]]
kind = "circle"
trunk = "oak"
altitude_m = 1.0
[[task]]
kind = "helix"
center_m = [5.0, 5.0]
z_start_m = 0.5
z_end_m = 1.7
[[task]]
kind = "goto"
position_m = [1.0, 1.0, 1.0]
"""


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "forest.toml").write_text(dump_forest(FOREST))
    return tmp_path


def test_that_a_valid_mission_loads_with_defaults(folder: Path) -> None:
    (folder / "m.toml").write_text(GOOD)
    sut = load_mission(folder / "m.toml")
    assert sut.name == "demo" and sut.forest == FOREST and sut.land
    assert sut.inflation_m == pytest.approx(DEFAULT_INFLATION_M)
    assert sut.start_yaw_enu_rad == pytest.approx(math.pi / 2)
    inspect = sut.tasks[0]
    assert isinstance(inspect, InspectTask) and inspect.dwell_s == 2.0
    assert isinstance(inspect.targets[0], PoseTarget)
    assert inspect.targets[0].yaw_enu_rad == pytest.approx(math.pi / 4)
    assert isinstance(inspect.targets[1], TrunkTarget) and inspect.targets[1].trunk == "oak"
    circle, helix = sut.tasks[2], sut.tasks[3]
    assert isinstance(circle, CircleTask) and circle.radius_m == 0.5 and circle.laps == 1.0
    assert isinstance(helix, HelixTask) and helix.center_xy_m == (5.0, 5.0)
    assert helix.turns == pytest.approx(4.0)  # 1.2 m at the default 0.3 m a turn
    assert orbit_centre(sut.forest, circle) == (5.0, 5.0) == orbit_centre(sut.forest, helix)


@pytest.mark.parametrize(
    ("change", "field", "fragment"),
    [
        (('kind = "scan"', 'kind = "hover"'), "task[1]", "task kind must be one of"),
        (("yaw_deg = 90.0", "yaw_deg = 900.0"), "start.yaw_deg", "<= 360"),
        (('name = "demo"', 'name = "demo"\nspeed = 3'), "speed", "unknown key"),
        (('trunk = "oak"\naltitude_m', 'trunk = "elm"\naltitude_m'), "task[2].trunk",
         "no trunk named 'elm'"),
        (("position_m = [3.0, 3.0, 1.0]", "position_m = [3.0, 30.0, 1.0]"),
         "task[1].position_m[1]", "forest bounds"),
        (("position_m = [3.0, 3.0, 1.0]", "position_m = [3.0, 3.0]"),
         "task[1].position_m", "wrong number of elements"),
        (('center_m = [5.0, 5.0]', 'center_m = [5.0, 5.0]\ntrunk = "oak"'), "task[3]",
         "exactly one of"),
        (("z_end_m = 1.7", ""), "task[3].z_end_m", "required field is missing"),
        (("z_end_m = 1.7", "z_end_m = 0.5"), "task[3]", "must climb or descend"),
        (('name = "demo"', 'name = "demo"\nrelease = "soon"'), "release", "'hold' or 'paper'"),
        (('forest = "forest.toml"', 'forest = "nope.toml"'), "forest", "cannot read"),
        (("dwell_s = 2.0", "dwell_s = nan"), "task[0].dwell_s", "finite"),
        (("[start]", "[start\n"), "<toml>", "not valid TOML"),
        (('name = "demo"', 'name = "demo"\naccel_limit_m_s2 = 0.0'), "accel_limit_m_s2", "> 0"),
        (('name = "demo"', 'name = "demo"\naccel_limit_m_s2 = 4.0'), "accel_limit_m_s2",
         "<= 3.0"),
        (('name = "demo"', 'name = "demo"\njerk_limit_m_s3 = 40.0'), "jerk_limit_m_s3",
         "<= 30.0"),
    ],
)
def test_that_bad_missions_are_refused_naming_file_field_and_rule(
        folder: Path, change: tuple[str, str], field: str, fragment: str) -> None:
    text = GOOD.replace(*change)
    assert text != GOOD
    with pytest.raises(MissionFileError) as info:
        loads_mission(text, source="bad.toml", base_dir=folder)
    message = str(info.value)
    assert "bad.toml" in message
    assert any(p.startswith(field) and fragment in p for p in info.value.problems), message


def test_that_a_trunk_target_faces_the_trunk_from_the_previous_side() -> None:
    target = TrunkTarget("oak", 1.0, 1.2, None)
    sut = resolve_target(FOREST, target, previous_xy_m=(5.0, 0.0))  # south of the trunk
    assert sut.pos_world_m == pytest.approx((5.0, 4.0, 1.2))
    assert sut.yaw_enu_rad == pytest.approx(math.pi / 2)  # +x points north, at the trunk
    east = resolve_target(FOREST, TrunkTarget(1, 0.5, 1.0, 0.0), previous_xy_m=(0.0, 0.0))
    assert east.pos_world_m == pytest.approx((2.5, 8.0, 1.0))
    assert abs(abs(east.yaw_enu_rad) - math.pi) < 1e-9


def test_that_the_release_rule_is_chosen_per_mission(folder: Path) -> None:
    from ground_station.plan import build_segments, plan_mission

    assert loads_mission(GOOD, source="m.toml", base_dir=folder).release == "hold"
    paper = loads_mission(GOOD.replace('name = "demo"', 'name = "demo"\nrelease = "paper"'),
                          source="m.toml", base_dir=folder)
    assert paper.release == "paper"
    segments = build_segments(plan_mission(paper, leg_budget_s=0.05))
    inspections = [s for s in segments if s.kind == "hold" and s.release is not None
                   and not s.label.endswith(": arrival")]
    assert inspections and {s.release for s in inspections} == {"paper"}


def test_that_a_cruise_speed_override_replaces_the_files_value_within_its_bounds(
        folder: Path) -> None:
    (folder / "m.toml").write_text(GOOD)
    assert load_mission(folder / "m.toml").cruise_speed_m_s == pytest.approx(0.5)
    assert load_mission(folder / "m.toml", cruise_speed_m_s=1.0).cruise_speed_m_s == 1.0
    with pytest.raises(MissionFileError) as info:
        load_mission(folder / "m.toml", cruise_speed_m_s=5.0)
    assert any(p.startswith("cruise_speed_m_s") and "<= 2.0" in p
               for p in info.value.problems), str(info.value)


def test_that_the_reference_limits_default_to_the_generators_and_are_set_per_mission(
        folder: Path) -> None:
    from ground_station import reference as ref

    sut = loads_mission(GOOD, source="m.toml", base_dir=folder)
    assert (sut.accel_limit_m_s2, sut.jerk_limit_m_s3) == (
        ref.DEFAULT_ACCEL_LIMIT_M_S2, ref.DEFAULT_JERK_LIMIT_M_S3)
    soft = loads_mission(GOOD.replace('name = "demo"', 'name = "demo"\naccel_limit_m_s2 = 0.25'
                                      '\njerk_limit_m_s3 = 1.0'),
                         source="m.toml", base_dir=folder)
    assert (soft.accel_limit_m_s2, soft.jerk_limit_m_s3) == (0.25, 1.0)
