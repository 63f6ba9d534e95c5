"""The MAVLink UDP gateway against a pymavlink client on loopback."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from ground_station.gateway import (
    GatewayConfig,
    MavlinkUdpGateway,
    route_uplink,
    split_frames,
)
from protocol.keys import Keys
from protocol.px4 import frame_msg_id
from protocol.session import ZenohConfig, open_session
from protocol.state_dir import untag_local_frame


def _encoder() -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    return mav


def _heartbeat(mav: mavlink2.MAVLink) -> bytes:
    return mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
                                mavlink2.MAV_STATE_STANDBY).pack(mav)


def _attitude(mav: mavlink2.MAVLink, t_ms: int) -> bytes:
    return mav.attitude_encode(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)


def test_that_frames_are_split_and_their_ids_read() -> None:
    mav = _encoder()
    hb, att = _heartbeat(mav), _attitude(mav, 5)
    frames, dropped = split_frames(b"\x01\x02" + hb + att + att[:5])
    assert frames == [hb, att]
    assert dropped == 2 + 5
    assert [frame_msg_id(f) for f in frames] == [0, 30]
    assert frame_msg_id(b"junk") is None


def test_that_the_gateway_relays_both_ways_and_rate_limits_the_gcs_link(
        zenoh_endpoint: str, namespace: str, free_port: Callable[[], int]) -> None:
    keys = Keys(namespace=namespace)
    gcs_port, api_port = free_port(), free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api_port}", source_system=245)
    vehicle = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    ground = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
    gateway = MavlinkUdpGateway(ground, keys, GatewayConfig(gcs_port=gcs_port, api_port=api_port,
                                                            gcs_max_rate_hz=1.0))
    try:
        down = vehicle.declare_publisher(keys.mavlink_down)
        up = vehicle.declare_subscriber(keys.mavlink_up)
        deadline = time.monotonic() + 5
        while not down.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        mav = _encoder()
        down.put(_heartbeat(mav))
        for t_ms in range(50):
            down.put(_attitude(mav, t_ms))
        api_msgs, gcs_msgs = [], []
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and len(api_msgs) < 51:
            m = api.recv_match(blocking=True, timeout=0.2)
            if m is not None:
                api_msgs.append(m.get_type())
        while (m := gcs.recv_match(blocking=True, timeout=0.3)) is not None:
            gcs_msgs.append(m.get_type())
        assert api_msgs.count("HEARTBEAT") == 1 and api_msgs.count("ATTITUDE") == 50
        assert gcs_msgs.count("HEARTBEAT") == 1
        assert 1 <= gcs_msgs.count("ATTITUDE") <= 2  # 50 frames in a burst at ≤ 1 Hz
        # Tool -> vehicle: the frame arrives unchanged, one per sample.
        api.mav.command_long_send(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                  1, 0, 0, 0, 0, 0, 0)
        sample = up.recv()
        frame = sample.payload.to_bytes()
        assert frame_msg_id(frame) == 76  # COMMAND_LONG
        decoded = _encoder().parse_char(frame)
        assert decoded.get_type() == "COMMAND_LONG" and decoded.param1 == 1
        # the gateway counts a frame after its put returns: wait for the counter, not the frame
        deadline = time.monotonic() + 2
        while gateway.stats()["frames_up"] < 1 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert gateway.stats()["frames_up"] == 1
        down.undeclare()
        up.undeclare()
    finally:
        gateway.close()
        ground.close()
        vehicle.close()
        gcs.close()
        api.close()


def _setup_signing(mav: mavlink2.MAVLink) -> bytes:
    return bytes(mav.setup_signing_encode(1, 1, list(range(32)), 0).pack(mav))


def test_that_only_a_loopback_setup_signing_goes_to_the_local_link() -> None:
    mav = _encoder()
    setup, heartbeat = _setup_signing(mav), _heartbeat(mav)
    assert route_uplink(heartbeat, "10.1.2.3", "0.0.0.0") == "up"  # any other frame: up
    assert route_uplink(setup, "127.0.0.1", "127.0.0.1") == "local"
    assert route_uplink(setup, "::1", "127.0.0.1") == "local"
    assert route_uplink(setup, "192.168.1.20", "127.0.0.1") == "refuse"
    assert route_uplink(setup, "127.0.0.1", "192.168.1.5") == "refuse"  # a link off loopback
    assert route_uplink(setup, "127.0.0.1", "127.0.0.1", have_secret=False) == "refuse"


def test_that_a_setup_signing_over_udp_reaches_only_the_local_key_tagged(
        zenoh_endpoint: str, namespace: str, free_port: Callable[[], int]) -> None:
    keys = Keys(namespace=namespace)
    api_port = free_port()
    api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api_port}", source_system=245)
    vehicle = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    ground = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
    secret = bytes(range(100, 132))
    gateway = MavlinkUdpGateway(ground, keys, GatewayConfig(gcs_port=None, api_port=api_port,
                                                            local_link_secret=secret))
    try:
        down = vehicle.declare_publisher(keys.mavlink_down)
        up = vehicle.declare_subscriber(keys.mavlink_up)
        local = vehicle.declare_subscriber(keys.mavlink_local)
        deadline = time.monotonic() + 5
        while not down.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        down.put(_heartbeat(_encoder()))  # the tool learns the gateway's address from it
        assert api.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        api.mav.setup_signing_send(1, 1, list(range(32)), 7)
        api.mav.heartbeat_send(6, 8, 0, 0, 0)
        tagged = local.recv().payload.to_bytes()
        frame = untag_local_frame(secret, tagged)
        assert frame is not None and frame_msg_id(frame) == mavlink2.MAVLINK_MSG_ID_SETUP_SIGNING
        assert untag_local_frame(bytes(32), tagged) is None
        assert frame_msg_id(up.recv().payload.to_bytes()) == 0  # the heartbeat went up ...
        assert up.try_recv() is None  # ... and nothing else
        assert gateway.stats()["setup_signing_relayed"] == 1
        for entity in (down, up, local):
            entity.undeclare()
    finally:
        gateway.close()
        ground.close()
        vehicle.close()
        api.close()


def test_that_a_taken_local_port_fails_the_gateway_with_a_message_naming_it(
        namespace: str, free_port: Callable[..., int]) -> None:
    import socket

    import pytest

    from ground_station.gateway import GatewayPortError

    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    busy = holder.getsockname()[1]
    session = open_session(ZenohConfig(listen=(), connect=()))
    try:
        with pytest.raises(GatewayPortError, match=rf"gcs link's port udp 127\.0\.0\.1:{busy} "
                                                   r"is already in use.*--gcs-local-port"):
            MavlinkUdpGateway(session, Keys(namespace=namespace), GatewayConfig(
                gcs_port=free_port(), api_port=free_port(), gcs_local_port=busy))
        free = free_port(socket.SOCK_DGRAM)
        gateway = MavlinkUdpGateway(session, Keys(namespace=namespace), GatewayConfig(
            gcs_port=free_port(), api_port=None, gcs_local_port=free))
        assert gateway._links[0].sock.getsockname() == ("127.0.0.1", free)
        gateway.close()
    finally:
        session.close()
        holder.close()
