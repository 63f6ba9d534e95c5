"""Tests for the rejection-sampling forest generator (ground_station.forest_gen)."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from ground_station.forest_gen import generate_forest, paper_forest
from protocol.forest import Forest, dump_forest, loads_forest


def _pair_distances(forest: Forest) -> np.ndarray:
    xy = np.array([(t.x_m, t.y_m) for t in forest.trunks])
    d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    return d[np.triu_indices(len(xy), k=1)]


def test_that_the_paper_forest_reaches_200_trunks_with_1m_spacing() -> None:
    sut = paper_forest(0)

    assert len(sut.trunks) == 200
    assert _pair_distances(sut).min() >= 1.0
    radii = np.array([t.radius_m for t in sut.trunks])
    assert radii.min() >= 0.15
    assert radii.max() <= 0.25
    assert {t.height_m for t in sut.trunks} == {2.0}
    assert sut.bounds_m.x_m == (0.0, 20.0)
    assert sut.bounds_m.y_m == (0.0, 20.0)


def test_that_the_same_seed_gives_the_same_forest_and_another_seed_does_not() -> None:
    a = generate_forest(7, 50, 10.0, (0.1, 0.2), 1.0)
    b = generate_forest(7, 50, 10.0, (0.1, 0.2), 1.0)
    c = generate_forest(8, 50, 10.0, (0.1, 0.2), 1.0)

    assert a == b
    assert a != c


def test_that_an_unreachable_count_saturates_and_reports_the_achieved_count(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # 200 trunks at 2 m spacing do not fit in 20 x 20 m (planning.md: about 75).
    with caplog.at_level(logging.WARNING, logger="ground_station.forest_gen"):
        sut = generate_forest(0, 200, 20.0, (0.15, 0.25), 2.0, max_draws=20_000)

    assert 55 <= len(sut.trunks) < 100
    assert _pair_distances(sut).min() >= 2.0
    assert f"placed {len(sut.trunks)} of 200" in caplog.text


def test_that_per_trunk_spacing_honours_the_larger_of_each_pair() -> None:
    sut = generate_forest(3, 300, 20.0, (0.15, 0.25), 1.0, max_spacing_m=2.0, max_draws=20_000)

    assert 100 <= len(sut.trunks) < 200  # planning.md: about 140 at saturation
    assert _pair_distances(sut).min() >= 1.0
    # With U[1, 2] spacing, pairs well below 2 m exist (a fixed 2 m rule would forbid them).
    assert (_pair_distances(sut) < 1.5).any()


def test_that_keep_clear_discs_stay_free_of_trunk_surfaces() -> None:
    clear = [(0.5, 0.5), (10.0, 10.0)]
    sut = generate_forest(1, 250, 20.0, (0.15, 0.25), 1.0, clear_xy_m=clear, clear_radius_m=1.5)

    for t in sut.trunks:
        for cx, cy in clear:
            assert math.hypot(t.x_m - cx, t.y_m - cy) - t.radius_m >= 1.5


def test_that_generated_forests_pass_file_validation_round_trip() -> None:
    sut = generate_forest(5, 40, (12.0, 6.0), (0.1, 0.3), 0.8, height_m=3.5, z_max_m=4.0)

    assert loads_forest(dump_forest(sut)) == sut
    assert all(0 <= t.x_m <= 12 and 0 <= t.y_m <= 6 for t in sut.trunks)


def test_that_trunk_discs_never_overlap_even_with_zero_spacing() -> None:
    sut = generate_forest(2, 400, 10.0, (0.2, 0.4), 0.0, max_draws=5_000)
    xy = np.array([(t.x_m, t.y_m) for t in sut.trunks])
    r = np.array([t.radius_m for t in sut.trunks])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) - (r[:, None] + r[None])
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 0.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"count": -1},
        {"size_m": 0.0},
        {"radius_range_m": (0.3, 0.2)},
        {"radius_range_m": (0.0, 0.2)},
        {"min_spacing_m": 2.0, "max_spacing_m": 1.0},
        {"height_m": 0.0},
    ],
)
def test_that_bad_arguments_raise_value_error(kwargs: dict[str, object]) -> None:
    args: dict[str, object] = {
        "seed": 0, "count": 10, "size_m": 10.0, "radius_range_m": (0.1, 0.2), "min_spacing_m": 1.0
    }
    args.update(kwargs)
    with pytest.raises(ValueError):
        generate_forest(**args)  # type: ignore[arg-type]
