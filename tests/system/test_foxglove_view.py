"""The live Foxglove server, read by a WebSocket client that speaks the Foxglove protocol.

A hub router, a peer that plays the simulator (truth, state, a world queryable, a downlink
STATUSTEXT) and the ground station (references), the bridge, and a ``websockets`` client:
it receives ``serverInfo`` and ``advertise``, sends ``subscribe`` and decodes the binary
message-data frames (opcode 1: subscription id u32, log time u64, payload), all on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import json
import os
import struct
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import websockets
import zenoh
from websockets.exceptions import InvalidStatus

from canopy.foxglove_bridge import FoxgloveBridge
from protocol.codec import encode, encode_sim_stamp, pack_map
from protocol.forest import Bounds, Forest, Trunk, forest_to_map
from protocol.keys import Keys
from protocol.messages import PlannedReference, VehicleState
from protocol.session import ZenohConfig, free_loopback_port, open_session

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2

pytestmark = pytest.mark.system

SUBPROTOCOL = "foxglove.sdk.v1"
"""What foxglove-sdk 0.30 speaks: the Foxglove WebSocket protocol v1 under its new name."""

TRUNKS = (Trunk(2.0, 3.0, 0.2, 2.0, "oak"), Trunk(4.0, 1.0, 0.15, 1.5))
FOREST = Forest(Bounds((-1.0, 6.0), (-1.0, 6.0), (0.0, 3.0)), TRUNKS)
WANTED = 5


def truth(step: int, y_m: float = 1.0) -> VehicleState:
    t = step * 0.01
    return VehicleState(step_id=step, t_sim_s=t, pos_world_m=(0.1 * step, y_m, 1.5),
                        vel_world_m_s=(10.0, 0.0, 0.0), quat_world_xyzw=(0.0, 0.0, 0.6, 0.8),
                        omega_body_rad_s=(0.0, 0.0, 0.0), motor_rpm=(15000.0,) * 4)


class Simulator:
    """Truth, state and references at about 100 Hz; the world; a STATUSTEXT now and then."""

    def __init__(self, endpoint: str, namespace: str, vehicle_id: str = "cf1",
                 y_m: float = 1.0) -> None:
        keys = Keys(namespace, vehicle_id)
        self.y_m = y_m
        self.session = open_session(ZenohConfig.for_stack(endpoint))
        self.truth = self.session.declare_publisher(keys.vehicle_truth)
        self.state = self.session.declare_publisher(keys.vehicle_state)
        self.reference = self.session.declare_publisher(keys.gs_reference)
        self.down = self.session.declare_publisher(keys.mavlink_down)
        self.world = self.session.declare_queryable(keys.world, self._on_world)
        self.sent: dict[int, VehicleState] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._world_key = keys.world

    def _on_world(self, query: zenoh.Query) -> None:
        with query:
            query.reply(self._world_key, pack_map(forest_to_map(FOREST)))

    def _run(self) -> None:
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        step = 0
        while not self._stop.is_set():
            s = truth(step, self.y_m)
            self.sent[round(s.t_sim_s * 1e9)] = s
            self.truth.put(encode(s))
            self.state.put(encode(s))
            self.reference.put(encode(PlannedReference(
                seq=step, t_sim_s=s.t_sim_s, pos_world_m=(0.0, 0.0, 1.0), yaw_enu_rad=0.5,
                segment_index=0, segment_kind=0, target_index=-1)))
            if step % 50 == 0:
                # Stamped (as onboard does) off the 10 ms grid of the poses: the event's
                # timestamp must be this one, not a pose's.
                self.down.put(bytes(mav.statustext_encode(6, b"canopy live").pack(mav)),
                              attachment=encode_sim_stamp(s.t_sim_s + 0.003))
            step += 1
            self._stop.wait(0.01)

    def __enter__(self) -> Simulator:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.session.close()


@pytest.fixture
def bridge(zenoh_endpoint: str, namespace: str) -> Iterator[FoxgloveBridge]:
    hub = open_session(ZenohConfig.for_hub(zenoh_endpoint))
    session = open_session(ZenohConfig.for_stack(zenoh_endpoint))
    view = FoxgloveBridge(session, namespace, ["cf1"], port=free_loopback_port())
    stop = threading.Event()
    thread = threading.Thread(target=view.run, args=(stop,), daemon=True)
    thread.start()
    yield view
    stop.set()
    thread.join(timeout=10)
    view.close()
    session.close()
    hub.close()


async def _watch(port: int, topics: tuple[str, ...]) -> dict[str, list[tuple[int, Any]]]:
    """Connect, subscribe to ``topics`` and collect (log time, JSON) until enough came."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                  max_size=None) as ws:
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo"
        channels: dict[str, dict[str, Any]] = {}
        while not set(topics) <= set(channels):
            message = json.loads(await ws.recv())
            if message["op"] == "advertise":
                channels.update({c["topic"]: c for c in message["channels"]})
        for topic in ("/cf1/pose", "/cf1/odom", "/cf1/reference", "/tf"):
            assert channels[topic]["encoding"] == "json"
            assert channels[topic]["schemaEncoding"] == "jsonschema"
        assert channels["/cf1/pose"]["schemaName"] == "foxglove.PoseInFrame"
        assert channels["/forest"]["schemaName"] == "foxglove.SceneUpdate"
        by_sub = dict(enumerate(topics, start=1))
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[t]["id"]} for i, t in by_sub.items()]}))
        got: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
        while not all(len(v) >= (1 if t in ("/forest", "/events") else WANTED)
                      for t, v in got.items()):
            frame = await ws.recv()
            if isinstance(frame, str):
                continue
            opcode, sub_id, log_time = struct.unpack_from("<BIQ", frame)
            assert opcode == 1
            got[by_sub[sub_id]].append((log_time, json.loads(frame[13:])))
        return got


def test_that_a_foxglove_client_receives_the_poses_the_scene_and_the_events(
        bridge: FoxgloveBridge, zenoh_endpoint: str, namespace: str) -> None:
    topics = ("/cf1/pose", "/tf", "/cf1/reference", "/forest", "/events")
    with Simulator(zenoh_endpoint, namespace) as sim:
        got = asyncio.run(asyncio.wait_for(_watch(bridge.port, topics), 60))
        late = asyncio.run(asyncio.wait_for(_watch(bridge.port, ("/forest",)), 60))

    for log_time, msg in got["/cf1/pose"]:
        sent = sim.sent[log_time]
        assert msg["timestamp"] == {"sec": log_time // 10**9, "nsec": log_time % 10**9}
        assert msg["frame_id"] == "world"
        p, q = msg["pose"]["position"], msg["pose"]["orientation"]
        assert (p["x"], p["y"], p["z"]) == sent.pos_world_m
        assert (q["x"], q["y"], q["z"], q["w"]) == sent.quat_world_xyzw
    for log_time, msg in got["/tf"]:
        assert msg["child_frame_id"] == "cf1/base_link"
        assert msg["translation"]["x"] == sim.sent[log_time].pos_world_m[0]
    ref = got["/cf1/reference"][0][1]["pose"]
    assert ref["position"] == {"x": 0.0, "y": 0.0, "z": 1.0}
    assert ref["orientation"]["z"] == pytest.approx(0.247403959)  # sin(0.25)
    (_, scene), *_ = got["/forest"]
    assert [e["id"] for e in scene["entities"]] == ["trunk/0", "trunk/1"]
    cylinder = scene["entities"][0]["cylinders"][0]
    assert cylinder["pose"]["position"] == {"x": 2.0, "y": 3.0, "z": 1.0}
    (_, event), *_ = got["/events"]
    assert event["message"] == "canopy live"
    assert event["timestamp"]["nsec"] % 500_000_000 == 3_000_000  # step 50 k's stamp + 3 ms
    assert late["/forest"][0][1] == scene  # a client that comes later gets the scene too


def test_that_a_fleet_view_shows_every_vehicle_on_its_own_topics(
        zenoh_endpoint: str, namespace: str) -> None:
    hub = open_session(ZenohConfig.for_hub(zenoh_endpoint))
    session = open_session(ZenohConfig.for_stack(zenoh_endpoint))
    view = FoxgloveBridge(session, namespace, ["cf1", "cf2"], port=free_loopback_port())
    stop = threading.Event()
    thread = threading.Thread(target=view.run, args=(stop,), daemon=True)
    thread.start()
    try:
        with Simulator(zenoh_endpoint, namespace, "cf1", 1.0), \
                Simulator(zenoh_endpoint, namespace, "cf2", 3.0):
            got = asyncio.run(asyncio.wait_for(
                _watch(view.port, ("/cf1/pose", "/cf2/pose", "/tf")), 60))
    finally:
        stop.set()
        thread.join(timeout=10)
        view.close()
        session.close()
        hub.close()

    assert {msg["pose"]["position"]["y"] for _, msg in got["/cf1/pose"]} == {1.0}
    assert {msg["pose"]["position"]["y"] for _, msg in got["/cf2/pose"]} == {3.0}
    assert {msg["child_frame_id"] for _, msg in got["/tf"]} <= {"cf1/base_link", "cf2/base_link"}


def test_that_a_client_offering_only_the_old_subprotocol_name_is_refused(
        bridge: FoxgloveBridge) -> None:
    async def connect() -> None:
        async with websockets.connect(f"ws://127.0.0.1:{bridge.port}",
                                      subprotocols=["foxglove.websocket.v1"]):
            pass

    with pytest.raises(InvalidStatus):
        asyncio.run(asyncio.wait_for(connect(), 30))


def test_that_a_taken_port_is_a_clear_error(zenoh_endpoint: str, namespace: str,
                                            bridge: FoxgloveBridge) -> None:
    session = open_session(ZenohConfig.for_stack(zenoh_endpoint))
    try:
        with pytest.raises(RuntimeError, match="bind"):
            FoxgloveBridge(session, namespace, ["cf1"], port=bridge.port)
    finally:
        session.close()


def test_that_malformed_samples_are_counted_and_the_server_goes_on(
        bridge: FoxgloveBridge, zenoh_endpoint: str, namespace: str) -> None:
    keys = Keys(namespace, "cf1")
    session = open_session(ZenohConfig.for_stack(zenoh_endpoint))
    try:
        bad = [session.declare_publisher(k) for k in
               (keys.vehicle_truth, keys.vehicle_state, keys.gs_reference)]

        def counted() -> bool:
            for publisher in bad:
                publisher.put(b"\x93not msgpack")
            return bridge.malformed.count >= 3

        _wait(counted, "the malformed samples to be counted")

        def served() -> bool:
            bad[0].put(encode(truth(3)))
            return bridge.sent.get("/cf1/pose", 0) >= 1

        _wait(served, "a good truth sample to be served after them")
    finally:
        session.close()


def _wait(predicate: Any, what: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
