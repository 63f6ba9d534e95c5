"""Foxglove messages of a flight as JSON objects: one builder per well-known schema used.

The MCAP export (:mod:`canopy.export_mcap`) and the live server (:mod:`canopy.foxglove_bridge`)
build every message here, so a file and a live session carry the same objects. Each follows
its schema in :mod:`canopy.foxglove.schemas`.

Frames and units: positions in the frame named (``world``: ENU, m), quaternions ``(x, y, z,
w)`` as Foxglove's named ``{x, y, z, w}``, colours RGBA in [0, 1]; ``t_ns`` is sim time in
integer nanoseconds (:func:`canopy.views.sim_time_ns`), written as Foxglove's
``{"sec", "nsec"}``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from canopy.foxglove.schemas import LOG_LEVELS
from canopy.views import NS_PER_S, WORLD_FRAME
from protocol.forest import Trunk
from protocol.frames import quat_xyzw_from_yaw_rad_scalar

INFO = LOG_LEVELS.index("INFO")

TRUNK_RGBA = (0.45, 0.30, 0.18, 1.0)
TARGET_RGBA = (0.10, 0.70, 0.25, 1.0)
PLAN_RGBA = (0.12, 0.47, 0.71, 0.8)

Json = dict[str, Any]


def stamp(t_ns: int) -> dict[str, int]:
    """Foxglove ``time`` of ``t_ns`` nanoseconds."""
    return {"sec": t_ns // NS_PER_S, "nsec": t_ns % NS_PER_S}


def xyz(x: float, y: float, z: float) -> dict[str, float]:
    """A ``Vector3`` / ``Point3``."""
    return {"x": x, "y": y, "z": z}


def quat(q: Iterable[float]) -> dict[str, float]:
    """A ``Quaternion`` from ``(x, y, z, w)``."""
    x, y, z, w = q
    return {"x": x, "y": y, "z": z, "w": w}


def rgba(c: tuple[float, float, float, float]) -> dict[str, float]:
    """A ``Color`` from ``(r, g, b, a)``."""
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


def pose(pos: Iterable[float], quat_xyzw: Iterable[float] = (0.0, 0.0, 0.0, 1.0)) -> Json:
    """A ``Pose``: position (m) and orientation."""
    x, y, z = pos
    return {"position": xyz(x, y, z), "orientation": quat(quat_xyzw)}


def pose_in_frame(t_ns: int, pos: Iterable[float], quat_xyzw: Iterable[float],
                  frame_id: str = WORLD_FRAME) -> Json:
    """``foxglove.PoseInFrame``: a pose in ``frame_id`` at sim time ``t_ns``."""
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "pose": pose(pos, quat_xyzw)}


def frame_transform(t_ns: int, child: str, pos: Iterable[float], quat_xyzw: Iterable[float],
                    parent: str = WORLD_FRAME) -> Json:
    """``foxglove.FrameTransform``: the pose of frame ``child`` in frame ``parent``."""
    x, y, z = pos
    return {"timestamp": stamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": xyz(x, y, z), "rotation": quat(quat_xyzw)}


def log_message(t_ns: int, kind: str, text: str) -> Json:
    """``foxglove.Log`` of one flight event (level INFO: the events keep no severity).

    Args:
        t_ns: Sim time of the event, ns.
        kind: ``statustext`` (the autopilot's own text), ``mode`` or ``armed``.
        text: The event's text.
    """
    message = text if kind == "statustext" else f"{kind}: {text}"
    return {"timestamp": stamp(t_ns), "level": INFO, "message": message, "name": "onboard",
            "file": "", "line": 0}


def scene_entity(t_ns: int, entity_id: str, *, metadata: dict[str, str] | None = None,
                 **primitives: list[Json]) -> Json:
    """A ``foxglove.SceneEntity`` in the world frame that stays until replaced."""
    entity: Json = {
        "timestamp": stamp(t_ns), "frame_id": WORLD_FRAME, "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
        "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()]}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                 "models"):
        entity[kind] = primitives.get(kind, [])
    return entity


def trunk_entities(trunks: Sequence[Trunk], t_ns: int) -> list[Json]:
    """One entity per trunk (``trunk/<index>``): a cylinder standing on the ground."""
    entities = []
    for i, trunk in enumerate(trunks):
        d = 2.0 * trunk.radius_m
        cylinder = {"pose": pose((trunk.x_m, trunk.y_m, 0.5 * trunk.height_m)),
                    "size": xyz(d, d, trunk.height_m), "bottom_scale": 1.0, "top_scale": 1.0,
                    "color": rgba(TRUNK_RGBA)}
        meta = {"index": str(i), "radius_m": f"{trunk.radius_m:g}",
                "height_m": f"{trunk.height_m:g}"}
        if trunk.name is not None:
            meta["name"] = trunk.name
        entities.append(scene_entity(t_ns, f"trunk/{i}", metadata=meta, cylinders=[cylinder]))
    return entities


def plan_entities(plan: Json, t_ns: int) -> list[Json]:
    """The targets (``target/<k>``) and the legs (``plan``) of a ``plan.json`` document.

    Each view-pose hold, in flight order, is an arrow along the view heading, a sphere and
    its number; the legs are one line strip each.
    """
    entities = []
    holds = [leg for leg in plan.get("legs", []) if leg.get("hold_pose_m") is not None]
    for k, leg in enumerate(holds):
        pos = [float(v) for v in leg["hold_pose_m"]]
        yaw = math.radians(float(leg["hold_yaw_deg"]))
        q = quat_xyzw_from_yaw_rad_scalar(yaw)
        color = rgba(TARGET_RGBA)
        arrow = {"pose": pose(pos, q), "shaft_length": 0.25, "shaft_diameter": 0.02,
                 "head_length": 0.08, "head_diameter": 0.05, "color": color}
        sphere = {"pose": pose(pos), "size": xyz(0.08, 0.08, 0.08), "color": color}
        text = {"pose": pose((pos[0], pos[1], pos[2] + 0.15)), "billboard": True,
                "font_size": 14.0, "scale_invariant": True, "color": color, "text": str(k + 1)}
        entities.append(scene_entity(t_ns, f"target/{k}",
                                     metadata={"leg": str(leg.get("label", "")),
                                               "yaw_deg": f"{math.degrees(yaw):g}"},
                                     arrows=[arrow], spheres=[sphere], texts=[text]))
    lines = [{"type": 0, "pose": pose((0.0, 0.0, 0.0)), "thickness": 0.02,
              "scale_invariant": False,
              "points": [xyz(*(float(c) for c in p)) for p in leg["waypoints_m"]],
              "color": rgba(PLAN_RGBA), "colors": [], "indices": []}
             for leg in plan.get("legs", []) if len(leg.get("waypoints_m", [])) >= 2]
    if lines:
        entities.append(scene_entity(t_ns, "plan", metadata={"mission": str(plan.get("mission"))},
                                     lines=lines))
    return entities


def scene_update(entities: list[Json]) -> Json:
    """``foxglove.SceneUpdate`` adding (or replacing) ``entities``, deleting nothing."""
    return {"deletions": [], "entities": entities}
