"""The onboard process shell: answers valid states, counts and drops garbage."""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np

from onboard.node import OnboardNode, hover_controller
from protocol.codec import decode_motor_command, encode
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


def test_that_garbage_states_are_counted_and_valid_ones_answered(
    zenoh_endpoint: str, namespace: str
) -> None:
    keys = Keys(namespace=namespace)
    node_session = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    test_session = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
    node = OnboardNode(node_session, keys, hover_controller)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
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
        assert all(a.motor_rpm == hover_controller(_state(0)) for a in answers)
        assert node.rejected_states == 5 * len(garbage)
        assert thread.is_alive()
        motors.undeclare()
        states.undeclare()
    finally:
        node.stop()
        thread.join(timeout=5)
        node.close()
        test_session.close()
        node_session.close()
    assert not thread.is_alive()
