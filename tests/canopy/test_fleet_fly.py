"""A fleet flight's own metrics (pure) and what ``canopy fly`` refuses of a fleet mission."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pytest

from canopy.fly import fly
from canopy.metrics import fleet_separation_m, reference_span_s


def _truth(steps: list[int], xs: list[float], y_m: float | list[float]) -> pa.Table:
    ys = y_m if isinstance(y_m, list) else [y_m] * len(steps)
    return pa.table({"step_id": steps, "t_sim_s": [s * 0.002 for s in steps], "x_m": xs,
                     "y_m": ys, "z_m": [1.0] * len(steps)})


def test_that_the_separation_is_the_least_distance_on_the_common_steps() -> None:
    # cf1 along x, cf2 at y = 1 coming back along x: closest (1.0 m) at step 3, where both are
    # at x = 3. Step 5 is only in cf2's log (cf1's recorder lost it): there cf2 would be 0.1 m
    # from cf1's last position, but a step one vehicle lacks is not compared.
    a = _truth([1, 2, 3, 4], [1.0, 2.0, 3.0, 4.0], 0.0)
    b = _truth([1, 2, 3, 4, 5], [5.0, 4.0, 3.0, 2.0, 4.0], [1.0, 1.0, 1.0, 1.0, 0.1])
    assert fleet_separation_m([a, b]) == pytest.approx(1.0)
    c = _truth([2, 3], [2.0, 2.5], 0.3)  # a third vehicle: 0.3 m from cf1 at step 2
    assert fleet_separation_m([a, b, c]) == pytest.approx(0.3)


def test_that_a_separation_needs_two_vehicles_with_common_steps() -> None:
    a = _truth([1, 2], [0.0, 1.0], 0.0)
    assert fleet_separation_m([a]) is None
    assert fleet_separation_m([a, _truth([7, 8], [0.0, 1.0], 1.0)]) is None
    assert fleet_separation_m([a, pa.table({})]) is None


def test_that_the_reference_span_is_its_first_and_last_sim_time() -> None:
    assert reference_span_s(pa.table({"t_sim_s": [3.0, 1.5, 9.25]})) == (1.5, 9.25)
    assert reference_span_s(pa.table({})) is None


@pytest.mark.parametrize(("options", "message"), [
    ({"via": "mission"}, "flown offboard only"),
])
def test_that_canopy_fly_refuses_what_a_fleet_cannot_fly(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], options: dict[str, object],
        message: str) -> None:
    code = fly("fleet-gap", out_dir=tmp_path / "run", show=False, **options)  # type: ignore[arg-type]
    assert code == 2
    err = capsys.readouterr().err
    assert "a fleet mission (2 vehicles)" in err and message in err
    assert not (tmp_path / "run").exists()  # nothing started
