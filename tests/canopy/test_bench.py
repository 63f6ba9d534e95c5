"""``canopy bench controllers``: the table and controllers.json (their shape, not timings)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from canopy.bench import CONTROLLER_PARTS, median_call_us
from canopy.cli import main


def test_that_bench_controllers_prints_and_writes_every_part(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["bench", "controllers", "--calls", "30", "--out", str(tmp_path)])

    out = capsys.readouterr().out
    report = json.loads((tmp_path / "controllers.json").read_text())
    assert code == 0
    for _key, label in CONTROLLER_PARTS:
        assert label in out
    assert report["statistic"] == "median" and report["unit"] == "us"
    assert report["calls"] == 30 and report["policy"] == "paper_track"
    assert list(report["results"]) == [key for key, _label in CONTROLLER_PARTS]
    assert all(math.isfinite(v) and v > 0.0 for v in report["results"].values())


def test_that_a_median_call_times_whole_blocks_after_a_warm_up_block() -> None:
    calls: list[int] = []

    sut = median_call_us(lambda: calls.append(1), calls=25, block=10)

    assert len(calls) == 10 + 20  # one warm-up block, then two whole blocks
    assert sut > 0.0


def test_that_bench_controllers_refuses_a_non_positive_count() -> None:
    assert main(["bench", "controllers", "--calls", "0"]) == 2
