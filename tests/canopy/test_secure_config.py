"""How ``canopy up`` and the process shells decide on the secure bus and pass it on."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from canopy.certs import init_certs
from canopy.cli import build_parser
from canopy.supervisor import StackConfig
from protocol.process import add_common_arguments, zenoh_config_from_args


def test_that_a_secure_stack_gives_every_child_the_tls_endpoint_and_its_own_certificate(
        tmp_path: Path) -> None:
    sut = StackConfig(endpoint="tcp/127.0.0.1:7447", secure=True, certs_dir=tmp_path,
                      record_dir=tmp_path / "flight")

    argvs = {p: sut.child_argv(p) for p in sut.processes}

    assert sut.bus_endpoint == "tls/127.0.0.1:7447"
    expected = {"sim_bridge": "sim", "onboard": "onboard.cf1", "ground_station": "ground",
                "canopy.recorder": "recorder"}
    for process, argv in argvs.items():
        assert argv[argv.index("--zenoh-endpoint") + 1] == "tls/127.0.0.1:7447"
        assert argv[argv.index("--certs") + 1] == str(tmp_path)
        assert argv[argv.index("--cert") + 1] == expected[process]


def test_that_the_open_stack_stays_open_on_loopback_and_goes_secure_elsewhere() -> None:
    open_stack = StackConfig(endpoint="tcp/127.0.0.1:7447")
    remote = StackConfig(endpoint="tcp/192.168.1.20:7447")

    assert not open_stack.is_secure and "--certs" not in open_stack.child_argv("onboard")
    assert open_stack.security() is None
    assert remote.is_secure and remote.bus_endpoint == "tls/192.168.1.20:7447"
    assert "--certs" in remote.child_argv("onboard")


@pytest.mark.parametrize(("endpoint", "hosts"), [
    ("tcp/127.0.0.1:7447", ()), ("tcp/localhost:7447", ()), ("tcp/0.0.0.0:7447", ()),
    ("tcp/[::]:7447", ()), ("tcp/10.0.0.5:7447", ("10.0.0.5",)),
    ("tls/127.0.0.2:7447", ("127.0.0.2",)), ("tcp/drone.example:7447", ("drone.example",)),
])
def test_that_the_certificates_carry_the_name_the_hub_is_reached_by(
        endpoint: str, hosts: tuple[str, ...]) -> None:
    assert StackConfig(endpoint=endpoint).cert_hosts == hosts


def test_that_up_parses_secure_and_certs(tmp_path: Path) -> None:
    args = build_parser().parse_args(["up", "--secure", "--certs", str(tmp_path)])
    assert args.secure and args.certs == tmp_path
    send = build_parser().parse_args(["mission", "status", "--certs", str(tmp_path),
                                      "--cert", "alice"])
    assert send.certs == tmp_path and send.cert == "alice"


def _shell_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_common_arguments(parser)
    return parser.parse_args(list(argv))


def test_that_a_process_shell_picks_its_roles_certificate_and_names_a_missing_one(
        tmp_path: Path) -> None:
    init_certs(tmp_path)

    onboard = zenoh_config_from_args(_shell_args("--certs", str(tmp_path)), "onboard")
    open_sim = zenoh_config_from_args(_shell_args(), "sim_bridge")

    assert onboard.security is not None
    assert onboard.security.identity.cert == tmp_path / "onboard.cf1.pem"
    assert onboard.connect == ("tls/127.0.0.1:7447",)
    assert onboard.listen == ("tls/127.0.0.1:0",)
    assert open_sim.security is None and open_sim.connect == ("tcp/127.0.0.1:7447",)
    with pytest.raises(SystemExit, match=r"onboard\.cf2\.pem"):
        zenoh_config_from_args(_shell_args("--certs", str(tmp_path), "--vehicle-id", "cf2"),
                               "onboard")


def test_that_a_secure_fleet_gives_each_autopilot_its_own_certificate_and_the_hub_every_rule(
        tmp_path: Path) -> None:
    sut = StackConfig(endpoint="tcp/127.0.0.1:7447", secure=True, certs_dir=tmp_path,
                      vehicles=3, record_dir=tmp_path / "flight")
    init_certs(tmp_path, sut.vehicle_ids)

    argvs = {p: sut.child_argv(p) for p in sut.processes}
    hub = sut.security()

    for k in (1, 2, 3):
        argv = argvs[f"onboard@cf{k}"]
        assert argv[argv.index("--cert") + 1] == f"onboard.cf{k}"
        recorder = argvs[f"canopy.recorder@cf{k}"]
        assert recorder[recorder.index("--cert") + 1] == "recorder"
    assert hub is not None and hub.vehicle_ids == ("cf1", "cf2", "cf3")
    assert all((tmp_path / f"onboard.cf{k}.pem").is_file() for k in (1, 2, 3))


def test_that_the_fleet_wide_processes_enforce_every_vehicles_rules_and_an_autopilot_its_own(
        tmp_path: Path) -> None:
    init_certs(tmp_path, ("cf1", "cf2"))
    parser = argparse.ArgumentParser()
    add_common_arguments(parser)
    parser.add_argument("--vehicles", type=int, default=1)

    sim = zenoh_config_from_args(
        parser.parse_args(["--certs", str(tmp_path), "--vehicles", "2"]), "sim_bridge")
    onboard2 = zenoh_config_from_args(
        _shell_args("--certs", str(tmp_path), "--vehicle-id", "cf2"), "onboard")

    assert sim.security is not None and sim.security.vehicle_ids == ("cf1", "cf2")
    assert onboard2.security is not None and onboard2.security.vehicle_ids == ("cf2",)
    assert onboard2.security.identity.cert == tmp_path / "onboard.cf2.pem"
