"""The dependency rule of ARCHITECTURE.md, checked on the source."""

from __future__ import annotations

import ast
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
