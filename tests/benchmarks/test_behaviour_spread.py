"""benchmarks/behaviour_spread.py: the two-run band rule and its placebo table."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest


def _bench(root: Path, rmse: float, nested: bool = False) -> Path:
    folder = root / ("ideal/forest-rl-s0" if nested else "forest-rl")
    folder.mkdir(parents=True)
    (folder / "report.json").write_text(json.dumps(
        {"completed": True, "collisions": 0, "pos_err_rmse_m": rmse,
         "view_pose_err_m": [0.01, None, 0.03], "failure": None}))
    return root


def test_that_a_value_is_inside_within_one_spread_of_the_pair_and_outside_beyond(
        tmp_path: Path, benchmark_script: Callable[[str], ModuleType]) -> None:
    sut = benchmark_script("behaviour_spread")
    a = {("forest", "rl", "x"): 1.0}
    b = {("forest", "rl", "x"): 1.2}

    assert sut.outside(a, b, {("forest", "rl", "x"): 1.4}) == (1, [])  # max + spread
    assert sut.outside(a, b, {("forest", "rl", "x"): 0.8}) == (1, [])  # min − spread
    assert sut.outside(a, b, {("forest", "rl", "x"): 1.41})[1] == [("forest", "rl", "x")]


def test_that_the_table_reads_both_bench_layouts_and_scores_the_placebo(
        tmp_path: Path, benchmark_script: Callable[[str], ModuleType]) -> None:
    sut = benchmark_script("behaviour_spread")
    before = [_bench(tmp_path / f"b{i}", v) for i, v in enumerate((0.10, 0.11, 0.50))]
    after = [_bench(tmp_path / "a1", 0.105, nested=True)]

    assert sut.values(after[0])[("forest", "rl", "view_pose_err_m")] == pytest.approx(0.03)
    table = sut.report(before, after)

    # before3 (0.50) is outside the band of (0.10, 0.11); after1 (0.105) is inside it
    assert "| before1, before2 | before3 | 4 | 1 (25 %) |" in table
    assert "| before1, before2 | after1 | 4 | 0 (0 %) |" in table
    assert "| pos_err_rmse_m | 1 |" not in table  # one cell is no spread of shifts


def test_that_the_command_refuses_a_single_before_run(
        tmp_path: Path, benchmark_script: Callable[[str], ModuleType]) -> None:
    sut = benchmark_script("behaviour_spread")
    with pytest.raises(SystemExit):
        sut.main(["--before", str(tmp_path), "--after", str(tmp_path)])
