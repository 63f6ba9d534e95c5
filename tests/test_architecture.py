"""The dependency rule of ARCHITECTURE.md, checked on the source."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = {"protocol", "sim_bridge", "onboard", "ground_station", "canopy", "training"}

# package -> the project modules it may import (a prefix match on the dotted name).
ALLOWED = {
    "protocol": ("protocol",),
    # Process packages import only the contract and themselves (the airframe is in protocol).
    "sim_bridge": ("protocol", "sim_bridge"),
    "onboard": ("protocol", "onboard"),
    "ground_station": ("protocol", "ground_station"),
    # training uses the pure cores only, never a process shell.
    "training": ("protocol", "training", "onboard.observation", "onboard.action",
                 "onboard.policy", "onboard.controllers", "sim_bridge.params",
                 "sim_bridge.physics"),
}


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return [n for n in names if n.split(".")[0] in PROJECT]


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py")) if (ROOT / package).exists() else []


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_that_each_package_imports_only_what_the_dependency_rule_allows(package: str) -> None:
    allowed = ALLOWED[package]
    bad = []
    for path in _files(package):
        for name in _imports(path):
            if not any(name == a or name.startswith(a + ".") for a in allowed):
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert bad == []


def test_that_only_the_parameter_module_holds_the_vehicle_numbers() -> None:
    needles = ("0.033", "3.16e-10", "7.94e-12", "39.73e-3", "0.03973")
    offenders = []
    for package in ("protocol", "sim_bridge", "onboard", "ground_station", "canopy", "training"):
        for path in _files(package):
            if path.name == "airframe.py" and path.parent.name == "protocol":
                continue
            text = path.read_text()
            offenders += [f"{path.relative_to(ROOT)}: {n}" for n in needles if n in text]
    assert offenders == []


# ---------------------------------------------------------------- one home for each concept
# Each concept below has exactly one home; a second definition anywhere else in the
# production packages fails this test. The checks read the source as text (whitespace
# removed) or as an AST: simple, and each pattern is tested against a known copy below.

PRODUCTION = ("protocol", "sim_bridge", "onboard", "ground_station", "training", "canopy")

_QUAT_PRODUCT = re.compile(r"(\w+)w\*(\w+)x\+\1x\*\2w")  # the first Hamilton component
_YAW_FROM_QUAT = re.compile(
    r"atan2\(2(\.0)?\*\(\w*w\w*\*\w*z\w*\+\w*x\w*\*\w*y\w*\),1(\.0)?-2(\.0)?\*\(")
_ANGLE_WRAP = re.compile(  # (a + π) % 2π − π, (a + 180) % 360 − 180, remainder(a, 2π), ceil
    r"%\(2(\.0)?\*(math|np|numpy)\.pi\)-(math|np|numpy)\.pi|%360(\.0)?-180"
    r"|remainder\([^)]*2(\.0)?\*(math|np)\.pi|ceil\(\(\w+-(math|np)\.pi\)/")
_PX4_MODE = re.compile(r"[A-Za-z_]\w*\)?<<(16|24)\b|>>(16|24)\)&0x[Ff][Ff]")
_FLAT_EARTH = re.compile(r"6378137|6\.378137e6")  # the earth radius of lat/lon <-> metres

CONCEPT_HOMES = {
    "quaternion product": (_QUAT_PRODUCT, "protocol/frames.py"),
    "yaw from quaternion": (_YAW_FROM_QUAT, "protocol/frames.py"),
    "angle wrap": (_ANGLE_WRAP, "protocol/frames.py"),
    "PX4 custom-mode encoding": (_PX4_MODE, "protocol/px4.py"),
    "flat-earth geodetic conversion": (_FLAT_EARTH, "protocol/geodetic.py"),
}


def _squeezed(path: Path) -> list[tuple[int, str]]:
    """(line number, line without whitespace) of every non-comment line."""
    out = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        code = line.split("#", 1)[0]
        out.append((i, re.sub(r"\s+", "", code)))
    return out


def _concept_offenders(pattern: re.Pattern[str], home: str) -> list[str]:
    offenders = []
    for package in PRODUCTION:
        for path in _files(package):
            rel = path.relative_to(ROOT).as_posix()
            if rel == home:
                continue
            offenders += [f"{rel}:{i}" for i, code in _squeezed(path) if pattern.search(code)]
    return offenders


@pytest.mark.parametrize("concept", sorted(CONCEPT_HOMES))
def test_that_each_concept_is_defined_only_in_its_home(concept: str) -> None:
    pattern, home = CONCEPT_HOMES[concept]
    assert (ROOT / home).exists(), f"the home of the {concept}, {home}, is missing"
    assert _concept_offenders(pattern, home) == [], f"a second {concept} outside {home}"


@pytest.mark.parametrize(("concept", "copy"), [
    ("quaternion product", "ew = tw * qw - tx * qx\nex = tw * qx + tx * qw + ty * qz - tz * qy"),
    ("yaw from quaternion",
     "return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))"),
    ("angle wrap", "return (a + np.pi) % (2 * np.pi) - np.pi"),
    ("angle wrap", "return (np.asarray(angle_deg) + 180.0) % 360.0 - 180.0"),
    ("angle wrap", "abs(math.remainder(yaw - b, 2 * math.pi))"),
    ("PX4 custom-mode encoding", "main, sub = (mode >> 16) & 0xFF, (mode >> 24) & 0xFF"),
    ("PX4 custom-mode encoding", "return (main << 16) | (sub << 24)"),
    ("flat-earth geodetic conversion", "north = math.radians(lat - lat0) * 6378137.0"),
])
def test_that_the_concept_checks_catch_a_known_copy(concept: str, copy: str) -> None:
    pattern, _ = CONCEPT_HOMES[concept]
    assert any(pattern.search(re.sub(r"\s+", "", line)) for line in copy.splitlines())


def _mav_cmd_ids() -> set[int]:
    from pymavlink.dialects.v20 import common

    return {v for k, v in vars(common).items() if k.startswith("MAV_CMD_") and isinstance(v, int)
            and not k.endswith("_ENUM_END")}


def _bare_command_ids(tree: ast.AST, ids: set[int]) -> list[int]:
    """Line numbers where a MAV_CMD id is written as a number next to a command/ack name."""
    def commandish(node: ast.AST) -> bool:
        text = ast.unparse(node).lower()
        return "command" in text or "cmd" in text or "ack" in text

    def number(node: ast.AST) -> bool:
        return (isinstance(node, ast.Constant) and type(node.value) is int
                and node.value in ids)

    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            if any(number(s) for s in sides) and any(commandish(s) for s in sides):
                lines.append(node.lineno)
        elif isinstance(node, ast.Call) and commandish(node.func):
            if any(number(a) for a in node.args):
                lines.append(node.lineno)
        elif isinstance(node, ast.Dict) and any(k is not None and number(k) for k in node.keys):
            if len(node.keys) > 1:
                lines.append(node.lineno)
        elif isinstance(node, ast.Assign) and number(node.value):
            names = [t.id for t in node.targets if isinstance(t, ast.Name)]
            if any(n.startswith(("MAV_CMD", "CMD_")) for n in names):
                lines.append(node.lineno)
    return lines


def test_that_mavlink_command_ids_are_named_only_in_the_px4_profile() -> None:
    ids = _mav_cmd_ids()
    offenders = []
    for package in PRODUCTION:
        for path in _files(package):
            rel = path.relative_to(ROOT).as_posix()
            if rel == "protocol/px4.py":
                continue
            tree = ast.parse(path.read_text(), filename=rel)
            offenders += [f"{rel}:{n}" for n in _bare_command_ids(tree, ids)]
    assert offenders == []


def test_that_the_command_id_check_catches_a_bare_id() -> None:
    ids = _mav_cmd_ids()
    for copy in ("ack = self.client.acks.get(400)", "if msg.command == 22: pass",
                 "MAV_CMD_TAKEOFF = 22", "handlers = {400: arm, 22: takeoff}"):
        assert _bare_command_ids(ast.parse(copy), ids), copy
    assert not _bare_command_ids(ast.parse("x = values.get(400)"), ids)
