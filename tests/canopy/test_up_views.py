"""``canopy up --ros2 [--ros-domain N] --foxglove [PORT]``: the optional view processes."""

from __future__ import annotations

import sys

import pytest

from canopy.cli import build_parser, main, up_config
from canopy.supervisor import StackConfig, Supervisor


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


@pytest.mark.parametrize("flags", [["--ros-domain", "3"], ["--ros2", "--ros-domain", "-1"],
                                   ["--foxglove", "0"], ["--foxglove", "http"]])
def test_that_bad_view_flags_are_refused(flags: list[str],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(["up", *flags])
    except SystemExit as exc:  # argparse's own refusal
        code = int(exc.code or 0)

    assert code == 2
