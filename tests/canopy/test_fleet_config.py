"""``canopy up --vehicles N``: the fleet's children, their command lines and bad input."""

from __future__ import annotations

import pytest

from canopy.cli import build_parser, fleet_config, main, up_config
from canopy.supervisor import StackConfig, Supervisor


def _config(*flags: str) -> StackConfig:
    args = build_parser().parse_args(["up", *flags])
    return fleet_config(args, up_config(args))


def _value(argv: list[str], flag: str) -> list[str]:
    """Every value given after ``flag`` (one word each, or three for --spawn)."""
    width = 3 if flag == "--spawn" else 1
    return [" ".join(argv[i + 1:i + 1 + width]) for i, a in enumerate(argv) if a == flag]


def test_that_one_vehicle_is_the_stack_as_before() -> None:
    config = _config()
    assert config.processes == ("sim_bridge", "onboard", "ground_station")
    for process in config.processes:
        argv = config.child_argv(process)
        assert "--vehicles" not in argv and "--system-id" not in argv
        assert _value(argv, "--vehicle-id") == ["cf1"]


def test_that_a_fleet_runs_one_sim_an_autopilot_per_vehicle_and_one_ground_station() -> None:
    config = _config("--vehicles", "3", "--spawn", "1", "2", "0", "--api-port", "24540",
                     "--gcs-port", "24550")
    assert config.processes == ("sim_bridge", "onboard@cf1", "onboard@cf2", "onboard@cf3",
                                "ground_station")
    sim = config.child_argv("sim_bridge")
    assert _value(sim, "--vehicles") == ["3"]
    assert _value(sim, "--spawn") == ["1.0 2.0 0.0", "1.0 1.0 0.0", "1.0 0.0 0.0"]  # a row
    for k in (1, 2, 3):
        argv = config.child_argv(f"onboard@cf{k}")
        assert argv[1:3] == ["-m", "onboard"]
        assert _value(argv, "--vehicle-id") == [f"cf{k}"]
        assert _value(argv, "--system-id") == [str(k)]
    gs = config.child_argv("ground_station")
    assert _value(gs, "--vehicles") == ["3"]
    assert _value(gs, "--api-port") == ["24540"] and _value(gs, "--gcs-port") == ["24550"]
    supervisor = Supervisor(config)
    assert supervisor._by_vehicle_token[("cf2", "onboard")] == "onboard@cf2"
    assert supervisor._by_vehicle_token[("cf1", "sim_bridge")] == "sim_bridge"


def test_that_start_poses_are_given_per_vehicle() -> None:
    config = _config("--vehicles", "2", "--start", "0", "0", "90", "--start", "3", "1", "0")
    assert config.starts == ((0.0, 0.0, 90.0), (3.0, 1.0, 0.0))
    assert _value(config.child_argv("sim_bridge"), "--spawn") == ["0.0 0.0 90.0",
                                                                  "3.0 1.0 0.0"]
    direct = StackConfig(vehicles=2, starts=((0, 0, 0), (0, 1, 0)))
    assert direct.start_poses == ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))


@pytest.mark.parametrize(("flags", "message"), [
    (["--vehicles", "0"], "1..64"),
    (["--vehicles", "2", "--start", "0", "0", "0"], "1 start poses given for 2 vehicles"),
    (["--vehicles", "2", "--start", "0", "0", "0", "--start", "0.1", "0", "0"],
     "cf1 and cf2 are 0.100 m apart"),
    (["--vehicles", "2", "--vehicle-id", "drone"], "vehicle_id must stay cf1"),
    (["--vehicles", "4", "--api-port", "65534"], "must be in 1..65535"),
    (["--vehicles", "2", "--spawn", "0", "0", "0", "--start", "0", "0", "0", "--start", "1",
      "0", "0"], "not both"),
])
def test_that_a_bad_fleet_is_refused_with_a_message(
        flags: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["up", *flags]) == 2
    assert message in capsys.readouterr().err


def test_that_a_recorded_fleet_runs_one_recorder_per_vehicle_into_its_own_folder(
        tmp_path: object) -> None:
    from pathlib import Path

    record = Path(str(tmp_path)) / "flight"
    config = StackConfig(vehicles=2, record_dir=record)
    assert config.processes == ("sim_bridge", "onboard@cf1", "onboard@cf2", "ground_station",
                                "canopy.recorder@cf1", "canopy.recorder@cf2")
    for k in (1, 2):
        argv = config.child_argv(f"canopy.recorder@cf{k}")
        assert argv[argv.index("-m") + 1] == "canopy.recorder"
        assert _value(argv, "--vehicle-id") == [f"cf{k}"]
        assert _value(argv, "--out") == [str(record / f"cf{k}")]
    one = StackConfig(record_dir=record)  # one vehicle: one recorder into the folder itself
    assert one.processes[-1] == "canopy.recorder"
    assert _value(one.child_argv("canopy.recorder"), "--out") == [str(record)]
