"""The onboard process shell: answers valid states, counts and drops garbage, serves MAVLink."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from onboard.autopilot import Autopilot
from onboard.controllers.pid import CascadedPidController
from onboard.node import OnboardNode
from protocol.codec import decode_motor_command, decode_sim_stamp, encode
from protocol.keys import Keys
from protocol.messages import VehicleState
from protocol.session import ZenohConfig, open_session


def _state(step: int) -> VehicleState:
    return VehicleState(
        step_id=step,
        t_sim_s=step * 0.01,
        pos_world_m=(0.0, 0.0, 1.0),
        vel_world_m_s=(0.0, 0.0, 0.0),
        quat_world_xyzw=(0.0, 0.0, 0.0, 1.0),
        omega_body_rad_s=(0.0, 0.0, 0.0),
        motor_rpm=(0.0, 0.0, 0.0, 0.0),
    )


@contextlib.contextmanager
def _running_node(
    endpoint: str, keys: Keys
) -> Iterator[tuple[OnboardNode, zenoh.Session, threading.Thread]]:
    """An onboard node (PID, no world query) running in a thread, a test session linked to
    it, and the thread; the node stopped, and its thread checked gone, on exit."""
    node_session = open_session(ZenohConfig(listen=(endpoint,), connect=()))
    test_session = open_session(ZenohConfig(listen=(), connect=(endpoint,)))
    node = OnboardNode(node_session, keys, Autopilot(CascadedPidController()),
                       geofence_from_world=False)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
        yield node, test_session, thread
    finally:
        node.stop()
        thread.join(timeout=5)
        node.close()
        test_session.close()
        node_session.close()
    assert not thread.is_alive()


def _next_ack(down: zenoh.Subscriber, gcs: Any) -> tuple[Any, zenoh.Sample]:
    """The next COMMAND_ACK on ``down`` (within 5 s), and its sample."""
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        sample = down.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        msg = gcs.decode(bytearray(sample.payload.to_bytes()))
        if msg.get_type() == "COMMAND_ACK":
            return msg, sample
    raise AssertionError("no COMMAND_ACK within 5 s")


def test_that_garbage_states_are_counted_and_valid_ones_answered(
    zenoh_endpoint: str, namespace: str
) -> None:
    keys = Keys(namespace=namespace)
    with _running_node(zenoh_endpoint, keys) as (node, test_session, thread):
        motors = test_session.declare_subscriber(keys.vehicle_motors)
        states = test_session.declare_publisher(keys.vehicle_state)
        deadline = time.monotonic() + 5
        while not states.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        good = msgpack.unpackb(encode(_state(0)))
        rng = np.random.default_rng(3)
        garbage = [
            rng.bytes(50),
            b"",
            msgpack.packb(dict(good, v=7)),
            msgpack.packb(dict(good, pos_world_m=[0.0, float("nan"), 1.0])),
            msgpack.packb(dict(good, motor_rpm=[1.0])),
        ]
        for step in range(5):
            for payload in garbage:
                states.put(payload)
            states.put(encode(_state(step)))
        answers = [decode_motor_command(motors.recv().payload.to_bytes()) for _ in range(5)]
        assert [a.step_id for a in answers] == [0, 1, 2, 3, 4]
        assert all(a.motor_rpm == (0.0, 0.0, 0.0, 0.0) for a in answers)  # disarmed
        assert node.rejected_states == 5 * len(garbage)
        assert thread.is_alive()
        motors.undeclare()
        states.undeclare()


def test_that_mavlink_flows_both_ways_and_the_heartbeat_needs_no_state(
    zenoh_endpoint: str, namespace: str
) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    keys = Keys(namespace=namespace)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with _running_node(zenoh_endpoint, keys) as (node, test_session, _):
        down = test_session.declare_subscriber(keys.mavlink_down)
        up = test_session.declare_publisher(keys.mavlink_up)
        first = gcs.decode(bytearray(down.recv().payload.to_bytes()))  # no state sent at all
        assert first.get_type() == "HEARTBEAT" and first.autopilot == 12
        deadline = time.monotonic() + 5
        while not up.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        up.put(b"\xfd garbage")
        up.put(gcs.command_long_encode(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs))
        ack, _ = _next_ack(down, gcs)
        assert (ack.command, ack.result) == (31337, 3)
        assert node.endpoint.stats.undecodable == 1
        down.undeclare()
        up.undeclare()


def test_that_downlink_frames_carry_the_sim_time_of_the_tick_that_sent_them(
    zenoh_endpoint: str, namespace: str
) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    keys = Keys(namespace=namespace)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with _running_node(zenoh_endpoint, keys) as (_node, test_session, _):
        down = test_session.declare_subscriber(keys.mavlink_down)
        motors = test_session.declare_subscriber(keys.vehicle_motors)
        states = test_session.declare_publisher(keys.vehicle_state)
        up = test_session.declare_publisher(keys.mavlink_up)
        assert down.recv().attachment is None  # the first HEARTBEAT: no state yet, no stamp
        deadline = time.monotonic() + 5
        while not (states.matching_status.matching and up.matching_status.matching) and \
                time.monotonic() < deadline:
            time.sleep(0.01)
        states.put(encode(_state(187)))
        assert decode_motor_command(motors.recv().payload.to_bytes()).step_id == 187
        up.put(gcs.command_long_encode(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs))
        _, sample = _next_ack(down, gcs)
        assert sample.attachment is not None
        assert decode_sim_stamp(sample.attachment.to_bytes()) == _state(187).t_sim_s
        for entity in (down, motors, states, up):
            entity.undeclare()


def test_that_the_world_bounds_become_the_geofence() -> None:
    from protocol.codec import pack_map

    node = OnboardNode.__new__(OnboardNode)  # only the world-map handling is exercised
    node.autopilot = Autopilot(CascadedPidController())
    world = {"schema_version": 1, "bounds_m": {"x": [0.0, 20.0], "y": [0.0, 20.0],
                                               "z": [0.0, 3.0]}, "trunk": []}
    node._apply_world(pack_map(world))
    fence = node.autopilot.config.geofence
    assert (fence.min_world_m, fence.max_world_m) == ((0.0, 0.0, 0.0), (20.0, 20.0, 3.0))
    node._apply_world(b"not msgpack")  # kept, logged
    node._apply_world(None)  # no forest loaded
    assert node.autopilot.config.geofence == fence


def test_that_on_the_lockstep_link_states_come_from_it_and_answers_go_to_both(
    zenoh_endpoint: str, namespace: str, tmp_path: Path
) -> None:
    """The simulator's end of the link is the test's: a state there is answered there and on
    the bus (for the recorder); garbage there is counted; a state on the bus is not read."""
    keys = Keys(namespace=namespace)
    link = f"unixsock-stream/{tmp_path}/lockstep.sock"
    sim_end = open_session(ZenohConfig.for_lockstep_link(link, listen=True))
    node_session = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    node_link = open_session(ZenohConfig.for_lockstep_link(link, listen=False))
    bus = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
    node = OnboardNode(node_session, keys, Autopilot(CascadedPidController()),
                       geofence_from_world=False, link=node_link)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
        link_motors = sim_end.declare_subscriber(keys.vehicle_motors)
        link_states = sim_end.declare_publisher(keys.vehicle_state)
        bus_motors = bus.declare_subscriber(keys.vehicle_motors)
        bus_states = bus.declare_publisher(keys.vehicle_state)
        deadline = time.monotonic() + 5
        while not (link_states.matching_status.matching
                   and node._motor_pub.matching_status.matching) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert link_states.matching_status.matching
        assert not bus_states.matching_status.matching  # no one reads states from the bus
        bus_states.put(encode(_state(100)))  # not the autopilot's input any more
        for step in range(5):
            link_states.put(b"\x93garbage")
            link_states.put(encode(_state(step)))
        on_link = [decode_motor_command(link_motors.recv().payload.to_bytes()).step_id
                   for _ in range(5)]
        assert on_link == [0, 1, 2, 3, 4]
        on_bus = [decode_motor_command(bus_motors.recv().payload.to_bytes()).step_id
                  for _ in range(5)]
        assert on_bus == [0, 1, 2, 3, 4]
        time.sleep(0.2)
        assert link_motors.try_recv() is None and bus_motors.try_recv() is None
        assert node.answered == 5
        assert node.rejected_states == 5
        for entity in (link_motors, link_states, bus_motors, bus_states):
            entity.undeclare()
    finally:
        node.stop()
        thread.join(timeout=5)
        node.close()
        for session in (bus, node_link, node_session, sim_end):
            session.close()
    assert not thread.is_alive()  # the wake-up reached the link's state channel
