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


def test_that_bench_flies_every_run_with_the_policy_it_is_given(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import canopy.fly

    flown: list[tuple[str, str, str | None]] = []

    def fake_fly(target: str, *, controller: str, out_dir: Path, conditions: str,
                 policy: str | None = None, **_options: object) -> int:
        flown.append((target, controller, policy))
        out_dir.mkdir(parents=True)
        (out_dir / "report.json").write_text(json.dumps({
            "scenario": target, "controller": controller, "completed": True, "collisions": 0,
            "fallback_engaged": False, "conditions": {"name": conditions},
            "policy": {"file": f"{policy}.pt"}}))
        return 0

    monkeypatch.setattr(canopy.fly, "fly", fake_fly)
    code = main(["bench", "--scenarios", "circle", "--controllers", "rl", "--seeds", "2",
                 "--policy", "paper_hover", "--out", str(tmp_path)])
    assert code == 0
    assert flown == [("circle", "rl", "paper_hover")] * 2
    runs = json.loads((tmp_path / "bench.json").read_text())["runs"]
    assert [r["policy"]["file"] for r in runs] == ["paper_hover.pt"] * 2
