"""Foxglove's well-known message schemas as JSON Schema, for JSON-encoded MCAP channels.

Foxglove recognises a channel by its schema *name* (``foxglove.PoseInFrame`` …) and, with the
``jsonschema`` schema encoding, decodes each message as one JSON object. The documents built
here follow the field names, nesting, types and enumerations of Foxglove's published
definitions (``foxglove/schemas``, ``schemas/jsonschema/*.json``): the flat
``FrameTransform`` (translation and rotation beside the frame ids), ``PoseInFrame``, the
``SceneUpdate`` with all its primitive lists, and ``Log`` with its level enumeration.

Conventions of those schemas that the exporter relies on:

- ``time`` is ``{"sec", "nsec"}``, both non-negative integers, ``nsec`` < 10⁹; ``duration``
  the same with a signed ``sec``;
- a quaternion is ``{"x", "y", "z", "w"}`` (named fields, so the order is explicit);
- a colour is ``{"r", "g", "b", "a"}``, each in [0, 1];
- lengths are in the frame's unit (here metres).

:data:`FOXGLOVE_SCHEMAS` maps each schema name to its document; :func:`schema_bytes` gives
the UTF-8 JSON an MCAP schema record carries.
"""

from __future__ import annotations

import json
from typing import Any

Schema = dict[str, Any]

FRAME_TRANSFORM = "foxglove.FrameTransform"
POSE_IN_FRAME = "foxglove.PoseInFrame"
SCENE_UPDATE = "foxglove.SceneUpdate"
LOG = "foxglove.Log"

LOG_LEVELS = ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")
"""``foxglove.LogLevel``: the name of each level, indexed by its value (0 … 5)."""

LINE_TYPES = ("LINE_STRIP", "LINE_LOOP", "LINE_LIST")
"""``foxglove.LineType``: the name of each line type, indexed by its value."""


def _number(description: str) -> Schema:
    return {"type": "number", "description": description}


def _string(description: str) -> Schema:
    return {"type": "string", "description": description}


def _boolean(description: str) -> Schema:
    return {"type": "boolean", "description": description}


def _object(title: str, description: str, properties: dict[str, Schema]) -> Schema:
    return {"title": title, "description": description, "type": "object",
            "properties": properties}


def _array(items: Schema, description: str) -> Schema:
    return {"type": "array", "items": items, "description": description}


def _enum(title: str, description: str, names: tuple[str, ...]) -> Schema:
    return {"title": title, "description": description,
            "oneOf": [{"title": name, "const": value} for value, name in enumerate(names)]}


def _time(description: str) -> Schema:
    return {"type": "object", "title": "time", "description": description,
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}


def _duration(description: str) -> Schema:
    return {"type": "object", "title": "duration", "description": description,
            "properties": {"sec": {"type": "integer"},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}


def _vector3(description: str) -> Schema:
    return _object("foxglove.Vector3", description,
                   {axis: _number(f"{axis} coordinate length") for axis in "xyz"})


def _point3(description: str) -> Schema:
    return _object("foxglove.Point3", description,
                   {axis: _number(f"{axis} coordinate position") for axis in "xyz"})


def _quaternion(description: str) -> Schema:
    return _object("foxglove.Quaternion", description,
                   {axis: _number(f"{axis} value") for axis in "xyzw"})


def _pose(description: str) -> Schema:
    return _object("foxglove.Pose", description, {
        "position": _vector3("Point denoting position in 3D space"),
        "orientation": _quaternion("Quaternion denoting orientation in 3D space")})


def _color(description: str) -> Schema:
    names = {"r": "Red", "g": "Green", "b": "Blue", "a": "Alpha"}
    return _object("foxglove.Color", description,
                   {k: _number(f"{name} value between 0 and 1") for k, name in names.items()})


def _indices() -> Schema:
    return _array({"type": "integer", "minimum": 0},
                  "Indices into the `points` and `colors` arrays (empty: no indexing)")


def frame_transform_schema() -> Schema:
    """``foxglove.FrameTransform``: the pose of a child frame in its parent frame."""
    return _object(FRAME_TRANSFORM, "A transform between two reference frames in 3D space", {
        "timestamp": _time("Timestamp of transform"),
        "parent_frame_id": _string("Name of the parent frame"),
        "child_frame_id": _string("Name of the child frame"),
        "translation": _vector3("Translation component of the transform"),
        "rotation": _quaternion("Rotation component of the transform")})


def pose_in_frame_schema() -> Schema:
    """``foxglove.PoseInFrame``: a timestamped pose in a named frame."""
    return _object(POSE_IN_FRAME, "A timestamped pose for an object or reference frame in 3D "
                                  "space", {
        "timestamp": _time("Timestamp of pose"),
        "frame_id": _string("Frame of reference for pose position and orientation"),
        "pose": _pose("Pose in 3D space")})


def log_schema() -> Schema:
    """``foxglove.Log``: one log line with its level (:data:`LOG_LEVELS`)."""
    return _object(LOG, "A log message", {
        "timestamp": _time("Timestamp of log message"),
        "level": _enum("foxglove.LogLevel", "Log level", LOG_LEVELS),
        "message": _string("Log message"),
        "name": _string("Process or node name"),
        "file": _string("Filename"),
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"}})


def _scene_entity() -> Schema:
    arrow = _object("foxglove.ArrowPrimitive", "A primitive representing an arrow", {
        "pose": _pose("Position of the arrow's tail and orientation of the arrow (identity: "
                      "+x)"),
        "shaft_length": _number("Length of the arrow shaft"),
        "shaft_diameter": _number("Diameter of the arrow shaft"),
        "head_length": _number("Length of the arrow head"),
        "head_diameter": _number("Diameter of the arrow head"),
        "color": _color("Color of the arrow")})
    cube = _object("foxglove.CubePrimitive", "A primitive representing a cube or rectangular "
                                             "prism", {
        "pose": _pose("Position of the center of the cube and orientation of the cube"),
        "size": _vector3("Size of the cube along each axis"),
        "color": _color("Color of the cube")})
    sphere = _object("foxglove.SpherePrimitive", "A primitive representing a sphere or "
                                                 "ellipsoid", {
        "pose": _pose("Position of the center of the sphere and orientation of the sphere"),
        "size": _vector3("Size (diameter) of the sphere along each axis"),
        "color": _color("Color of the sphere")})
    cylinder = _object("foxglove.CylinderPrimitive", "A primitive representing a cylinder, "
                                                     "elliptic cylinder, or truncated cone", {
        "pose": _pose("Position of the center of the cylinder and orientation of the cylinder "
                      "(flat faces perpendicular to its z-axis)"),
        "size": _vector3("Size of the cylinder's bounding box"),
        "bottom_scale": _number("0-1, ratio of the bottom face's diameter (min z) to the "
                                "bounding box"),
        "top_scale": _number("0-1, ratio of the top face's diameter (max z) to the bounding "
                             "box"),
        "color": _color("Color of the cylinder")})
    line = _object("foxglove.LinePrimitive", "A primitive representing a series of points "
                                             "connected by lines", {
        "type": _enum("foxglove.LineType", "Drawing primitive to use for lines", LINE_TYPES),
        "pose": _pose("Origin of lines relative to reference frame"),
        "thickness": _number("Line thickness"),
        "scale_invariant": _boolean("Whether `thickness` is in screen pixels (true) or in "
                                    "world units (false)"),
        "points": _array(_point3("A point representing a position in 3D space"),
                         "Points along the line"),
        "color": _color("Solid color of the whole line (or give `colors`)"),
        "colors": _array(_color("A color in RGBA format"), "Per-point colors"),
        "indices": _indices()})
    triangles = _object("foxglove.TriangleListPrimitive", "A primitive representing a set of "
                                                          "triangles", {
        "pose": _pose("Origin of triangles relative to reference frame"),
        "points": _array(_point3("A point representing a position in 3D space"),
                         "Vertices, taken as triples (0-1-2, 3-4-5, ...)"),
        "color": _color("Solid color of the whole shape (or give `colors`)"),
        "colors": _array(_color("A color in RGBA format"), "Per-vertex colors"),
        "indices": _indices()})
    text = _object("foxglove.TextPrimitive", "A primitive representing a text label", {
        "pose": _pose("Position of the center of the text box and orientation of the text"),
        "billboard": _boolean("Whether the text always faces the camera (true)"),
        "font_size": _number("Font size (height of one line of text)"),
        "scale_invariant": _boolean("Whether `font_size` is in screen pixels (true) or in "
                                    "world units (false)"),
        "color": _color("Color of the text"),
        "text": _string("Text")})
    model = _object("foxglove.ModelPrimitive", "A primitive representing a 3D model file", {
        "pose": _pose("Origin of model relative to reference frame"),
        "scale": _vector3("Scale factor to apply to the model along each axis"),
        "color": _color("Solid color of the whole model if `override_color` is true"),
        "override_color": _boolean("Whether to use `color` instead of the model's materials"),
        "url": _string("URL pointing to model file (or give `data`)"),
        "media_type": _string("Media type of the embedded model, e.g. model/gltf-binary"),
        "data": {"type": "string", "contentEncoding": "base64",
                 "description": "Embedded model (or give `url`)"}})
    return _object("foxglove.SceneEntity", "A visual element in a 3D scene, made of primitives "
                                           "sharing one frame of reference", {
        "timestamp": _time("Timestamp of the entity"),
        "frame_id": _string("Frame of reference"),
        "id": _string("Identifier of the entity; replaces a prior entity with the same id on "
                      "the same topic"),
        "lifetime": _duration("Time after `timestamp` until the entity is removed (zero: until "
                              "replaced or deleted)"),
        "frame_locked": _boolean("Whether the entity follows its frame (true) or keeps its "
                                 "place in the fixed frame (false)"),
        "metadata": _array(_object("foxglove.KeyValuePair", "A key with its associated value",
                                   {"key": _string("Key"), "value": _string("Value")}),
                           "Additional user-provided metadata (unique keys)"),
        "arrows": _array(arrow, "Arrow primitives"),
        "cubes": _array(cube, "Cube primitives"),
        "spheres": _array(sphere, "Sphere primitives"),
        "cylinders": _array(cylinder, "Cylinder primitives"),
        "lines": _array(line, "Line primitives"),
        "triangles": _array(triangles, "Triangle list primitives"),
        "texts": _array(text, "Text primitives"),
        "models": _array(model, "Model primitives")})


def scene_update_schema() -> Schema:
    """``foxglove.SceneUpdate``: entities to delete, then entities to add or replace."""
    deletion = _object("foxglove.SceneEntityDeletion", "Command to remove previously "
                                                       "published entities", {
        "timestamp": _time("Only matching entities earlier than this are deleted"),
        "type": _enum("foxglove.SceneEntityDeletionType", "Type of deletion action to perform",
                      ("MATCHING_ID", "ALL")),
        "id": _string("Identifier which must match if `type` is `MATCHING_ID`")})
    return _object(SCENE_UPDATE, "An update to the entities displayed in a 3D scene", {
        "deletions": _array(deletion, "Scene entities to delete"),
        "entities": _array(_scene_entity(), "Scene entities to add or replace")})


FOXGLOVE_SCHEMAS: dict[str, Schema] = {
    FRAME_TRANSFORM: frame_transform_schema(),
    POSE_IN_FRAME: pose_in_frame_schema(),
    SCENE_UPDATE: scene_update_schema(),
    LOG: log_schema(),
}
"""Every well-known schema the exporter writes, by name."""


def schema_bytes(schema: Schema) -> bytes:
    """The schema as the UTF-8 JSON document of an MCAP ``jsonschema`` schema record."""
    return json.dumps(schema, separators=(",", ":")).encode()
