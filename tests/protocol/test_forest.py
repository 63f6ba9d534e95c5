"""Tests for the forest map format (protocol.forest)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import pytest

from protocol.errors import ProtocolError
from protocol.forest import (
    Bounds,
    Forest,
    ForestFileError,
    Trunk,
    dump_forest,
    forest_from_map,
    forest_to_map,
    load_forest,
    loads_forest,
)

GOOD = """
bounds_m = { x = [0.0, 20.0], y = [-5, 5], z = [0, 3.0] }

[[trunk]]
x_m = 1.0
y_m = 2.0
radius_m = 0.2
height_m = 2.0
name = "oak"

[[trunk]]
x_m = 3
y_m = -4.5
radius_m = 0.15
height_m = 2.5
"""


_BOUNDS = "{ x = [0.0, 20.0], y = [0.0, 20.0], z = [0.0, 3.0] }"


def _doc(trunks: list[str], bounds: str = _BOUNDS) -> str:
    body = "\n".join(f"[[trunk]]\n{t}\n" for t in trunks)
    return f"bounds_m = {bounds}\n\n{body}"


def _trunk(**overrides: object) -> str:
    fields: dict[str, object] = {"x_m": 1.0, "y_m": 1.0, "radius_m": 0.2, "height_m": 2.0}
    fields.update(overrides)
    return "\n".join(f"{k} = {v}" for k, v in fields.items() if v is not None)


def test_that_a_good_file_loads_with_ints_as_floats_and_optional_names() -> None:
    # Fixture / Test
    sut = loads_forest(GOOD, source="good.toml")
    # Assert
    assert sut.bounds_m == Bounds(x_m=(0.0, 20.0), y_m=(-5.0, 5.0), z_m=(0.0, 3.0))
    assert sut.trunks == (
        Trunk(x_m=1.0, y_m=2.0, radius_m=0.2, height_m=2.0, name="oak"),
        Trunk(x_m=3.0, y_m=-4.5, radius_m=0.15, height_m=2.5, name=None),
    )
    assert isinstance(sut.trunks[1].x_m, float)


def test_that_load_forest_reads_a_file_and_names_it_in_errors(tmp_path: Path) -> None:
    good = tmp_path / "forest.toml"
    good.write_text(GOOD, encoding="utf-8")
    bad = tmp_path / "bad.toml"
    bad.write_text(_doc([_trunk(radius_m=-1.0)]), encoding="utf-8")

    assert len(load_forest(good).trunks) == 2
    with pytest.raises(ForestFileError) as info:
        load_forest(bad)
    assert str(bad) in str(info.value)
    assert info.value.source == str(bad)


def test_that_trunk_by_id_accepts_a_name_or_a_zero_based_index() -> None:
    sut = loads_forest(GOOD)

    assert sut.trunk_by_id("oak") is sut.trunks[0]
    assert sut.trunk_by_id(1) is sut.trunks[1]
    with pytest.raises(KeyError, match=r"allowed indices are 0\.\.1"):
        sut.trunk_by_id(2)
    with pytest.raises(KeyError, match="no trunk named 'elm'"):
        sut.trunk_by_id("elm")
    with pytest.raises(KeyError):
        sut.trunk_by_id(True)


def test_that_an_empty_forest_is_allowed() -> None:
    sut = loads_forest("bounds_m = { x = [0, 1], y = [0, 1], z = [0, 1] }\n")
    assert sut.trunks == ()


@pytest.mark.parametrize(
    ("text", "field", "fragment"),
    [
        (_doc([_trunk(radius_m=-0.1)]), "trunk[0].radius_m", "must be > 0"),
        (_doc([_trunk(), _trunk(), _trunk(), _trunk(radius_m=0)]), "trunk[3].radius_m", "> 0"),
        (_doc([_trunk(height_m=0.0)]), "trunk[0].height_m", "must be > 0"),
        (_doc([_trunk(x_m="nan")]), "trunk[0].x_m", "finite"),
        (_doc([_trunk(y_m="inf")]), "trunk[0].y_m", "finite"),
        (_doc([_trunk(x_m='"3"')]), "trunk[0].x_m", "must be a number"),
        (_doc([_trunk(x_m="true")]), "trunk[0].x_m", "must be a number"),
        (_doc([_trunk(radius_m=None)]), "trunk[0].radius_m", "missing"),
        (_doc([_trunk(x_m=25.0)]), "trunk[0].x_m", "bounds_m.x [0.0, 20.0]"),
        (_doc([_trunk(y_m=-0.5)]), "trunk[0].y_m", "bounds_m.y [0.0, 20.0]"),
        (_doc([_trunk(colour='"green"')]), "trunk[0].colour", "allowed keys here: x_m, y_m"),
        (_doc([_trunk(name='""')]), "trunk[0].name", "non-empty"),
        (_doc([_trunk(name="7")]), "trunk[0].name", "string"),
        (
            _doc([_trunk(name='"a"'), _trunk(name='"b"'), _trunk(name='"a"')]),
            "trunk[2].name",
            "'a' is also trunk[0]",
        ),
        (_doc([], bounds="{ x = [5, 1], y = [0, 1], z = [0, 1] }"), "bounds_m.x", "min must be <"),
        (_doc([], bounds="{ x = [0, 1], y = [0, 0], z = [0, 1] }"), "bounds_m.y", "min must be <"),
        (_doc([], bounds="{ x = [0, 1], y = [0, 1], z = [0.5, 1] }"), "bounds_m.z", "must be 0"),
        (_doc([], bounds="{ x = [0, 1, 2], y = [0, 1], z = [0, 1] }"), "bounds_m.x", "[min, max]"),
        (_doc([], bounds="{ x = [0, 1], y = [0, 1] }"), "bounds_m.z", "missing"),
        (_doc([], bounds="{ x = [0, 1], y = [0, 1], z = [0, 1], w = [0, 1] }"), "bounds_m.w",
         "allowed keys here: x, y, z"),
        ("trunk = []\n", "bounds_m", "missing"),
        ("bounds_m = { x = [0, 1], y = [0, 1], z = [0, 1] }\ntrees = 3\n", "trees",
         "allowed keys here: bounds_m, trunk"),
        ("bounds_m = { x = [0, 1], y = [0, 1], z = [0, 1] }\ntrunk = 3\n", "trunk",
         "array of [[trunk]] tables"),
        ("bounds_m = [1, 2]\n", "bounds_m", "table"),
        ("bounds_m = { x = [0, 1]\n", "<toml>", "not valid TOML"),
    ],
)
def test_that_each_bad_file_case_names_file_field_and_allowed_values(
    text: str, field: str, fragment: str
) -> None:
    # Test
    with pytest.raises(ForestFileError) as info:
        loads_forest(text, source="my_forest.toml")
    # Assert
    message = str(info.value)
    assert "my_forest.toml" in message
    assert info.value.field == field
    assert f"{field}: " in message
    assert fragment in message


def test_that_every_problem_is_reported_not_only_the_first() -> None:
    text = _doc([_trunk(radius_m=-1), _trunk(height_m=-1)])
    with pytest.raises(ForestFileError) as info:
        loads_forest(text)
    fields = [p.split(":")[0] for p in info.value.problems]
    assert fields == ["trunk[0].radius_m", "trunk[1].height_m"]


def test_that_dump_then_load_gives_the_same_forest() -> None:
    # Fixture
    sut = Forest(
        bounds_m=Bounds(x_m=(-1.5, 20.0), y_m=(0.0, 7.25), z_m=(0.0, 3.0)),
        trunks=(
            Trunk(x_m=0.1 + 0.2, y_m=math.pi, radius_m=0.15, height_m=2.0, name="a b \"c\""),
            Trunk(x_m=-1.5, y_m=7.25, radius_m=1e-3, height_m=10.0),
        ),
    )
    # Test
    text = dump_forest(sut)
    # Assert
    assert loads_forest(text) == sut


def test_that_dump_refuses_an_invalid_forest() -> None:
    bad = Forest(
        bounds_m=Bounds(x_m=(0.0, 1.0), y_m=(0.0, 1.0), z_m=(0.0, 1.0)),
        trunks=(Trunk(x_m=0.5, y_m=0.5, radius_m=-0.2, height_m=1.0),),
    )
    with pytest.raises(ForestFileError, match=r"trunk\[0\]\.radius_m"):
        dump_forest(bad)


def test_that_the_map_round_trips_through_msgpack() -> None:
    sut = loads_forest(GOOD)
    payload = msgpack.packb(forest_to_map(sut))
    assert forest_from_map(msgpack.unpackb(payload)) == sut


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda d: d.pop("schema_version"), "schema_version"),
        (lambda d: d.update(schema_version=2), "schema_version must be 1"),
        (lambda d: d["trunk"][1].update(radius_m=0.0), "trunk[1].radius_m"),
        (lambda d: d["trunk"][0].update(height_m=float("nan")), "trunk[0].height_m"),
        (lambda d: d["bounds_m"].update(z=[1.0, 2.0]), "bounds_m.z"),
        (lambda d: d.update(extra=1), "extra"),
    ],
)
def test_that_a_bad_map_raises_protocol_error_naming_the_field(
    mutate: Callable[[dict[str, Any]], object], fragment: str
) -> None:
    d = forest_to_map(loads_forest(GOOD))
    mutate(d)
    with pytest.raises(ProtocolError) as info:
        forest_from_map(d)
    assert fragment in str(info.value)


def test_that_a_non_dict_map_raises_protocol_error() -> None:
    with pytest.raises(ProtocolError, match="must be a map"):
        forest_from_map([1, 2])  # type: ignore[arg-type]
