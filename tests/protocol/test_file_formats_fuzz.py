"""Property tests: any TOML-ish document either loads or raises its format's own error.

For the mission (``ground_station.mission.loads_mission``), forest
(``protocol.forest.loads_forest``) and flight-conditions (``protocol.conditions.
loads_conditions``) files, hypothesis draws (1) arbitrary text, (2) TOML documents of random
tables, arrays and values over the format's own keys and random ones, and (3) a shipped,
valid file with one value replaced, removed or added; the loader must either return or raise
``MissionFileError`` / ``ForestFileError`` / ``ConditionsFileError`` naming the source —
never another exception. (The search found that a mission's ``forest`` path with a NUL byte
escaped as a bare ValueError; the explicit example keeps it.)
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import tomli_w
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from ground_station.mission import MissionFileError, loads_mission
from protocol.conditions import ConditionsFileError, loads_conditions, preset_path
from protocol.forest import ForestFileError, loads_forest

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "canopy" / "scenarios"

MISSIONS = sorted(p for p in SCENARIOS.glob("*.toml") if "task" in tomllib.loads(p.read_text()))
FORESTS = sorted(p for p in SCENARIOS.glob("*.toml") if "trunk" in tomllib.loads(p.read_text()))
CONDITIONS = [preset_path(name) for name in ("paper", "breeze", "mismatch", "ideal")]


def _keys_of(value: Any, out: set[str]) -> set[str]:
    if isinstance(value, dict):
        for k, v in value.items():
            out.add(k)
            _keys_of(v, out)
    elif isinstance(value, list):
        for v in value:
            _keys_of(v, out)
    return out


def _vocabulary(paths: list[Path], extra: tuple[str, ...] = ()) -> list[str]:
    keys: set[str] = set(extra)
    for path in paths:
        _keys_of(tomllib.loads(path.read_text()), keys)
    return sorted(keys)


SETTINGS = settings(max_examples=int(os.environ.get("CANOPY_FORMAT_EXAMPLES", "150")),
                    deadline=None, suppress_health_check=[HealthCheck.too_slow])
"""150 examples a test in `make test`; ``CANOPY_FORMAT_EXAMPLES=5000`` for a longer search."""

_scalars = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.0, 0.5, 1e-9, 1e9, math.nan, math.inf]),
    st.text(max_size=12),
    st.sampled_from(["", ".", "..", "/", "grove.toml", "nope.toml", "a\x00b", "scan", "t1"]),
    st.booleans(),
)


def _documents(vocabulary: list[str]) -> st.SearchStrategy[dict[str, Any]]:
    keys = st.one_of(st.sampled_from(vocabulary), st.text(min_size=1, max_size=8))
    values = st.recursive(
        _scalars,
        lambda children: st.lists(children, max_size=4)
        | st.dictionaries(keys, children, max_size=4),
        max_leaves=16)
    return st.dictionaries(keys, values, max_size=6)


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path to a value of a parsed TOML document."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) \
        if isinstance(doc, list) else ()
    for key, value in items:
        out.append((*prefix, key))
        out += _paths(value, (*prefix, key))
    return out


@st.composite
def _mutated(draw: st.DrawFn, files: list[Path], vocabulary: list[str]) -> dict[str, Any]:
    """A shipped file with one value replaced, removed, or an entry added."""
    doc = tomllib.loads(draw(st.sampled_from(files)).read_text())
    path = draw(st.sampled_from(_paths(doc)))
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    action = draw(st.sampled_from(["replace", "remove", "add"]))
    value = draw(st.one_of(_scalars, st.lists(_scalars, max_size=4),
                           st.dictionaries(st.sampled_from(vocabulary), _scalars, max_size=3)))
    if action == "replace":
        parent[path[-1]] = value
    elif action == "remove":
        del parent[path[-1]]
    elif isinstance(parent, dict):
        parent[draw(st.sampled_from(vocabulary))] = value
    else:
        parent.append(value)
    return doc


def _toml(doc: dict[str, Any]) -> str | None:
    try:
        return tomli_w.dumps(doc)
    except (TypeError, ValueError):  # a document TOML cannot hold (e.g. a key tomli_w refuses)
        return None


def _check(load: Callable[[str], object], error: type[Exception], text: str | None,
           source: str) -> None:
    if text is None:
        return
    try:
        load(text)
    except error as exc:
        assert source in str(exc)  # the message names the file


MISSION_VOCABULARY = _vocabulary(MISSIONS, ("kind", "trunk", "release", "land", "inflation_m"))
FOREST_VOCABULARY = _vocabulary(FORESTS, ("name",))
CONDITIONS_VOCABULARY = _vocabulary(CONDITIONS, ("wind", "gust", "force_world_n", "std_n",
                                                 "tau_s"))


def _load_mission(text: str) -> object:
    return loads_mission(text, "fuzz.toml", base_dir=SCENARIOS)


def _load_forest(text: str) -> object:
    return loads_forest(text, "fuzz.toml")


def _load_conditions(text: str) -> object:
    return loads_conditions(text, "fuzz", "fuzz.toml")


@SETTINGS
@given(st.text(max_size=300))
def test_that_any_text_is_a_mission_or_a_mission_file_error(text: str) -> None:
    _check(_load_mission, MissionFileError, text, "fuzz.toml")


@SETTINGS
@given(st.one_of(_documents(MISSION_VOCABULARY), _mutated(MISSIONS, MISSION_VOCABULARY)))
@example(dict(tomllib.loads((SCENARIOS / "scan.toml").read_text()), forest="grove\x00.toml"))
def test_that_any_toml_document_is_a_mission_or_a_mission_file_error(
        doc: dict[str, Any]) -> None:
    _check(_load_mission, MissionFileError, _toml(doc), "fuzz.toml")


@SETTINGS
@given(st.text(max_size=300))
def test_that_any_text_is_a_forest_or_a_forest_file_error(text: str) -> None:
    _check(_load_forest, ForestFileError, text, "fuzz.toml")


@SETTINGS
@given(st.one_of(_documents(FOREST_VOCABULARY), _mutated(FORESTS, FOREST_VOCABULARY)))
def test_that_any_toml_document_is_a_forest_or_a_forest_file_error(doc: dict[str, Any]) -> None:
    _check(_load_forest, ForestFileError, _toml(doc), "fuzz.toml")


@SETTINGS
@given(st.text(max_size=300))
def test_that_any_text_is_flight_conditions_or_a_conditions_file_error(text: str) -> None:
    _check(_load_conditions, ConditionsFileError, text, "fuzz.toml")


@SETTINGS
@given(st.one_of(_documents(CONDITIONS_VOCABULARY),
                 _mutated(CONDITIONS, CONDITIONS_VOCABULARY)))
def test_that_any_toml_document_is_flight_conditions_or_a_conditions_file_error(
        doc: dict[str, Any]) -> None:
    _check(_load_conditions, ConditionsFileError, _toml(doc), "fuzz.toml")


def test_that_the_shipped_files_the_mutations_start_from_are_valid() -> None:
    assert MISSIONS and FORESTS
    for path in MISSIONS:
        loads_mission(path.read_text(), str(path), base_dir=SCENARIOS)
    for path in FORESTS:
        loads_forest(path.read_text(), str(path))
    for path in CONDITIONS:
        loads_conditions(path.read_text(), path.stem, str(path))
