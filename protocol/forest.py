"""The forest map: file format (TOML), in-memory form and the Zenoh map payload.

A forest is a bounded box of the world and a set of vertical tree trunks (solid
cylinders standing on the ground). Both the ground station (planning) and sim_bridge
(the PyBullet world, and the ``canopy/<vid>/world`` queryable) load it, so the format
lives here, in :mod:`protocol`, which imports nothing else of the project.

Frame and units: world ENU (x east, y north, z up), metres.

File format (TOML)::

    bounds_m = { x = [0.0, 20.0], y = [0.0, 20.0], z = [0.0, 3.0] }

    [[trunk]]
    x_m = 3.2
    y_m = 4.5
    radius_m = 0.2
    height_m = 2.0
    name = "oak"      # optional, unique

Rules (each violation is a :class:`ForestFileError` naming the file, the field and the
allowed values): every number finite; ``radius_m > 0``; ``height_m > 0``; for each
bounds axis ``min < max``; ``z`` min ``== 0`` (the ground); every trunk centre inside
the x/y bounds (edges included; the disc itself may cross the edge); names non-empty
and unique; unknown keys refused.

Map payload (:func:`forest_to_map`): the same document as the file, as a plain dict of
lists, floats and strings, plus ``"schema_version"``; any msgpack codec carries it.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from protocol.errors import FileFormatError, ProtocolError

#: Version of the map payload sent on the world queryable; bumped on any layout change.
FOREST_MAP_SCHEMA_VERSION = 1


@dataclass(frozen=True, slots=True)
class Trunk:
    """One tree trunk: a solid vertical cylinder standing on the ground (z = 0).

    Attributes:
        x_m: Axis position east, world ENU, m.
        y_m: Axis position north, world ENU, m.
        radius_m: Cylinder radius, m (> 0).
        height_m: Cylinder height above the ground, m (> 0).
        name: Optional unique identifier (mission files refer to trunks by it).
    """

    x_m: float
    y_m: float
    radius_m: float
    height_m: float
    name: str | None = None


@dataclass(frozen=True, slots=True)
class Bounds:
    """Axis-aligned box of the world the forest lives in, world ENU, m.

    Attributes:
        x_m: (min, max) east extent, m.
        y_m: (min, max) north extent, m.
        z_m: (min, max) vertical extent, m; min is the ground, 0.
    """

    x_m: tuple[float, float]
    y_m: tuple[float, float]
    z_m: tuple[float, float]


@dataclass(frozen=True, slots=True)
class Forest:
    """A forest map: its bounds and its trunks (in file order).

    Attributes:
        bounds_m: The world box, world ENU, m.
        trunks: The trunks; their 0-based position here is their numeric id.
    """

    bounds_m: Bounds
    trunks: tuple[Trunk, ...]

    def trunk_by_id(self, id: str | int) -> Trunk:
        """Return a trunk by its name (a ``str``) or its 0-based index (an ``int``).

        Args:
            id: The trunk's ``name``, or its 0-based position in :attr:`trunks`.

        Returns:
            The trunk.

        Raises:
            KeyError: No trunk has that name or index (the message lists what exists).
        """
        if isinstance(id, bool):
            raise KeyError(f"trunk id must be a name (str) or a 0-based index (int), got {id!r}")
        if isinstance(id, int):
            if 0 <= id < len(self.trunks):
                return self.trunks[id]
            raise KeyError(
                f"no trunk with index {id}: allowed indices are 0..{len(self.trunks) - 1}"
                if self.trunks
                else f"no trunk with index {id}: the forest has no trunks"
            )
        if isinstance(id, str):
            for trunk in self.trunks:
                if trunk.name == id:
                    return trunk
            names = [t.name for t in self.trunks if t.name is not None]
            shown = ", ".join(repr(n) for n in names[:10]) + (", ..." if len(names) > 10 else "")
            raise KeyError(f"no trunk named {id!r}; named trunks: {shown or 'none'}")
        raise KeyError(f"trunk id must be a name (str) or a 0-based index (int), got {id!r}")


class ForestFileError(FileFormatError):
    """A forest file (or map) that does not follow the format (see :class:`FileFormatError`)."""

    kind = "forest"


# ---------------------------------------------------------------------------
# Validation models (pydantic). Strict: an int is accepted where a float is
# expected (TOML ``3`` for ``3.0``); strings and booleans are not numbers.
# ---------------------------------------------------------------------------

_MODEL_CONFIG = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
_Pair = Annotated[list[float], Field(min_length=2, max_length=2)]


class _TrunkModel(BaseModel):
    model_config = _MODEL_CONFIG
    x_m: float
    y_m: float
    radius_m: float = Field(gt=0.0)
    height_m: float = Field(gt=0.0)
    name: str | None = Field(default=None, min_length=1)


class _BoundsModel(BaseModel):
    model_config = _MODEL_CONFIG
    x: _Pair
    y: _Pair
    z: _Pair


class _ForestModel(BaseModel):
    model_config = _MODEL_CONFIG
    bounds_m: _BoundsModel
    trunk: list[_TrunkModel] = Field(default_factory=list)


_ALLOWED_KEYS: dict[str, tuple[str, ...]] = {
    "": tuple(_ForestModel.model_fields),
    "bounds_m": tuple(_BoundsModel.model_fields),
    "trunk": tuple(_TrunkModel.model_fields),
}


def _loc_to_field(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "<document>"


def _describe(error: dict[str, Any]) -> str:
    kind = error["type"]
    loc = error["loc"]
    got = f" (got {error['input']!r})" if kind != "missing" else ""
    if kind == "extra_forbidden":
        parent = str(loc[0]) if len(loc) > 1 else ""
        allowed = ", ".join(_ALLOWED_KEYS.get(parent, ()))
        return f"unknown key; allowed keys here: {allowed}"
    if kind == "missing":
        return "required field is missing"
    if kind == "finite_number":
        return f"must be a finite number (not NaN or infinity){got}"
    if kind in {"float_type", "float_parsing"}:
        return f"must be a number (float, m){got}"
    if kind == "greater_than":
        return f"must be > {error['ctx']['gt']} m{got}"
    if kind in {"too_short", "too_long"}:
        return f"must be a pair [min, max] of numbers in m{got}"
    if kind == "string_type":
        return f"must be a string{got}"
    if kind == "string_too_short":
        return f"must be a non-empty string{got}"
    if kind in {"list_type", "model_type", "dict_type"}:
        want = "a list" if kind == "list_type" else "a table"
        if loc and loc[-1] == "trunk":
            want = "an array of [[trunk]] tables"
        return f"must be {want}{got}"
    return f"{error['msg']}{got}"  # pragma: no cover - pydantic error kinds not produced above


def _validate_document(doc: Any, source: str) -> Forest:
    """Validate a parsed document (file or map) and build the :class:`Forest`."""
    if not isinstance(doc, dict):
        got = type(doc).__name__
        raise ForestFileError(source, [("<document>", f"must be a table, got {got}")])
    try:
        model = _ForestModel.model_validate(doc)
    except ValidationError as exc:
        errors = [(_loc_to_field(e["loc"]), _describe(dict(e))) for e in exc.errors()]
        raise ForestFileError(source, errors) from None

    problems: list[tuple[str, str]] = []
    axes = {"x": model.bounds_m.x, "y": model.bounds_m.y, "z": model.bounds_m.z}
    for axis, (lo, hi) in axes.items():
        if not lo < hi:
            problems.append((f"bounds_m.{axis}", f"min must be < max (got [{lo}, {hi}])"))
    if model.bounds_m.z[0] != 0.0:
        problems.append(("bounds_m.z", f"min must be 0 (the ground), got {model.bounds_m.z[0]}"))
    (xlo, xhi), (ylo, yhi) = model.bounds_m.x, model.bounds_m.y
    seen: dict[str, int] = {}
    for i, t in enumerate(model.trunk):
        if not xlo <= t.x_m <= xhi:
            text = f"must lie in bounds_m.x [{xlo}, {xhi}] (got {t.x_m})"
            problems.append((f"trunk[{i}].x_m", text))
        if not ylo <= t.y_m <= yhi:
            text = f"must lie in bounds_m.y [{ylo}, {yhi}] (got {t.y_m})"
            problems.append((f"trunk[{i}].y_m", text))
        if t.name is not None:
            if t.name in seen:
                text = f"must be unique; {t.name!r} is also trunk[{seen[t.name]}]"
                problems.append((f"trunk[{i}].name", text))
            else:
                seen[t.name] = i
    if problems:
        raise ForestFileError(source, problems)

    return Forest(
        bounds_m=Bounds(
            x_m=(float(xlo), float(xhi)),
            y_m=(float(ylo), float(yhi)),
            z_m=(float(model.bounds_m.z[0]), float(model.bounds_m.z[1])),
        ),
        trunks=tuple(
            Trunk(x_m=t.x_m, y_m=t.y_m, radius_m=t.radius_m, height_m=t.height_m, name=t.name)
            for t in model.trunk
        ),
    )


def loads_forest(text: str, source: str = "<string>") -> Forest:
    """Parse and validate a forest from TOML text.

    Args:
        text: The TOML document.
        source: Label for error messages (usually the file path).

    Returns:
        The validated forest (world ENU, m).

    Raises:
        ForestFileError: Not TOML, or not a valid forest; the message names ``source``,
            the field and the allowed values.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ForestFileError(source, [("<toml>", f"not valid TOML: {exc}")]) from None
    return _validate_document(doc, source)


def load_forest(path: str | Path) -> Forest:
    """Read, parse and validate a forest TOML file.

    Args:
        path: The file.

    Returns:
        The validated forest (world ENU, m).

    Raises:
        ForestFileError: The file is not a valid forest (the message names the file).
        OSError: The file cannot be read.
    """
    path = Path(path)
    return loads_forest(path.read_text(encoding="utf-8"), source=str(path))


def _to_document(forest: Forest) -> dict[str, Any]:
    b = forest.bounds_m
    trunks: list[dict[str, Any]] = []
    for t in forest.trunks:
        entry: dict[str, Any] = {
            "x_m": float(t.x_m),
            "y_m": float(t.y_m),
            "radius_m": float(t.radius_m),
            "height_m": float(t.height_m),
        }
        if t.name is not None:
            entry["name"] = t.name
        trunks.append(entry)
    return {
        "bounds_m": {
            "x": [float(b.x_m[0]), float(b.x_m[1])],
            "y": [float(b.y_m[0]), float(b.y_m[1])],
            "z": [float(b.z_m[0]), float(b.z_m[1])],
        },
        "trunk": trunks,
    }


def dump_forest(forest: Forest) -> str:
    """Serialise a forest as TOML text that :func:`loads_forest` reads back equal.

    Args:
        forest: The forest (world ENU, m). It is validated first.

    Returns:
        The TOML document.

    Raises:
        ForestFileError: The forest breaks a rule of the format (source ``"<dump>"``).
    """
    doc = _to_document(forest)
    _validate_document(doc, "<dump>")
    return tomli_w.dumps(doc)


def forest_to_map(forest: Forest) -> dict[str, Any]:
    """The forest as a plain msgpack-able dict for the ``canopy/<vid>/world`` queryable.

    Layout: ``{"schema_version": 1, "bounds_m": {"x": [lo, hi], "y": ..., "z": ...},
    "trunk": [{"x_m", "y_m", "radius_m", "height_m", optional "name"}, ...]}``; world
    ENU, m.
    """
    return {"schema_version": FOREST_MAP_SCHEMA_VERSION, **_to_document(forest)}


def forest_from_map(d: dict[str, Any]) -> Forest:
    """Validate a map payload (see :func:`forest_to_map`) and build the forest.

    Args:
        d: The decoded payload.

    Returns:
        The validated forest.

    Raises:
        ProtocolError: Not a dict, wrong or missing ``schema_version``, or any rule of
            the format broken (the message names the field).
    """
    if not isinstance(d, dict):
        raise ProtocolError(f"forest map: must be a map, got {type(d).__name__}")
    version = d.get("schema_version")
    if version != FOREST_MAP_SCHEMA_VERSION or isinstance(version, bool):
        raise ProtocolError(
            f"forest map: schema_version must be {FOREST_MAP_SCHEMA_VERSION}, got {version!r}"
        )
    body = {k: v for k, v in d.items() if k != "schema_version"}
    try:
        return _validate_document(body, "<forest map>")
    except ForestFileError as exc:
        raise ProtocolError(str(exc)) from None
