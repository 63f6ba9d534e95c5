"""benchmarks/bench_lockstep_turns.py times the two turns of a vehicle that really hovers."""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType

import pytest


@pytest.mark.parametrize("controller", ["rl", "pid"])
def test_that_every_part_of_both_turns_is_timed_while_the_vehicle_flies(
        controller: str, benchmark_script: Callable[[str], ModuleType]) -> None:
    turns = benchmark_script("bench_lockstep_turns")
    parts, height_m = turns.measure(200, controller)
    assert set(parts) == set(turns.PARTS)
    for part, stats in parts.items():
        assert 0 < stats["median_us"] < 1e5, part
    assert height_m == pytest.approx(1.0, abs=0.05)  # taken off and hovering at 1 m
