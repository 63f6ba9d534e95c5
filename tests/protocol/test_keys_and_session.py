"""The key table and the session helper (loopback only, multicast scouting off)."""

from __future__ import annotations

import time

import pytest

from protocol.keys import Keys
from protocol.session import DEFAULT_ENDPOINT, ZenohConfig, open_session


def test_that_the_keys_follow_the_design_table() -> None:
    sut = Keys()
    assert sut.vehicle_state == "canopy/cf1/vehicle/state"
    assert sut.vehicle_motors == "canopy/cf1/vehicle/motors"
    assert sut.mavlink_up == "canopy/cf1/mavlink/up"
    assert sut.mavlink_down == "canopy/cf1/mavlink/down"
    assert sut.world == "canopy/cf1/world"
    assert sut.mission == "canopy/gs/mission"
    assert sut.alive("onboard") == "canopy/cf1/alive/onboard"
    assert Keys.process_of_alive_key(sut.alive("sim_bridge")) == "sim_bridge"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "a b", "$x"])
def test_that_bad_key_chunks_are_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="one key chunk"):
        Keys(vehicle_id=bad)


def test_that_the_default_endpoint_is_the_documented_one() -> None:
    assert DEFAULT_ENDPOINT == "tcp/127.0.0.1:7447"
    assert ZenohConfig().multicast_scouting is False
    assert ZenohConfig.for_hub().listen == (DEFAULT_ENDPOINT,)
    assert ZenohConfig.for_client().mode == "client"


@pytest.mark.parametrize("bad", ["127.0.0.1:7447", "tcp/", "/x"])
def test_that_malformed_endpoints_are_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="endpoint"):
        ZenohConfig(listen=(bad,))


def test_that_two_loopback_sessions_exchange_samples(zenoh_endpoint: str, namespace: str) -> None:
    listener = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    connector = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
    try:
        key = Keys(namespace=namespace).vehicle_state
        sub = listener.declare_subscriber(key)
        pub = connector.declare_publisher(key)
        deadline = time.monotonic() + 5.0
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        pub.put(b"hello")
        sample = sub.recv()
        assert sample.payload.to_bytes() == b"hello"
        sub.undeclare()
        pub.undeclare()
    finally:
        connector.close()
        listener.close()
