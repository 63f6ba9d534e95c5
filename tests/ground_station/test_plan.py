"""Mission planning end to end (pure): TSP order, clear legs, continuous reference."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ground_station import reference as ref
from ground_station.forest_gen import generate_forest
from ground_station.geometry import InflatedTrunks, path_is_free
from ground_station.mission import load_mission
from ground_station.plan import Hold, Orbit, build_segments, plan_mission, plan_to_json
from protocol.forest import dump_forest
from tests.ground_station.conftest import ReferenceChecker

MISSION = """
name = "four-targets"
forest = "forest.toml"
[start]
position_m = [1.0, 1.0]
[[task]]
kind = "inspect"
dwell_s = 1.0
targets = [{ position_m = [8.0, 2.0, 1.0], yaw_deg = 0.0 },
           { position_m = [8.0, 8.0, 1.2], yaw_deg = 90.0 },
           { position_m = [2.0, 8.0, 0.8], yaw_deg = 180.0 },
           { trunk = 0, altitude_m = 1.0 }]
[[task]]
kind = "circle"
trunk = 1
altitude_m = 1.0
"""


@pytest.fixture(scope="module")
def mission_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("mission")
    clear = [(1.0, 1.0), (8.0, 2.0), (8.0, 8.0), (2.0, 8.0)]
    forest = generate_forest(3, 50, 10.0, (0.15, 0.25), 1.0, clear_xy_m=clear,
                             clear_radius_m=0.9)
    (folder / "forest.toml").write_text(dump_forest(forest))
    (folder / "m.toml").write_text(MISSION)
    return folder / "m.toml"


def test_that_a_mission_plans_into_clear_legs_and_a_continuous_reference(
        mission_file: Path, check_reference: ReferenceChecker) -> None:
    mission = load_mission(mission_file)
    sut = plan_mission(mission, leg_budget_s=0.5, seed=2)
    assert sut.targets_total == 4
    assert sut.tsp is not None and sorted(sut.tsp["order"]) == [0, 1, 2, 3]
    assert sut.tsp["exact"] is True
    trunks = InflatedTrunks.from_forest(mission.forest, mission.inflation_m * 0.999)
    for leg in sut.legs:
        assert path_is_free(leg.waypoints_m, trunks), leg.label
        steps = np.linalg.norm(np.diff(leg.waypoints_m, axis=0), axis=1)
        assert np.all(steps < 2.5), leg.label
    # Consecutive legs are joined end to start, and the last one returns above the start.
    for a, b in zip(sut.legs, sut.legs[1:], strict=False):
        if not isinstance(a.after, Orbit):
            assert np.allclose(a.waypoints_m[-1], b.waypoints_m[0])
    assert np.allclose(sut.legs[-1].waypoints_m[-1], [1.0, 1.0, sut.takeoff_alt_m])
    segments = build_segments(sut)
    assert ref.concatenate_check(segments, tol_m=1e-6) == []
    # Within every limit, and each leg's reference on the leg's polyline (the clearance the
    # planner proved holds for what is flown): the leg's samples lie on its segments.
    legs = iter(leg for leg in sut.legs if leg.length_m > 1e-6)
    for seg in segments:
        check_reference(seg, speed_m_s=sut.cruise_speed_m_s,
                        yaw_rate_rad_s=ref.DEFAULT_YAW_RATE_RAD_S)
        if seg.kind == "path":
            w = next(legs).waypoints_m
            for tau in np.linspace(0.0, seg.duration_s, 400):
                p = seg.at(float(tau))[0]
                off = [np.linalg.norm(np.cross(p - a, b - a)) / np.linalg.norm(b - a)
                       if np.dot(p - a, b - a) >= 0 and np.dot(p - b, a - b) >= 0 else np.inf
                       for a, b in itertools.pairwise(w) if np.any(a != b)]
                assert min(off) < 1e-9, seg.label
    kinds = [s.kind for s in segments]
    assert sum(s.release == "hold" and not s.label.endswith(": arrival") for s in segments) == 4
    assert sum(s.label.endswith(": arrival") for s in segments) == 1  # before the orbit
    assert kinds.count("orbit") == 1 and kinds[0] == "hold"
    doc = plan_to_json(sut)
    assert set(doc) == {"mission", "inflation_m", "tsp", "legs", "planning_s"}
    assert doc["legs"][0]["waypoints_m"][0] == [1.0, 1.0, 1.0]
    assert all(set(leg) >= {"task", "waypoints_m", "yaw_deg", "length_m", "planning_s"}
               for leg in doc["legs"])


def test_that_a_missions_reference_limits_bound_every_segment_it_flies(
        mission_file: Path, check_reference: ReferenceChecker) -> None:
    nominal = plan_mission(load_mission(mission_file), leg_budget_s=0.5, seed=2)
    assert nominal.limits == ref.DEFAULT_LIMITS
    soft = dataclasses.replace(nominal, limits=ref.Limits(accel_m_s2=0.25, jerk_m_s3=1.0))
    assert (soft.limits.accel_m_s2, soft.limits.jerk_m_s3) == (0.25, 1.0)
    segments = build_segments(soft)
    assert ref.concatenate_check(segments, tol_m=1e-6) == []
    peak_accel = 0.0
    for seg in segments:  # every limit holds for the mission's (gentler) limits
        maxima = check_reference(seg, speed_m_s=soft.cruise_speed_m_s,
                                 yaw_rate_rad_s=ref.DEFAULT_YAW_RATE_RAD_S, limits=soft.limits)
        peak_accel = max(peak_accel, maxima["accel"])
    assert peak_accel > 0.2  # the legs do reach the gentler limit
    # The same legs take longer to fly when they must start and stop more gently.
    paths = [s.duration_s for s in build_segments(nominal) if s.kind == "path"]
    gentle = [s.duration_s for s in segments if s.kind == "path"]
    assert len(paths) == len(gentle) and all(g > p for g, p in zip(gentle, paths, strict=True))


def test_that_the_trunk_target_faces_its_trunk(mission_file: Path) -> None:
    mission = load_mission(mission_file)
    sut = plan_mission(mission, leg_budget_s=0.5, seed=2)
    trunk = mission.forest.trunks[0]
    holds = [leg.after for leg in sut.legs if isinstance(leg.after, Hold)]
    near = [h for h in holds if math.dist(h.pos_world_m[:2], (trunk.x_m, trunk.y_m)) < 1.01]
    assert len(near) == 1
    pos, yaw = near[0].pos_world_m, near[0].yaw_enu_rad
    bearing_to_trunk = math.atan2(trunk.y_m - pos[1], trunk.x_m - pos[0])
    assert abs(math.remainder(yaw - bearing_to_trunk, 2 * math.pi)) < 1e-9


_FOREST_MISSION = Path(__file__).resolve().parents[2] / "canopy" / "scenarios" / "forest.toml"
#: Per-leg lengths (m) of the forest mission as planned before refinement stopped at
#: convergence: every leg refined for the whole 1 s budget (AORRTC, seed 1, the same
#: per-leg result in repeated runs).
_FOREST_FULL_BUDGET_LENGTHS_M = (9.2229, 6.1499, 6.1832, 6.0902, 6.1303, 6.1162, 6.2334,
                                 5.6712, 4.6243)

_PLAN_FOREST_SCRIPT = """
import json, os, sys
from pathlib import Path
from ground_station.mission import load_mission
from ground_station.plan import plan_mission
plan = plan_mission(load_mission(Path(sys.argv[1])), seed=1)
sys.stdout.write(json.dumps([leg.waypoints_m.tolist() for leg in plan.legs]))
sys.stdout.flush()
os._exit(0)
"""


def test_that_forest_mission_legs_converge_reproducibly_near_full_refinement() -> None:
    # Each run in its own process: OMPL's seed takes effect only before its first planner.
    command = [sys.executable, "-c", _PLAN_FOREST_SCRIPT, str(_FOREST_MISSION)]
    runs = [subprocess.run(command, capture_output=True, text=True, timeout=300,
                           check=True).stdout for _ in range(2)]  # fmt: skip

    assert runs[0] == runs[1]
    lengths = [float(np.linalg.norm(np.diff(np.array(w), axis=0), axis=1).sum())
               for w in json.loads(runs[0])]
    assert len(lengths) == len(_FOREST_FULL_BUDGET_LENGTHS_M)
    assert sum(lengths) <= 1.01 * sum(_FOREST_FULL_BUDGET_LENGTHS_M)
    for got, full in zip(lengths, _FOREST_FULL_BUDGET_LENGTHS_M, strict=True):
        assert got <= 1.02 * full
