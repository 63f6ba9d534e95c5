"""``canopy up --processes/--zenoh-listen/--insecure``: what each host's hub and children get."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from canopy.cli import build_parser, main, up_config
from canopy.supervisor import StackConfig, check_processes, hub_zenoh_config, loopback_endpoint
from protocol.session import ZenohConfig

VEHICLE = "tcp/10.0.0.1:7447"
GROUND = "tcp/10.0.0.2:7447"


def _up(*argv: str) -> StackConfig:
    return up_config(build_parser().parse_args(["up", *argv]))


def test_that_the_ground_host_listens_on_its_own_address_and_connects_to_the_vehicles() -> None:
    ground = _up("--processes", "ground_station", "--zenoh-endpoint", VEHICLE,
                 "--zenoh-listen", GROUND)

    assert ground.processes == ("ground_station",)
    assert ground.is_secure and ground.multi_host
    assert ground.hub_listen == ("tls/10.0.0.2:7447", "tls/127.0.0.1:7447")
    assert ground.hub_connect == ("tls/10.0.0.1:7447",)
    argv = ground.child_argv("ground_station")  # the children stay on loopback
    assert argv[argv.index("--zenoh-endpoint") + 1] == "tls/127.0.0.1:7447"
    assert "--certs" in argv
    assert ground.cert_hosts == ("10.0.0.2", "10.0.0.1")


def test_that_the_vehicle_host_listens_where_the_endpoint_says_and_connects_nowhere() -> None:
    for vehicle in (_up("--processes", "sim_bridge,onboard", "--zenoh-endpoint", VEHICLE),
                    _up("--processes", "onboard,sim_bridge", "--zenoh-listen", VEHICLE)):
        assert vehicle.processes == ("sim_bridge", "onboard")  # the stack's order
        assert vehicle.hub_listen == ("tls/10.0.0.1:7447", "tls/127.0.0.1:7447")
        assert vehicle.hub_connect == ()
        assert vehicle.bus_endpoint == "tls/10.0.0.1:7447"


def test_that_an_unspecified_address_is_listened_on_once_and_insecure_keeps_the_bus_open(
) -> None:
    open_bus = _up("--processes", "sim_bridge,onboard", "--zenoh-listen", "tcp/0.0.0.0:7447",
                   "--insecure")
    assert not open_bus.is_secure and open_bus.security() is None
    assert open_bus.hub_listen == ("tcp/0.0.0.0:7447",)
    argv = open_bus.child_argv("onboard")
    assert argv[argv.index("--zenoh-endpoint") + 1] == "tcp/127.0.0.1:7447"
    assert "--certs" not in argv


def test_that_the_single_host_stack_is_unchanged() -> None:
    stack = _up()
    assert not stack.multi_host and not stack.is_secure
    assert stack.processes == ("sim_bridge", "onboard", "ground_station")
    assert stack.hub_listen == ("tcp/127.0.0.1:7447",) and stack.hub_connect == ()
    lone = hub_zenoh_config(stack).to_zenoh()
    assert json.loads(lone.get_json("scouting/gossip/target")) is None  # Zenoh's default
    assert json.loads(lone.get_json("qos/network")) == []


def test_that_a_linked_hub_gossips_to_peers_only_and_trusts_the_other_routers(
        tmp_path: Path) -> None:
    from canopy.certs import init_certs

    init_certs(tmp_path, ["cf1"], hosts=["10.0.0.1", "10.0.0.2"])
    ground = StackConfig(endpoint=VEHICLE, listen=GROUND, processes_here=("ground_station",),
                         certs_dir=tmp_path)
    cfg = hub_zenoh_config(ground).to_zenoh()

    assert json.loads(cfg.get_json("scouting/gossip/target"))["router"] == ["peer"]
    shed = json.loads(cfg.get_json("qos/network"))  # the sim's streams never block the link
    assert shed[0]["key_exprs"] == ["canopy/cf1/vehicle/state", "canopy/cf1/vehicle/truth"]
    assert shed[0]["overwrite"]["congestion_control"] == "drop"
    acl = json.loads(cfg.get_json("access_control"))
    relay = [p for p in acl["policies"] if p["id"] == "relay"]
    assert relay and relay[0]["subjects"] == ["cn:supervisor"]
    lone = hub_zenoh_config(StackConfig(secure=True, certs_dir=tmp_path)).to_zenoh()
    assert not [p for p in json.loads(lone.get_json("access_control"))["policies"]
                if p["id"] == "relay"]  # a single-host hub trusts no relay


@pytest.mark.parametrize(("text", "message"), [
    ("sim", "unknown process 'sim'"), ("onboard,recorder", "unknown process 'recorder'"),
    (",", "no process"),
])
def test_that_bad_process_names_are_refused_with_the_valid_ones(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        check_processes(text)
    assert "sim_bridge, onboard, ground_station" in str(info.value)


@pytest.mark.parametrize(("argv", "message"), [
    (["--processes", "ground"], "unknown process 'ground'"),
    (["--insecure", "--secure"], "--insecure contradicts --secure"),
    (["--zenoh-listen", "10.0.0.2:7447"], "--zenoh-listen: zenoh endpoint"),
    (["--zenoh-listen", "udp/10.0.0.2:7447"], "tcp/ or tls/"),
    (["--zenoh-listen", "tcp/10.0.0.2"], "has no port"),
])
def test_that_up_refuses_bad_host_options_with_exit_2(
        argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(["up", *argv, "--duration", "1"])
    except SystemExit as exc:  # refused by the parser
        code = exc.code  # type: ignore[assignment]
    assert code == 2
    assert message in capsys.readouterr().err


def test_loopback_endpoint() -> None:
    assert loopback_endpoint("tls/[fd00::2]:7000#iface=eth0") == "tls/127.0.0.1:7000"
    with pytest.raises(ValueError, match="no port"):
        loopback_endpoint("tcp/host")
    assert ZenohConfig(linked_routers=True).linked_routers
