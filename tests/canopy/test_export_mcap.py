"""``canopy export mcap``: a synthetic flight log, written the recorder's way, read back."""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import astuple
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from canopy.cli import main
from canopy.export_mcap import Topics, export_mcap, vehicle_frame
from canopy.foxglove import layout_path
from canopy.recorder import event_row, motors_row, reference_row, state_row, write_chunk
from protocol.airframe import CONTROL_DT_S
from protocol.forest import Bounds, Forest, Trunk, dump_forest
from protocol.frames import quat_xyzw_from_yaw_rad_scalar
from protocol.messages import SEGMENT_KINDS, MotorCommand, PlannedReference, VehicleState

ROOT = Path(__file__).resolve().parents[2]

TICKS = 300
"""Synthetic flight: 3 s of sim time at the 100 Hz control rate, in two recorder chunks."""
YAW_RAD = 0.5
REF_OFFSET_X_M = 0.1
REF_YAW_OFFSET_DEG = 2.0
TRUNKS = (Trunk(2.0, 3.0, 0.2, 2.0, "oak"), Trunk(4.0, 1.0, 0.15, 1.5), Trunk(1.0, 4.0, 0.25, 2.0))

EXPECTED_SCHEMAS = {
    "/tf": "foxglove.FrameTransform",
    "/cf1/pose": "foxglove.PoseInFrame",
    "/cf1/odom": "foxglove.PoseInFrame",
    "/cf1/reference": "foxglove.PoseInFrame",
    "/cf1/motors": "canopy.MotorCommand",
    "/cf1/errors": "canopy.TrackingError",
    "/forest": "foxglove.SceneUpdate",
    "/events": "foxglove.Log",
}


def _truth(step: int) -> VehicleState:
    t = step * CONTROL_DT_S
    return VehicleState(step_id=step, t_sim_s=t, pos_world_m=(0.2 * t, 1.0, 1.0),
                        vel_world_m_s=(0.2, 0.0, 0.0),
                        quat_world_xyzw=quat_xyzw_from_yaw_rad_scalar(YAW_RAD),
                        omega_body_rad_s=(0.0, 0.0, 0.0), motor_rpm=(15000.0,) * 4)


def _odometry(step: int) -> VehicleState:
    s = _truth(step)
    x, y, z = s.pos_world_m
    return VehicleState(step_id=step, t_sim_s=s.t_sim_s, pos_world_m=(x + 0.01, y - 0.02, z),
                        vel_world_m_s=s.vel_world_m_s, quat_world_xyzw=s.quat_world_xyzw,
                        omega_body_rad_s=s.omega_body_rad_s, motor_rpm=s.motor_rpm)


def _reference(seq: int) -> PlannedReference:
    """20 Hz from t = 1 s to 2.5 s: the truth's line shifted by +0.1 m in x, yaw 2° less."""
    t = 1.0 + 0.05 * seq
    return PlannedReference(seq=seq, t_sim_s=t, pos_world_m=(0.2 * t + REF_OFFSET_X_M, 1.0, 1.0),
                            yaw_enu_rad=YAW_RAD - math.radians(REF_YAW_OFFSET_DEG),
                            segment_index=1, segment_kind=SEGMENT_KINDS.index("hold"),
                            target_index=0, vel_world_m_s=(0.2, 0.0, 0.0))


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A flight log folder as ``canopy fly`` leaves it: chunks, forest.toml, plan.json."""
    folder = tmp_path_factory.mktemp("run") / "flight"
    folder.mkdir()
    half = TICKS // 2
    for chunk, steps in ((1, range(half)), (2, range(half, TICKS))):
        rows: dict[str, list[dict[str, Any]]] = {
            "truth": [state_row(_truth(k)) for k in steps],
            "states": [state_row(_odometry(k)) for k in steps],
            "motors": [motors_row(MotorCommand(k, k * CONTROL_DT_S, (14000.0 + k,) * 4,
                                               (0.2 * k * CONTROL_DT_S, 1.0, 1.0), YAW_RAD,
                                               has_reference=k >= 100)) for k in steps],
            "reference": [reference_row(_reference(s)) for s in range(31)
                          if (1.0 + 0.05 * s < 1.5) == (chunk == 1)],
            "events": [event_row(0.0, "mode", "px4 main 4 sub 3"),
                       event_row(0.0, "armed", "armed")] if chunk == 1 else
                      [event_row(2.0, "statustext", "LOITER -> OFFBOARD: commanded")],
        }
        write_chunk(folder, chunk, rows)
    forest = Forest(Bounds((0.0, 5.0), (0.0, 5.0), (0.0, 3.0)), TRUNKS)
    (folder / "forest.toml").write_text(dump_forest(forest))
    plan = {"mission": "synthetic", "inflation_m": 0.2, "tsp": None, "planning_s": 0.0,
            "legs": [{"task": 0, "label": "task 0 target 1",
                      "waypoints_m": [[0.0, 1.0, 1.0], [0.5, 1.0, 1.0]], "yaw_deg": [0.0, 0.0],
                      "then": "hold", "hold_pose_m": [0.5, 1.0, 1.0], "hold_yaw_deg": 90.0,
                      "dwell_s": 1.0}]}
    (folder / "plan.json").write_text(json.dumps(plan))
    return folder


@pytest.fixture(scope="module")
def exported(flight: Path) -> tuple[dict[str, int], Path]:
    out = flight.parent / "flight.mcap"
    return export_mcap(flight, out), out


def _read(path: Path) -> tuple[Any, dict[str, list[tuple[int, int, dict[str, Any]]]]]:
    """The summary and, per topic, (log time, publish time, decoded JSON) in file order."""
    messages: dict[str, list[tuple[int, int, dict[str, Any]]]] = {}
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            messages.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, json.loads(message.data)))
    return summary, messages


def _conforms(value: Any, schema: dict[str, Any], where: str = "$") -> list[str]:
    """What in ``value`` breaks its JSON Schema (the subset the Foxglove schemas use)."""
    if "oneOf" in schema:
        allowed = [choice["const"] for choice in schema["oneOf"]]
        return [] if value in allowed else [f"{where}: {value!r} not one of {allowed}"]
    kind = schema.get("type")
    if kind == "object":
        if not isinstance(value, dict):
            return [f"{where}: not an object"]
        props = schema.get("properties", {})
        out = [f"{where}.{k}: not in the schema" for k in value if k not in props]
        for k, v in value.items():
            if k in props:
                out += _conforms(v, props[k], f"{where}.{k}")
        return out
    if kind == "array":
        if not isinstance(value, list):
            return [f"{where}: not an array"]
        return [e for i, v in enumerate(value) for e in _conforms(v, schema["items"],
                                                                   f"{where}[{i}]")]
    checks = {"number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
              "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
              "string": lambda v: isinstance(v, str),
              "boolean": lambda v: isinstance(v, bool)}
    if kind in checks and not checks[kind](value):
        return [f"{where}: {value!r} is not a {kind}"]
    if kind in ("number", "integer") and not (schema.get("minimum", -math.inf) <= value
                                              <= schema.get("maximum", math.inf)):
        return [f"{where}: {value!r} out of range"]
    return []


def _ns(t_sim_s: float) -> int:
    return round(t_sim_s * 1e9)


def test_that_every_channel_has_its_schema_name_and_json_encodings(
        exported: tuple[dict[str, int], Path]) -> None:
    _, path = exported
    summary, _ = _read(path)

    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == set(EXPECTED_SCHEMAS)
    for topic, name in EXPECTED_SCHEMAS.items():
        schema = summary.schemas[channels[topic].schema_id]
        assert (schema.name, schema.encoding, channels[topic].message_encoding) == \
            (name, "jsonschema", "json"), topic
        assert json.loads(schema.data)["title"] == name


def test_that_message_counts_match_the_flight_log(flight: Path,
                                                  exported: tuple[dict[str, int], Path]) -> None:
    counts, path = exported
    summary, messages = _read(path)
    t_truth = np.arange(TICKS) * CONTROL_DT_S
    t_ref = np.array([1.0 + 0.05 * s for s in range(31)])
    in_span = int(np.sum((t_truth >= t_ref[0]) & (t_truth <= t_ref[-1])))

    expected = {"/tf": TICKS, "/cf1/pose": TICKS, "/cf1/odom": TICKS, "/cf1/reference": 31,
                "/cf1/motors": TICKS, "/cf1/errors": in_span, "/forest": 1, "/events": 3}
    assert counts == expected
    assert {t: len(m) for t, m in messages.items()} == expected
    by_id = {c.id: c.topic for c in summary.channels.values()}
    assert {by_id[i]: n for i, n in summary.statistics.channel_message_counts.items()} == expected


def test_that_every_timestamp_is_sim_time_in_nanoseconds(
        exported: tuple[dict[str, int], Path]) -> None:
    _, path = exported
    summary, messages = _read(path)

    assert summary.statistics.message_start_time == 0
    assert summary.statistics.message_end_time == _ns((TICKS - 1) * CONTROL_DT_S)
    assert [m[0] for m in messages["/cf1/pose"]] == \
        [_ns(k * CONTROL_DT_S) for k in range(TICKS)]
    assert [m[0] for m in messages["/cf1/reference"]] == \
        [_ns(1.0 + 0.05 * s) for s in range(31)]
    for topic, rows in messages.items():
        for log_time, publish_time, body in rows:
            stamp = body["timestamp"] if "timestamp" in body else body["entities"][0]["timestamp"]
            assert publish_time == log_time == stamp["sec"] * 10**9 + stamp["nsec"], topic
    with path.open("rb") as fh:  # interleaved by sim time across channels
        times = [m.log_time for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]
    assert times == sorted(times)


def test_that_the_poses_are_the_logged_truth_odometry_and_reference(
        exported: tuple[dict[str, int], Path]) -> None:
    _, path = exported
    _, messages = _read(path)
    k = 123

    pose = messages["/cf1/pose"][k][2]
    truth = _truth(k)
    assert pose["frame_id"] == "world"
    assert [pose["pose"]["position"][a] for a in "xyz"] == list(truth.pos_world_m)
    assert [pose["pose"]["orientation"][a] for a in "xyzw"] == list(truth.quat_world_xyzw)
    tf = messages["/tf"][k][2]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", vehicle_frame("cf1"))
    assert [tf["translation"][a] for a in "xyz"] == list(truth.pos_world_m)
    odom = messages["/cf1/odom"][k][2]
    assert [odom["pose"]["position"][a] for a in "xyz"] == list(_odometry(k).pos_world_m)
    ref = messages["/cf1/reference"][4][2]["pose"]
    q = ref["orientation"]
    assert ref["position"]["x"] == pytest.approx(0.2 * 1.2 + REF_OFFSET_X_M)
    assert 2.0 * math.atan2(q["z"], q["w"]) == pytest.approx(
        YAW_RAD - math.radians(REF_YAW_OFFSET_DEG))
    motors = messages["/cf1/motors"][k][2]
    assert motors["cmd_rpm"] == [14000.0 + k] * 4 and motors["has_reference"] is True


def test_that_the_errors_are_the_truth_against_the_planned_reference(
        exported: tuple[dict[str, int], Path]) -> None:
    _, path = exported
    _, messages = _read(path)

    errors = [m[2] for m in messages["/cf1/errors"]]
    assert all(e["pos_err_m"]["x"] == pytest.approx(-REF_OFFSET_X_M, abs=1e-9) for e in errors)
    assert all(e["pos_err_norm_m"] == pytest.approx(REF_OFFSET_X_M, abs=1e-9) for e in errors)
    assert all(e["yaw_err_deg"] == pytest.approx(REF_YAW_OFFSET_DEG, abs=1e-9) for e in errors)
    assert {(e["segment_kind"], e["target_index"]) for e in errors} == {("hold", 0)}


def test_that_the_scene_holds_the_trunks_and_the_targets(
        exported: tuple[dict[str, int], Path]) -> None:
    _, path = exported
    _, messages = _read(path)

    (_, _, scene), = messages["/forest"]
    entities = {e["id"]: e for e in scene["entities"]}
    assert set(entities) == {"trunk/0", "trunk/1", "trunk/2", "target/0", "plan"}
    for i, trunk in enumerate(TRUNKS):
        (cylinder,) = entities[f"trunk/{i}"]["cylinders"]
        assert [cylinder["size"][a] for a in "xyz"] == \
            [2 * trunk.radius_m, 2 * trunk.radius_m, trunk.height_m]
        assert [cylinder["pose"]["position"][a] for a in "xyz"] == \
            [trunk.x_m, trunk.y_m, trunk.height_m / 2]
    assert {"key": "name", "value": "oak"} in entities["trunk/0"]["metadata"]
    (arrow,) = entities["target/0"]["arrows"]
    q = arrow["pose"]["orientation"]
    assert [arrow["pose"]["position"][a] for a in "xyz"] == [0.5, 1.0, 1.0]
    assert 2.0 * math.atan2(q["z"], q["w"]) == pytest.approx(math.pi / 2)
    assert len(entities["plan"]["lines"][0]["points"]) == 2
    events = [m[2] for m in messages["/events"]]
    assert [e["message"] for e in events] == ["mode: px4 main 4 sub 3", "armed: armed",
                                              "LOITER -> OFFBOARD: commanded"]
    assert {e["level"] for e in events} == {2}  # INFO


def test_that_each_message_follows_its_channels_schema(
        exported: tuple[dict[str, int], Path]) -> None:
    _, path = exported
    summary, messages = _read(path)

    for channel in summary.channels.values():
        schema = json.loads(summary.schemas[channel.schema_id].data)
        for _, _, body in messages[channel.topic][:50]:
            assert _conforms(body, schema) == [], channel.topic
            # every field of the message is given (Foxglove fills no defaults for JSON)
            assert set(body) == set(schema["properties"]), channel.topic
    entity_schema = json.loads(next(
        s for s in summary.schemas.values() if s.name == "foxglove.SceneUpdate").data)
    entity_fields = entity_schema["properties"]["entities"]["items"]["properties"]
    assert all(set(e) == set(entity_fields) for e in messages["/forest"][0][2]["entities"])


def test_that_the_cli_exports_a_flight_or_refuses_a_missing_folder(flight: Path,
                                                                   tmp_path: Path) -> None:
    out = tmp_path / "cli.mcap"

    assert main(["export", "mcap", str(flight), "--out", str(out)]) == 0
    assert main(["export", "mcap", str(flight.parent), "--out", str(out)]) == 0  # the run folder
    assert main(["export", "mcap", str(tmp_path / "missing")]) == 2
    with out.open("rb") as fh:
        assert make_reader(fh).get_summary() is not None


def test_that_the_shipped_layout_is_package_data_and_names_exported_topics() -> None:
    layout = json.loads(layout_path().read_text())
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["canopy"]
    topics = set(astuple(Topics.for_vehicle("cf1")))

    assert "foxglove/*.json" in package_data
    three_d = layout["configById"]["3D!vehicle"]
    assert three_d["followTf"] == vehicle_frame("cf1")
    assert set(three_d["topics"]) <= topics
    plotted = {p["value"].split(".")[0] for panel_id, panel in layout["configById"].items()
               if panel_id.startswith("Plot!") for p in panel["paths"]}
    assert plotted and plotted <= topics
