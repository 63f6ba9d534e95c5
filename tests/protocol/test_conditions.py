"""Flight-conditions files: the presets, the format and every refusal."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.airframe import CRAZYFLIE_21
from protocol.conditions import (
    PRESETS,
    ConditionsFileError,
    load_conditions,
    loads_conditions,
)


def test_that_the_presets_carry_the_documented_values() -> None:
    ideal, paper, breeze, mismatch = (load_conditions(n) for n in PRESETS)
    assert not ideal.noise.enabled and not ideal.wind.enabled and ideal.airframe.nominal
    assert (paper.noise.pos_m, paper.noise.vel_m_s, paper.noise.quat,
            paper.noise.omega_rad_s) == (1e-3, 1e-3, 2e-3, 2e-3)
    assert not paper.wind.enabled and paper.airframe.nominal
    assert breeze.noise == paper.noise
    assert breeze.wind.force_world_n == (0.010, 0.0, 0.0)
    assert (breeze.wind.gust_std_n, breeze.wind.gust_tau_s) == (0.005, 2.0)
    assert mismatch.noise == paper.noise and not mismatch.wind.enabled
    a = mismatch.airframe
    assert (a.mass_scale, a.kf_scale, a.km_scale, a.motor_tau_scale) == (1.03, 0.97, 1.0, 1.10)
    # ~3 % of the weight, as documented
    assert breeze.wind.force_world_n[0] / CRAZYFLIE_21.weight_n == pytest.approx(0.031, abs=2e-3)


def test_that_a_user_file_is_named_by_its_stem_and_missing_tables_mean_none(
        tmp_path: Path) -> None:
    path = tmp_path / "windy.toml"
    path.write_text("[wind]\nforce_world_n = [0.0, 0.02, 0]\n")
    sut = load_conditions(path)
    assert sut.name == "windy"
    assert sut.wind.force_world_n == (0.0, 0.02, 0.0) and sut.wind.gust_std_n == 0.0
    assert not sut.noise.enabled and sut.airframe.nominal
    assert sut.to_dict()["wind"]["force_world_n"] == [0.0, 0.02, 0.0]


@pytest.mark.parametrize(("text", "field", "allowed"), [
    ("[noise]\npos_m = -1e-3\n", "noise.pos_m", "[0.0, 0.5]"),
    ("[noise]\nquat = 0.5\n", "noise.quat", "[0.0, 0.2]"),
    ("[noise]\nvel_m_s = 'a'\n", "noise.vel_m_s", "finite number"),
    ("[noise]\nomega_rad_s = nan\n", "noise.omega_rad_s", "finite number"),
    ("[noise]\nsigma = 1\n", "noise.sigma", "allowed keys here: pos_m"),
    ("[wind]\nforce_world_n = [1.0, 0, 0]\n", "wind.force_world_n.x", "[-0.2, 0.2]"),
    ("[wind]\nforce_world_n = [0.0, 0]\n", "wind.force_world_n", "three numbers"),
    ("[gust]\ntau_s = 0\n", "gust.tau_s", "[0.01, 60.0]"),
    ("[gust]\nstd_n = 1.0\n", "gust.std_n", "[0.0, 0.1]"),
    ("[airframe]\nmass_scale = 3.0\n", "airframe.mass_scale", "[0.5, 2.0]"),
    ("[airframe]\ninertia_scale = 1.0\n", "airframe.inertia_scale", "mass_scale"),
    ("[storm]\nx = 1\n", "storm", "allowed keys here: description, noise"),
    ("noise = 3\n", "noise", "must be a table"),
    ("[noise\n", "<toml>", "not valid TOML"),
])
def test_that_a_bad_file_names_the_file_the_field_and_the_allowed_values(
        tmp_path: Path, text: str, field: str, allowed: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConditionsFileError) as err:
        load_conditions(path)
    message = str(err.value)
    assert str(path) in message
    assert field in message
    assert allowed in message


def test_that_an_unknown_name_or_a_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConditionsFileError, match="not a preset"):
        load_conditions("gale")
    with pytest.raises(ConditionsFileError, match="cannot be read"):
        load_conditions(tmp_path / "missing.toml")


def test_that_loads_accepts_an_empty_document_as_ideal() -> None:
    sut = loads_conditions("", "empty")
    assert not sut.noise.enabled and not sut.wind.enabled and sut.airframe.nominal
