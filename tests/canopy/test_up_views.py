"""``canopy up --ros2 [--ros-domain N] --foxglove [PORT]``: the optional view processes."""

from __future__ import annotations

import argparse
import sys

import pytest

from canopy.cli import build_parser, main, up_config
from canopy.supervisor import StackConfig, Supervisor
from protocol.process import add_common_arguments, add_view_vehicles_argument, view_vehicle_ids


def _config(*flags: str) -> StackConfig:
    return up_config(build_parser().parse_args(["up", *flags]))


def test_that_the_views_are_off_unless_asked() -> None:
    config = _config()

    assert config.processes == ("sim_bridge", "onboard", "ground_station")


def test_that_ros2_runs_the_bridge_in_domain_0_or_the_one_given() -> None:
    default, other = _config("--ros2"), _config("--ros2", "--ros-domain", "7")

    assert "canopy.ros2_bridge" in default.processes
    assert default.child_argv("canopy.ros2_bridge")[:3] == \
        [sys.executable, "-m", "canopy.ros2_bridge"]
    assert default.child_argv("canopy.ros2_bridge")[-2:] == ["--ros-domain", "0"]
    assert other.child_argv("canopy.ros2_bridge")[-2:] == ["--ros-domain", "7"]


def test_that_foxglove_serves_on_8765_or_the_port_given() -> None:
    default, other = _config("--foxglove"), _config("--foxglove", "9100", "--record", "log")

    assert default.child_argv("canopy.foxglove_bridge")[-2:] == ["--port", "8765"]
    assert other.child_argv("canopy.foxglove_bridge")[-2:] == ["--port", "9100"]
    assert other.processes[3:] == ("canopy.recorder", "canopy.foxglove_bridge")


def test_that_each_views_liveliness_token_names_its_child() -> None:
    supervisor = Supervisor(StackConfig(ros2_domain=0, foxglove_port=8765))

    assert supervisor._by_token["ros2_bridge"] == "canopy.ros2_bridge"
    assert supervisor._by_token["foxglove_bridge"] == "canopy.foxglove_bridge"
    assert supervisor._by_token["sim_bridge"] == "sim_bridge"


def test_that_a_fleets_views_show_every_vehicle() -> None:
    fleet = StackConfig(vehicles=3, ros2_domain=0, foxglove_port=8765)
    one = StackConfig(ros2_domain=0, foxglove_port=8765)

    for view in ("canopy.ros2_bridge", "canopy.foxglove_bridge"):
        argv = fleet.child_argv(view)
        assert argv[argv.index("--vehicles") + 1] == "3"
        assert "--vehicles" not in one.child_argv(view)


@pytest.mark.parametrize(("flags", "shown"), [
    ([], ("cf1",)), (["--vehicle-id", "drone"], ("drone",)),
    (["--vehicles", "3"], ("cf1", "cf2", "cf3")),
    (["--vehicles", "2", "--vehicle-id", "cf1"], ("cf1", "cf2")),
])
def test_that_a_view_shows_its_vehicle_or_the_whole_fleet(flags: list[str],
                                                          shown: tuple[str, ...]) -> None:
    assert view_vehicle_ids(_view_args(*flags)) == shown


@pytest.mark.parametrize(("flags", "message"), [
    (["--vehicles", "0"], "1..64"), (["--vehicles", "2", "--vehicle-id", "drone"], "cf1 … cf2"),
])
def test_that_a_bad_view_fleet_is_refused(flags: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        view_vehicle_ids(_view_args(*flags))


def _view_args(*flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_common_arguments(parser)
    add_view_vehicles_argument(parser)
    return parser.parse_args(list(flags))


@pytest.mark.parametrize("flags", [["--ros-domain", "3"], ["--ros2", "--ros-domain", "-1"],
                                   ["--foxglove", "0"], ["--foxglove", "http"]])
def test_that_bad_view_flags_are_refused(flags: list[str],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(["up", *flags])
    except SystemExit as exc:  # argparse's own refusal
        code = int(exc.code or 0)

    assert code == 2
