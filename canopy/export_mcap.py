"""``canopy export mcap``: one flight log as an MCAP file that Foxglove opens as it is.

Input: a flight log folder (a run's ``flight/``: the recorder's Parquet chunks, read with
:func:`canopy.recorder.read_flight_log`, beside ``forest.toml`` and ``plan.json``). Output: one
MCAP file (zstd-compressed chunks, with the summary, indexes and statistics), every channel
JSON-encoded with a ``jsonschema`` schema, named so that Foxglove's panels recognise the
well-known ones (:mod:`canopy.foxglove.schemas`).

Channels (``<vid>`` the vehicle id, ``cf1`` by default; the topic names mirror the stack's
ROS 2 view):

=====================  ==========================  ============================================
topic                  schema                      one message per
=====================  ==========================  ============================================
``/tf``                ``foxglove.FrameTransform``  truth row: ``world`` → ``<vid>/base_link``
``/<vid>/pose``        ``foxglove.PoseInFrame``    truth row (the simulator's ground truth)
``/<vid>/odom``        ``foxglove.PoseInFrame``    ``states`` row (the odometry flown on, noisy)
``/<vid>/reference``   ``foxglove.PoseInFrame``    ``reference`` row (planned, before shaping)
``/<vid>/motors``      ``canopy.MotorCommand``     ``motors`` row: rpm commanded, reference flown
``/<vid>/errors``      ``canopy.TrackingError``    truth tick of the offboard part (see below)
``/forest``            ``foxglove.SceneUpdate``    flight: one message, at its first sim time
``/events``            ``foxglove.Log``            ``events`` row (STATUSTEXT, mode, arming)
=====================  ==========================  ============================================

Frames and units: world ENU (frame ``world``, x east, y north, z up), body FLU
(``<vid>/base_link``), metres, radians (the error channel's yaw in degrees, as the report's);
quaternions as Foxglove's named ``{x, y, z, w}``. The ``/tf`` transform is the true pose of
the body in the world (the odometry when a log has no truth). The reference's orientation is
the pure yaw ψ*.

Time: every log time, publish time and message ``timestamp`` is sim time — nanoseconds since
the simulator started (``step_id`` × 10 ms), the clock of every row of the log — never wall
time. Rows keep their order; messages of different channels are interleaved by sim time.

The error channel is the truth against the planned reference interpolated onto each truth
tick, exactly as the flight metrics do it (:class:`canopy.metrics.ReferenceOnTruth`): position
error p − p* (world ENU, m), its norm, the wrapped yaw error ψ − ψ* (degrees), and the
reference's segment kind and target index at that tick.

The ``/forest`` scene: one entity per trunk (``trunk/<index>``, a cylinder standing on the
ground), one per inspection target (``target/<k>``, from ``plan.json``'s view-pose holds in
flight order: an arrow along the view heading, a sphere and its number) and the planned legs
(``plan``, one line strip per leg). STATUSTEXT severity is not recorded in the log, so every
event is written at level INFO.
"""

from __future__ import annotations

import heapq
import json
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from canopy.foxglove.messages import (
    frame_transform,
    log_message,
    plan_entities,
    pose_in_frame,
    scene_update,
    trunk_entities,
    xyz,
)
from canopy.foxglove.messages import stamp as _stamp
from canopy.foxglove.schemas import (
    FOXGLOVE_SCHEMAS,
    FRAME_TRANSFORM,
    LOG,
    POSE_IN_FRAME,
    SCENE_UPDATE,
    Schema,
    schema_bytes,
)
from canopy.views import NS_PER_S, WORLD_FRAME, Topics, vehicle_frame
from protocol.frames import quat_xyzw_from_yaw_rad, wrap_angle_deg, yaw_rad_from_quat_xyzw
from protocol.keys import DEFAULT_VEHICLE_ID

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

__all__ = ["WORLD_FRAME", "Topics", "export_mcap", "scene_entities", "vehicle_frame"]

MOTOR_COMMAND = "canopy.MotorCommand"
TRACKING_ERROR = "canopy.TrackingError"


def _vec3_schema(title: str, description: str) -> Schema:
    return {"title": title, "description": description, "type": "object",
            "properties": {a: {"type": "number"} for a in "xyz"}}


_STAMP_SCHEMA: Schema = {
    "type": "object", "title": "time", "description": "Sim time of the tick",
    "properties": {"sec": {"type": "integer", "minimum": 0},
                   "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}

CANOPY_SCHEMAS: dict[str, Schema] = {
    MOTOR_COMMAND: {
        "title": MOTOR_COMMAND,
        "description": "The autopilot's answer to one tick: rotor speeds commanded and the "
                       "reference it flew (after the onboard clamp), world ENU",
        "type": "object",
        "properties": {
            "timestamp": _STAMP_SCHEMA,
            "step_id": {"type": "integer", "minimum": 0, "description": "Tick index"},
            "cmd_rpm": {"type": "array", "items": {"type": "number"}, "minItems": 4,
                        "maxItems": 4, "description": "Commanded rotor speeds 0..3, rpm"},
            "ref_pos_m": _vec3_schema("position", "Reference flown, world ENU, m"),
            "ref_yaw_rad": {"type": "number", "description": "Reference yaw flown, ENU, rad"},
            "has_reference": {"type": "boolean",
                              "description": "Whether a reference was flown (false on the "
                                             "ground)"},
            "fallback": {"type": "boolean",
                         "description": "Whether the runtime-assurance backup answered"}}},
    TRACKING_ERROR: {
        "title": TRACKING_ERROR,
        "description": "Ground truth against the planned reference interpolated to the tick",
        "type": "object",
        "properties": {
            "timestamp": _STAMP_SCHEMA,
            "pos_err_m": _vec3_schema("position error", "p_truth - p*, world ENU, m"),
            "pos_err_norm_m": {"type": "number", "description": "|p_truth - p*|, m"},
            "yaw_err_deg": {"type": "number",
                            "description": "psi_truth - psi*, wrapped to (-180, 180], deg"},
            "segment_kind": {"type": "string",
                             "description": "path, hold, turn, scan or orbit"},
            "target_index": {"type": "integer",
                             "description": "Inspection target held (-1: none)"}}},
}
"""The project's own JSON channels (plain JSON objects with a JSON Schema each)."""


def _sim_ns(t_sim_s: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Sim time, s → integer nanoseconds (:func:`canopy.views.sim_time_ns` for arrays)."""
    t = np.asarray(t_sim_s, dtype=np.float64)
    if t.size and (not np.all(np.isfinite(t)) or np.min(t) < 0.0):
        raise ValueError("the flight log has a negative or non-finite t_sim_s")
    return np.rint(t * NS_PER_S).astype(np.int64)


def _columns(table: pa.Table, *names: str) -> list[list[Any]]:
    return [table[n].to_pylist() for n in names]


def _sorted(table: pa.Table) -> pa.Table:
    """The table's rows ordered by sim time (stable: rows of one tick keep their order)."""
    if table.num_rows == 0 or "t_sim_s" not in table.column_names:
        return table
    t = np.asarray(table["t_sim_s"].to_numpy(zero_copy_only=False), dtype=np.float64)
    return table.take(pa.array(np.argsort(t, kind="stable")))


Message = tuple[int, str, dict[str, Any]]
"""(sim time ns, topic, JSON object)."""


# --------------------------------------------------------------------------- channels
def _poses(table: pa.Table, topic: str) -> Iterator[Message]:
    """``foxglove.PoseInFrame`` per ``states``/``truth`` row."""
    if table.num_rows == 0:
        return
    t_ns = _sim_ns(table["t_sim_s"]).tolist()
    cols = _columns(table, "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")
    for t, x, y, z, qx, qy, qz, qw in zip(t_ns, *cols, strict=True):
        yield t, topic, pose_in_frame(t, (x, y, z), (qx, qy, qz, qw))


def _transforms(table: pa.Table, topic: str, child: str) -> Iterator[Message]:
    """``foxglove.FrameTransform`` world → body per ``states``/``truth`` row."""
    if table.num_rows == 0:
        return
    t_ns = _sim_ns(table["t_sim_s"]).tolist()
    cols = _columns(table, "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")
    for t, x, y, z, qx, qy, qz, qw in zip(t_ns, *cols, strict=True):
        yield t, topic, frame_transform(t, child, (x, y, z), (qx, qy, qz, qw))


def _references(table: pa.Table, topic: str) -> Iterator[Message]:
    """``foxglove.PoseInFrame`` per planned reference sample (orientation: the yaw ψ*)."""
    if table.num_rows == 0:
        return
    t_ns = _sim_ns(table["t_sim_s"]).tolist()
    quats = quat_xyzw_from_yaw_rad(np.asarray(table["yaw_rad"].to_numpy(), dtype=float))
    cols = _columns(table, "x_m", "y_m", "z_m")
    for t, x, y, z, q in zip(t_ns, *cols, quats.tolist(), strict=True):
        yield t, topic, pose_in_frame(t, (x, y, z), q)


def _motors(table: pa.Table, topic: str) -> Iterator[Message]:
    """``canopy.MotorCommand`` per ``motors`` row."""
    if table.num_rows == 0:
        return
    t_ns = _sim_ns(table["t_sim_s"]).tolist()
    cols = _columns(table, "step_id", "cmd_rpm0", "cmd_rpm1", "cmd_rpm2", "cmd_rpm3",
                    "ref_x_m", "ref_y_m", "ref_z_m", "ref_yaw_rad", "has_reference",
                    "fallback")
    for t, step, r0, r1, r2, r3, x, y, z, yaw, has_ref, fallback in zip(t_ns, *cols,
                                                                        strict=True):
        yield t, topic, {"timestamp": _stamp(t), "step_id": step, "cmd_rpm": [r0, r1, r2, r3],
                         "ref_pos_m": xyz(x, y, z), "ref_yaw_rad": yaw,
                         "has_reference": has_ref, "fallback": fallback}


def _errors(truth: pa.Table, reference: pa.Table, topic: str) -> Iterator[Message]:
    """``canopy.TrackingError`` per truth tick inside the reference's span (the metrics')."""
    if truth.num_rows == 0 or reference.num_rows == 0:
        return
    from canopy.metrics import ReferenceOnTruth

    t = np.asarray(truth["t_sim_s"].to_numpy(zero_copy_only=False), dtype=np.float64)
    on = ReferenceOnTruth(reference, t)
    pos = np.column_stack([np.asarray(truth[k].to_numpy(), dtype=float)
                           for k in ("x_m", "y_m", "z_m")])[on.mask]
    quat = np.column_stack([np.asarray(truth[k].to_numpy(), dtype=float)
                            for k in ("qx", "qy", "qz", "qw")])[on.mask]
    err = pos - on.pos
    yaw_err = np.asarray(wrap_angle_deg(np.degrees(yaw_rad_from_quat_xyzw(quat)) - on.yaw_deg),
                         dtype=np.float64)
    t_ns = _sim_ns(t[on.mask]).tolist()
    for tn, e, n, ye, kind, target in zip(t_ns, err.tolist(),
                                          np.linalg.norm(err, axis=1).tolist(), yaw_err.tolist(),
                                          on.kind.tolist(), on.target.tolist(), strict=True):
        yield tn, topic, {"timestamp": _stamp(tn), "pos_err_m": xyz(*e), "pos_err_norm_m": n,
                          "yaw_err_deg": ye, "segment_kind": str(kind),
                          "target_index": int(target)}


def _events(table: pa.Table, topic: str) -> Iterator[Message]:
    """``foxglove.Log`` per ``events`` row (level INFO: the log keeps no severity)."""
    if table.num_rows == 0:
        return
    t_ns = _sim_ns(table["t_sim_s"]).tolist()
    for t, kind, text in zip(t_ns, *_columns(table, "kind", "text"), strict=True):
        yield t, topic, log_message(t, kind, text)


def scene_entities(flight_dir: Path, t_ns: int) -> list[dict[str, Any]]:
    """The ``/forest`` entities: trunks (``forest.toml``), targets and legs (``plan.json``)."""
    from protocol.forest import load_forest

    entities: list[dict[str, Any]] = []
    forest_path = flight_dir / "forest.toml"
    if forest_path.is_file():
        entities += trunk_entities(load_forest(forest_path).trunks, t_ns)
    else:
        logger.warning("%s: no forest.toml, the scene has no trunks", flight_dir)
    plan_path = flight_dir / "plan.json"
    plan: dict[str, Any] = json.loads(plan_path.read_text()) if plan_path.is_file() else {}
    return entities + plan_entities(plan, t_ns)


# --------------------------------------------------------------------------- export
def export_mcap(flight_dir: Path, out_path: Path, *,
                vehicle_id: str = DEFAULT_VEHICLE_ID) -> dict[str, int]:
    """Write the flight log in ``flight_dir`` as the MCAP file ``out_path``.

    The file is written beside its final name and renamed when complete.

    Args:
        flight_dir: The flight log folder (Parquet chunks, ``forest.toml``, ``plan.json``).
        out_path: The MCAP file to write (its folder is created).
        vehicle_id: The vehicle id in the topic names and the body frame.

    Returns:
        The number of messages written per topic (every topic of :class:`Topics`).

    Raises:
        FileNotFoundError: ``flight_dir`` is not a folder.
        ValueError: The log holds no vehicle states, or a negative sim time.
    """
    from canopy.recorder import read_flight_log

    flight_dir, out_path = Path(flight_dir), Path(out_path)
    log = {name: _sorted(table) for name, table in read_flight_log(flight_dir).items()}
    truth, states = log["truth"], log["states"]
    if truth.num_rows == 0 and states.num_rows == 0:
        raise ValueError(f"{flight_dir}: the flight log has no vehicle states")
    if truth.num_rows == 0:
        logger.warning("%s: no truth table (an older log): /tf follows the odometry",
                       flight_dir)
    topics = Topics.for_vehicle(vehicle_id)
    starts = [int(_sim_ns(t["t_sim_s"])[0]) for t in log.values()
              if t.num_rows and "t_sim_s" in t.column_names]
    t0_ns = min(starts)
    scene = scene_update(scene_entities(flight_dir, t0_ns))
    streams: list[Iterator[Message]] = [
        iter([(t0_ns, topics.forest, scene)]),
        _transforms(truth if truth.num_rows else states, topics.tf, vehicle_frame(vehicle_id)),
        _poses(truth, topics.pose),
        _poses(states, topics.odom),
        _references(log["reference"], topics.reference),
        _motors(log["motors"], topics.motors),
        _errors(truth, log["reference"], topics.errors),
        _events(log["events"], topics.events),
    ]
    schema_of = {topics.tf: FRAME_TRANSFORM, topics.pose: POSE_IN_FRAME,
                 topics.odom: POSE_IN_FRAME, topics.reference: POSE_IN_FRAME,
                 topics.motors: MOTOR_COMMAND, topics.errors: TRACKING_ERROR,
                 topics.forest: SCENE_UPDATE, topics.events: LOG}
    documents = {**FOXGLOVE_SCHEMAS, **CANOPY_SCHEMAS}
    counts = dict.fromkeys(schema_of, 0)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(out_path.name + ".tmp")
    try:
        with tmp.open("wb") as stream:
            writer = Writer(stream, compression=CompressionType.ZSTD)
            writer.start(profile="", library="canopy export mcap")
            schema_ids = {name: writer.register_schema(name, SchemaEncoding.JSONSchema,
                                                       schema_bytes(documents[name]))
                          for name in sorted(set(schema_of.values()))}
            channel_ids = {topic: writer.register_channel(topic, MessageEncoding.JSON,
                                                          schema_ids[name])
                           for topic, name in schema_of.items()}
            writer.add_metadata("canopy", {
                "vehicle_id": vehicle_id, "world_frame": WORLD_FRAME,
                "vehicle_frame": vehicle_frame(vehicle_id),
                "clock": "sim time: ns since the simulator started (step_id x 10 ms)",
                "frames": "world ENU, body FLU, m, rad",
                "source": str(flight_dir.resolve())})
            for t_ns, topic, message in heapq.merge(*streams, key=lambda m: m[0]):
                data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
                writer.add_message(channel_ids[topic], log_time=t_ns, data=data,
                                   publish_time=t_ns, sequence=counts[topic])
                counts[topic] += 1
            writer.finish()
        os.replace(tmp, out_path)
    finally:
        tmp.unlink(missing_ok=True)
    logger.info("wrote %s: %d messages", out_path, sum(counts.values()))
    return counts
