"""canopy.metrics on synthetic flight logs with known answers."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pytest

from canopy.metrics import METRIC_KEYS, flight_metrics, mission_flight_metrics
from protocol.forest import Bounds, Forest, Trunk

DT = 0.01
FOREST = Forest(bounds_m=Bounds(x_m=(-10.0, 10.0), y_m=(-10.0, 10.0), z_m=(0.0, 3.0)),
                trunks=(Trunk(x_m=0.0, y_m=5.0, radius_m=0.2, height_m=2.0),))


def _quat_of_yaw(yaw_rad: np.ndarray) -> np.ndarray:
    return np.column_stack([np.zeros_like(yaw_rad), np.zeros_like(yaw_rad),
                            np.sin(yaw_rad / 2), np.cos(yaw_rad / 2)])


def _truth(t: np.ndarray, pos: np.ndarray, yaw_rad: np.ndarray) -> pa.Table:
    q = _quat_of_yaw(yaw_rad)
    return pa.table({"t_sim_s": t, "x_m": pos[:, 0], "y_m": pos[:, 1], "z_m": pos[:, 2],
                     "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3]})


def _reference(t: np.ndarray, pos: np.ndarray, yaw_rad: np.ndarray, kind: list[str],  # noqa: PLR0917
               segment: list[int], target: list[int]) -> pa.Table:
    return pa.table({"seq": np.arange(len(t)), "t_sim_s": t, "x_m": pos[:, 0],
                     "y_m": pos[:, 1], "z_m": pos[:, 2], "yaw_rad": yaw_rad,
                     "segment_index": segment, "segment_kind": kind, "target_index": target})


def _motors(t: np.ndarray, fallback: np.ndarray) -> pa.Table:
    return pa.table({"t_sim_s": t, "fallback": fallback})


def _log(truth: pa.Table, reference: pa.Table, motors: pa.Table | None = None
         ) -> dict[str, pa.Table]:
    t = np.asarray(truth["t_sim_s"])
    return {"truth": truth, "reference": reference,
            "motors": motors if motors is not None else _motors(t, np.zeros(len(t), bool))}


def _metrics(log: dict[str, pa.Table], plan: dict | None = None, **kw: object) -> dict:
    return flight_metrics(log, plan or {"legs": []}, FOREST, body_radius_m=0.06,
                          orbit_centres=kw.pop("orbit_centres", []), **kw)  # type: ignore[arg-type]


def test_that_a_vehicle_offset_by_a_known_distance_from_a_moving_leg_measures_it() -> None:
    # Reference along x at 0.5 m/s, sampled at 20 Hz; the truth 4 cm to the side at 100 Hz.
    t = np.round(np.arange(0.0, 10.0 + DT / 2, DT), 6)
    path = np.column_stack([0.5 * t - 2.0, np.zeros_like(t), np.ones_like(t)])
    truth = _truth(t, path + np.array([0.0, 0.04, 0.0]), np.zeros_like(t))
    t_ref = t[::5]
    ref = _reference(t_ref, path[::5], np.zeros_like(t_ref), ["path"] * len(t_ref),
                     [1] * len(t_ref), [-1] * len(t_ref))
    plan = {"legs": [{"waypoints_m": [[-2.0, 0.0, 1.0], [3.0, 0.0, 1.0]]}]}
    sut = _metrics(_log(truth, ref), plan)
    assert set(sut) == set(METRIC_KEYS)
    for key in ("tracking_err_rmse_m", "tracking_err_p95_m", "tracking_err_max_m",
                "cross_track_rmse_m", "cross_track_max_m"):
        assert sut[key] == pytest.approx(0.04, abs=1e-9), key
    assert sut["yaw_tracking_err_rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    # 5 m from the trunk axis at the closest (x = 0): 5 − 0.2 − 0.04 − 0.06
    assert sut["min_clearance_m"] == pytest.approx(5.0 - 0.2 - 0.04 - 0.06, abs=1e-6)


def test_that_the_reference_is_interpolated_between_samples_not_held() -> None:
    t = np.round(np.arange(0.0, 4.0 + DT / 2, DT), 6)
    path = np.column_stack([t, np.zeros_like(t), np.ones_like(t)])  # 1 m/s
    ref = _reference(t[::10], path[::10], np.zeros(len(t[::10])), ["path"] * len(t[::10]),
                     [0] * len(t[::10]), [-1] * len(t[::10]))
    sut = _metrics(_log(_truth(t, path, np.zeros_like(t)), ref))
    # a held reference would show up to 9 cm here
    assert sut["tracking_err_max_m"] == pytest.approx(0.0, abs=1e-9)


def test_that_cross_track_counts_only_navigation_legs_and_yaw_error_is_wrapped() -> None:
    t = np.round(np.arange(0.0, 2.0 + DT / 2, DT), 6)
    pos = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.ones_like(t)])
    kind = ["turn" if ti < 1.0 else "hold" for ti in t]
    ref = _reference(t, pos, np.full(len(t), math.radians(179.0)), kind, [0] * len(t),
                     [-1] * len(t))
    truth = _truth(t, pos + np.array([0.3, 0.0, 0.0]), np.full(len(t), math.radians(-179.0)))
    plan = {"legs": [{"waypoints_m": [[0.0, 0.0, 1.0], [0.0, 5.0, 1.0]]}]}
    sut = _metrics(_log(truth, ref), plan)
    assert sut["cross_track_rmse_m"] is None  # never on a leg
    assert sut["tracking_err_rmse_m"] == pytest.approx(0.3)
    assert sut["yaw_tracking_err_rmse_deg"] == pytest.approx(2.0, abs=1e-6)


def test_that_a_known_hold_gives_its_p95_and_settle_time() -> None:
    # Approach (segment 2, a path) then the view pose of target 0 held (segment 3) for 5 s.
    t = np.round(np.arange(0.0, 7.0 + DT / 2, DT), 6)
    pose = np.array([1.0, 2.0, 1.0])
    # The vehicle 0.3 m off, closing linearly to 0.02 m at t = 3 s, then steady at 0.02 m.
    gap = np.where(t < 3.0, 0.3 - (0.28 / 3.0) * t, 0.02)
    truth = _truth(t, pose + np.column_stack([gap, 0 * t, 0 * t]), np.full(len(t), 0.5))
    in_hold = t >= 2.0
    ref = _reference(t, np.tile(pose, (len(t), 1)), np.full(len(t), 0.5),
                     ["hold" if h else "path" for h in in_hold],
                     [3 if h else 2 for h in in_hold], [0 if h else -1 for h in in_hold])
    sut = _metrics(_log(truth, ref), targets_total=1)
    dwell_gap = gap[in_hold]
    assert sut["view_pose_err_m"] == [pytest.approx(np.percentile(dwell_gap, 95))]
    assert sut["view_pose_err_deg"] == [pytest.approx(0.0, abs=1e-9)]
    arrival = t[np.argmax(gap < 0.10)]         # first within 0.10 m
    settled = t[np.argmax(gap < 0.05)]         # within 5 cm from then on
    assert sut["view_pose_settle_s"] == [pytest.approx(settled - arrival, abs=DT)]


def test_that_a_target_that_never_settles_reports_none() -> None:
    t = np.round(np.arange(0.0, 3.0 + DT / 2, DT), 6)
    pose = np.array([0.0, 0.0, 1.0])
    truth = _truth(t, np.tile(pose + np.array([0.07, 0.0, 0.0]), (len(t), 1)), np.zeros_like(t))
    ref = _reference(t, np.tile(pose, (len(t), 1)), np.zeros_like(t), ["hold"] * len(t),
                     [1] * len(t), [0] * len(t))
    sut = _metrics(_log(truth, ref), targets_total=2)
    assert sut["view_pose_err_m"] == [pytest.approx(0.07), None]
    assert sut["view_pose_settle_s"] == [None, None]


def test_that_a_known_orbit_gives_its_radial_and_pointing_errors() -> None:
    t = np.round(np.arange(0.0, 8.0 + DT / 2, DT), 6)
    centre, radius = np.array([2.0, -1.0]), 0.5
    theta = 0.5 * t
    ring = centre + radius * np.column_stack([np.cos(theta), np.sin(theta)])
    ref_pos = np.column_stack([ring, np.ones_like(t)])
    facing = theta + math.pi  # +x at the axis
    ref = _reference(t, ref_pos, facing, ["orbit"] * len(t), [4] * len(t), [-1] * len(t))
    flown = centre + (radius + 0.03) * np.column_stack([np.cos(theta), np.sin(theta)])
    truth = _truth(t, np.column_stack([flown, np.ones_like(t)]), facing + math.radians(2.0))
    sut = _metrics(_log(truth, ref), orbit_centres=[(centre[0], centre[1], radius)])
    assert sut["radial_err_rmse_m"] == pytest.approx(0.03, abs=1e-9)
    assert sut["pointing_err_rmse_deg"] == pytest.approx(2.0, abs=1e-6)


def test_that_a_scan_gives_its_altitude_error_and_coverage() -> None:
    t = np.round(np.arange(0.0, 12.0 + DT / 2, DT), 6)
    yaw = np.clip(t, 0.0, 8.0) * (2 * math.pi / 8.0)  # one turn in 8 s
    pos = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.ones_like(t)])
    ref = _reference(t, pos, yaw, ["scan" if ti <= 8.0 else "hold" for ti in t],
                     [1 if ti <= 8.0 else 2 for ti in t], [-1] * len(t))
    dz = 0.02 * np.sin(t)
    truth = _truth(t, pos + np.column_stack([0 * t, 0 * t, dz]), yaw)
    sut = _metrics(_log(truth, ref))
    assert sut["altitude_err_max_m"] == pytest.approx(np.abs(dz[t <= 8.0]).max())
    assert sut["yaw_coverage_deg"] == 360.0


def test_that_the_fallback_is_reported_with_the_time_on_the_primary() -> None:
    t = np.round(np.arange(0.0, 10.0 + DT / 2, DT), 6)
    z = np.where(t < 1.0, 0.0, 1.0)  # on the ground for the first second
    pos = np.column_stack([np.zeros_like(t), np.zeros_like(t), z])
    fallback = (t >= 6.0) & (t < 7.5)
    ref = _reference(t, pos, np.zeros_like(t), ["hold"] * len(t), [0] * len(t), [-1] * len(t))
    sut = _metrics(_log(_truth(t, pos, np.zeros_like(t)), ref, _motors(t, fallback)))
    assert sut["fallback_engaged"] is True
    airborne = int(np.count_nonzero(z > 0.15))
    assert sut["time_on_primary_s"] == pytest.approx((airborne - 150) * DT)
    clean = _metrics(_log(_truth(t, pos, np.zeros_like(t)), ref))
    assert clean["fallback_engaged"] is False


def test_that_an_empty_log_gives_every_key_as_none() -> None:
    sut = flight_metrics({"truth": pa.table({})}, {"legs": []}, FOREST, body_radius_m=0.06,
                         orbit_centres=[])
    assert sut == dict.fromkeys(METRIC_KEYS)


def _flown(t: np.ndarray, ref: np.ndarray, ref_yaw_rad: np.ndarray) -> pa.Table:
    """The ``motors`` table of a mission flight: the reference the vehicle flew each tick."""
    steps = np.round(t / DT).astype(int)
    return pa.table({"step_id": steps, "t_sim_s": t, "ref_x_m": ref[:, 0], "ref_y_m": ref[:, 1],
                     "ref_z_m": ref[:, 2], "ref_yaw_rad": ref_yaw_rad,
                     "has_reference": np.ones(len(t), bool), "fallback": np.zeros(len(t), bool)})


def test_that_a_mission_flight_is_measured_against_its_uploaded_items() -> None:
    # Items: take-off (0, 0, 1), then a view pose (4, 0, 1) facing north held 2 s. The vehicle's
    # reference climbs 1 s, moves along x 8 s, holds 2 s; the truth flies 3 cm to the side
    # and holds 2 cm off the pose with a 1° yaw error.
    t = np.round(np.arange(0.0, 11.0 + DT / 2, DT), 6)
    climb, leg = t < 1.0, (t >= 1.0) & (t < 9.0)
    x = np.where(climb, 0.0, np.where(leg, 0.5 * (t - 1.0), 4.0))
    ref = np.column_stack([x, np.zeros_like(t), np.where(climb, t, 1.0)])
    ref_yaw = np.where(t >= 9.0, math.pi / 2, 0.0)
    side = np.where(t >= 9.05, 0.02, 0.03)
    truth = _truth(t, ref + np.column_stack([np.zeros_like(t), side, np.zeros_like(t)]),
                   ref_yaw + np.where(t >= 9.0, math.radians(1.0), 0.0))
    truth = truth.append_column("step_id", pa.array(np.round(t / DT).astype(int)))
    plan = {"legs": [], "mission_items": [
        {"seq": 0, "pos_world_m": [0.0, 0.0, 1.0], "yaw_deg": 0.0, "target": -1},
        {"seq": 1, "pos_world_m": None, "yaw_deg": None, "target": -1},  # DO_CHANGE_SPEED
        {"seq": 2, "pos_world_m": [4.0, 0.0, 1.0], "yaw_deg": 90.0, "target": 0}]}
    log = {"truth": truth, "reference": pa.table({}), "motors": _flown(t, ref, ref_yaw)}
    sut = mission_flight_metrics(log, plan, FOREST, body_radius_m=0.06, targets_total=1)
    assert set(sut) == {*METRIC_KEYS, "metrics_null_reason"}
    for key in ("tracking_err_rmse_m", "tracking_err_p95_m", "tracking_err_max_m",
                "yaw_tracking_err_rmse_deg", "radial_err_rmse_m", "yaw_coverage_deg"):
        assert sut[key] is None, key
    assert "MAVLink mission" in sut["metrics_null_reason"]
    assert "tracking_err_" in sut["metrics_null_reason"]
    # only while the reference moves horizontally: not the climb, not the hold
    assert sut["cross_track_rmse_m"] == pytest.approx(0.03, abs=1e-9)
    assert sut["cross_track_max_m"] == pytest.approx(0.03, abs=1e-9)
    assert sut["view_pose_err_m"] == [pytest.approx(0.02, abs=1e-9)]
    assert sut["view_pose_err_deg"] == [pytest.approx(1.0, abs=1e-6)]
    # first within 0.10 m at x = 4 − √(0.1² − 0.03²) (t = 8.81 s); within 5 cm and 3° once the
    # yaw has turned (t = 9.00 s)
    assert sut["view_pose_settle_s"] == [pytest.approx(0.19, abs=1e-6)]
    assert sut["min_clearance_m"] is not None and sut["fallback_engaged"] is False


def test_that_a_mission_flight_without_its_items_says_so() -> None:
    t = np.round(np.arange(0.0, 1.0 + DT / 2, DT), 6)
    pos = np.column_stack([t, np.zeros_like(t), np.ones_like(t)])
    log = {"truth": _truth(t, pos, np.zeros_like(t)), "motors": _flown(t, pos, np.zeros_like(t))}
    sut = mission_flight_metrics(log, {"legs": []}, FOREST, body_radius_m=0.06, targets_total=1)
    assert sut["cross_track_rmse_m"] is None and sut["view_pose_err_m"] is None
    assert "no uploaded items" in sut["metrics_null_reason"]
