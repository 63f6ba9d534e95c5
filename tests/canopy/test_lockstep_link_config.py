"""Where ``canopy up`` gives the simulator and the autopilot their private lockstep link, and
how the process shells and the session configuration take it."""

from __future__ import annotations

import argparse
import stat
import time
from pathlib import Path

import pytest
import zenoh

from canopy.cli import build_parser, up_config
from canopy.supervisor import StackConfig
from protocol.process import add_common_arguments, add_lockstep_argument, lockstep_link_config
from protocol.session import (
    UNIX_SOCKET_PATH_MAX,
    ZenohConfig,
    lockstep_link_endpoint,
    open_session,
)


def _link_of(argv: list[str]) -> str | None:
    return argv[argv.index("--lockstep-endpoint") + 1] if "--lockstep-endpoint" in argv \
        else None


def test_that_a_one_vehicle_open_stack_gives_both_lockstep_processes_the_same_link() -> None:
    sut = StackConfig(endpoint="tcp/127.0.0.1:7447", namespace="n1", record_dir=Path("f"))

    links = {p: _link_of(sut.child_argv(p)) for p in sut.processes}

    assert links["sim_bridge"] == links["onboard"] == sut.lockstep_endpoint
    assert sut.lockstep_endpoint is not None
    assert sut.lockstep_endpoint.startswith("unixsock-stream/")
    assert links["ground_station"] is None and links["canopy.recorder"] is None


def test_that_two_stacks_on_one_host_get_different_links() -> None:
    a = StackConfig(endpoint="tcp/127.0.0.1:7447", namespace="n1").lockstep_endpoint
    b = StackConfig(endpoint="tcp/127.0.0.1:7448", namespace="n1").lockstep_endpoint
    c = StackConfig(endpoint="tcp/127.0.0.1:7447", namespace="n2").lockstep_endpoint
    assert len({a, b, c}) == 3


@pytest.mark.parametrize("config", [
    StackConfig(endpoint="tcp/127.0.0.1:7447", lockstep_link=False),
    StackConfig(endpoint="tcp/127.0.0.1:7447", secure=True, certs_dir=Path("c")),
    StackConfig(endpoint="tcp/127.0.0.1:7447", vehicles=3),
    StackConfig(endpoint="tcp/127.0.0.1:7447", processes_here=("sim_bridge", "onboard")),
    StackConfig(endpoint="tcp/10.0.0.1:7447", insecure=True),
], ids=["asked-off", "secure", "fleet", "multi-host", "remote-insecure"])
def test_that_the_lockstep_stays_on_the_bus_where_the_link_does_not_belong(
        config: StackConfig) -> None:
    assert config.lockstep_endpoint is None
    for process in config.processes:
        assert _link_of(config.child_argv(process)) is None


def test_that_canopy_up_takes_the_lockstep_option() -> None:
    parser = build_parser()
    assert up_config(parser.parse_args(["up"])).lockstep_link
    assert not up_config(parser.parse_args(["up", "--lockstep", "bus"])).lockstep_link
    with pytest.raises(SystemExit):
        parser.parse_args(["up", "--lockstep", "shm"])


def _shell_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_common_arguments(parser)
    add_lockstep_argument(parser, "autopilot")
    parser.add_argument("--vehicles", type=int, default=1)
    return parser.parse_args(list(argv))


def test_that_a_shell_refuses_the_link_on_the_secure_bus_and_for_a_fleet(tmp_path: Path) -> None:
    link = f"unixsock-stream/{tmp_path}/l.sock"
    assert lockstep_link_config(_shell_args(), listen=True) is None
    sim = lockstep_link_config(_shell_args("--lockstep-endpoint", link), listen=True)
    autopilot = lockstep_link_config(_shell_args("--lockstep-endpoint", link), listen=False)
    assert sim is not None and sim.listen == (link,) and sim.connect == () and sim.lowlatency
    assert autopilot is not None and autopilot.connect == (link,) and autopilot.listen == ()
    with pytest.raises(SystemExit, match="secure bus"):
        lockstep_link_config(_shell_args("--lockstep-endpoint", link, "--certs", str(tmp_path)),
                             listen=True)
    with pytest.raises(SystemExit, match="secure bus"):
        lockstep_link_config(_shell_args("--lockstep-endpoint", link,
                                         "--zenoh-endpoint", "tls/127.0.0.1:7447"), listen=True)
    with pytest.raises(SystemExit, match="one vehicle"):
        lockstep_link_config(_shell_args("--lockstep-endpoint", link, "--vehicles", "2"),
                             listen=True)
    with pytest.raises(SystemExit, match="lockstep-endpoint"):
        lockstep_link_config(_shell_args("--lockstep-endpoint", "nonsense"), listen=True)


def test_that_a_socket_path_too_long_for_linux_is_refused_with_the_fix(tmp_path: Path) -> None:
    deep = tmp_path / ("d" * (UNIX_SOCKET_PATH_MAX - len(str(tmp_path))))
    with pytest.raises(ValueError, match="XDG_RUNTIME_DIR"):
        lockstep_link_endpoint("tcp/127.0.0.1:7447", "canopy", "cf1", str(deep))
    assert lockstep_link_endpoint("tcp/127.0.0.1:7447", "canopy", "cf1",
                                  str(tmp_path)).startswith(f"unixsock-stream/{tmp_path}/")


def test_that_lowlatency_is_refused_on_a_secure_session() -> None:
    with pytest.raises(ValueError, match="lockstep"):
        ZenohConfig(listen=("tls/127.0.0.1:1",), connect=(), lowlatency=True,
                    security=object())  # type: ignore[arg-type]


def test_that_the_link_carries_samples_and_only_its_user_may_connect(
        tmp_path: Path, namespace: str) -> None:
    """The two ends link over the Unix socket; connecting to one needs write permission on
    it, which Zenoh gives its owner only."""
    link_path = tmp_path / "l.sock"
    link = f"unixsock-stream/{link_path}"
    key = f"{namespace}/x"
    listener = open_session(ZenohConfig.for_lockstep_link(link, listen=True))
    peer = open_session(ZenohConfig.for_lockstep_link(link, listen=False))
    try:
        sub = listener.declare_subscriber(key, zenoh.handlers.FifoChannel(64))
        pub = peer.declare_publisher(key)
        deadline = time.monotonic() + 5
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        pub.put(b"step")
        assert sub.recv().payload.to_bytes() == b"step"
        assert stat.S_ISSOCK(link_path.stat().st_mode)
        assert link_path.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH) == 0
    finally:
        for session in (peer, listener):
            session.close()
