"""Start-up imports: a process loads torch, OMPL or pyarrow only where it uses them."""

from __future__ import annotations

import subprocess
import sys

import pytest

_HEAVY = ("torch", "ompl", "pyarrow")

_SCRIPT = """
import importlib, sys
importlib.import_module(sys.argv[1])
if sys.argv[1] == "canopy.fly":
    from canopy.fly import policy_info
    assert policy_info("rl") is not None  # the report names the flying policy
print(" ".join(sorted(m for m in {heavy!r} if m in sys.modules)))
"""


@pytest.mark.parametrize(
    ("module", "allowed"),
    [
        ("ground_station.__main__", ()),  # OMPL once a mission is planned (its worker)
        ("onboard.__main__", ()),  # torch once the RL controller is built
        ("sim_bridge.__main__", ()),
        ("canopy.cli", ()),
        ("canopy.fly", ("pyarrow",)),  # the flight log's metrics
        ("canopy.recorder", ("pyarrow",)),  # it writes Parquet
        ("canopy.ros2_bridge", ()),
        ("canopy.foxglove_bridge", ()),
    ],
)
def test_that_a_process_imports_no_heavy_library_it_does_not_use(
        module: str, allowed: tuple[str, ...]) -> None:
    command = [sys.executable, "-c", _SCRIPT.format(heavy=_HEAVY), module]
    out = subprocess.run(command, capture_output=True, text=True, timeout=120, check=True)

    loaded = set(out.stdout.split())

    assert loaded <= set(allowed), out.stdout
