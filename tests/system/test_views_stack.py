"""``canopy up --ros2 --foxglove``: the whole stack with both live views, on loopback.

The supervisor runs sim_bridge, onboard (PID controller: no torch), ground_station, the ROS 2
view and the Foxglove server; a Zenoh client reads the vehicle's own ``vehicle/state`` and
``vehicle/truth`` next to the ROS 2 ``/cf1/pose`` (decoded with rosbags) and a WebSocket
client reads Foxglove's ``/cf1/pose`` and ``/forest``. Each view's message must carry exactly
the state of its stamp.
"""

from __future__ import annotations

import asyncio
import json
import struct
import time
from pathlib import Path
from typing import Any

import pytest
import websockets
import zenoh
from rosbags.typesys import Stores, get_typestore

from canopy.supervisor import StackConfig, Supervisor
from protocol.codec import decode_vehicle_state
from protocol.forest import Bounds, Forest, Trunk, dump_forest
from protocol.keys import Keys
from protocol.messages import VehicleState
from protocol.session import ZenohConfig, free_loopback_port, open_session

pytestmark = pytest.mark.system

POSE_KEY = ("0/cf1/pose/geometry_msgs::msg::dds_::PoseStamped_/"
            "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")
WANTED = 10
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class States:
    """Every state a subscriber delivers, by stamp (ns)."""

    def __init__(self, sub: Any) -> None:
        self._sub = sub
        self.by_ns: dict[int, VehicleState] = {}

    def read(self) -> None:
        """Take what has arrived."""
        while (sample := self._sub.try_recv()) is not None:
            s = decode_vehicle_state(sample.payload.to_bytes())
            self.by_ns[round(s.t_sim_s * 1e9)] = s

    def first_ns(self, timeout_s: float) -> int:
        """The stamp of the first state delivered: the views' later stamps are all here."""
        deadline = time.monotonic() + timeout_s
        while not self.by_ns and time.monotonic() < deadline:
            time.sleep(0.01)
            self.read()
        assert self.by_ns, "no state reached the reader"
        return min(self.by_ns)

    def at(self, stamps_ns: set[int], timeout_s: float) -> dict[int, VehicleState]:
        """The states of ``stamps_ns``, once they all arrived (or the timeout passed)."""
        deadline = time.monotonic() + timeout_s
        while not stamps_ns <= set(self.by_ns) and time.monotonic() < deadline:
            time.sleep(0.01)
            self.read()
        return self.by_ns


def _ros_tokens(endpoint: str, timeout_s: float) -> set[str]:
    """The ROS graph's tokens as a ROS peer linked to the router alone sees them."""
    peer = open_session(ZenohConfig(mode="peer", connect=(endpoint,), gossip_scouting=False))
    seen: set[str] = set()
    try:
        sub = peer.liveliness().declare_subscriber(
            "@ros2_lv/0/**", lambda s: seen.add(str(s.key_expr)), history=True)
        deadline = time.monotonic() + timeout_s
        while len(seen) < 4 and time.monotonic() < deadline:
            time.sleep(0.02)
        sub.undeclare()
    finally:
        peer.close()
    return seen


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


async def _foxglove(port: int, after_ns: int) -> dict[str, list[tuple[int, Any]]]:
    """Foxglove's /cf1/pose (log times after ``after_ns``) and /forest."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  max_size=None) as ws:
        channels: dict[str, int] = {}
        while not {"/cf1/pose", "/forest"} <= set(channels):
            message = json.loads(await ws.recv())
            if message["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in message["channels"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": channels["/cf1/pose"]},
            {"id": 2, "channelId": channels["/forest"]}]}))
        got: dict[str, list[tuple[int, Any]]] = {"/cf1/pose": [], "/forest": []}
        while len(got["/cf1/pose"]) < WANTED or not got["/forest"]:
            frame = await ws.recv()
            if isinstance(frame, bytes):
                _, sub_id, log_time = struct.unpack_from("<BIQ", frame)
                if sub_id == 2 or log_time > after_ns:
                    got["/cf1/pose" if sub_id == 1 else "/forest"].append(
                        (log_time, json.loads(frame[13:])))
        return got


def test_that_the_running_stack_shows_its_states_to_ros2_and_to_foxglove(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    forest = tmp_path / "forest.toml"
    forest.write_text(dump_forest(Forest(Bounds((-5.0, 5.0), (-5.0, 5.0), (0.0, 4.0)),
                                         (Trunk(2.0, 1.0, 0.2, 3.0), Trunk(-1.0, 3.0, 0.3, 3.0)))))
    port = free_loopback_port()
    config = StackConfig(endpoint=zenoh_endpoint, namespace=namespace, controller="pid",
                         forest=str(forest), log_dir=tmp_path / "logs", log_level="warning",
                         ros2_domain=0, foxglove_port=port)
    keys = Keys(namespace=namespace)
    with Supervisor(config) as supervisor:
        assert supervisor.wait_until_alive(60.0), supervisor.summary_lines()
        reader = open_session(ZenohConfig.for_client(zenoh_endpoint))
        try:
            states = States(reader.declare_subscriber(keys.vehicle_state,
                                                      zenoh.handlers.FifoChannel(1 << 20)))
            truths = States(reader.declare_subscriber(keys.vehicle_truth,
                                                      zenoh.handlers.FifoChannel(1 << 20)))
            poses = reader.declare_subscriber(POSE_KEY, zenoh.handlers.FifoChannel(1 << 16))
            # A view may show a state published before the reader's own subscription took
            # effect; only stamps after the first state the reader got are compared.
            first_state_ns, first_truth_ns = states.first_ns(30), truths.first_ns(30)
            ros: list[Any] = []
            deadline = time.monotonic() + 60
            while len(ros) < WANTED and time.monotonic() < deadline:
                if (sample := poses.try_recv()) is None:
                    time.sleep(0.01)
                    continue
                msg = TYPESTORE.deserialize_cdr(sample.payload.to_bytes(),
                                                "geometry_msgs/msg/PoseStamped")
                if _ns(msg.header.stamp) > first_state_ns:
                    ros.append(msg)
            tokens = _ros_tokens(zenoh_endpoint, 30)
            fox = asyncio.run(asyncio.wait_for(_foxglove(port, first_truth_ns), 60))
            sent_states = states.at({_ns(m.header.stamp) for m in ros}, 30)
            sent_truths = truths.at({t for t, _ in fox["/cf1/pose"]}, 30)
        finally:
            reader.close()

    assert len(ros) >= WANTED
    assert sorted(t.split("/")[5] for t in tokens) == ["MP", "MP", "MP", "NN"]
    assert {t.split("/")[9] for t in tokens if "/MP/" in t} == {"%tf", "%cf1%pose", "%cf1%odom"}
    for msg in ros:
        s = sent_states[_ns(msg.header.stamp)]
        p, q = msg.pose.position, msg.pose.orientation
        assert (p.x, p.y, p.z) == s.pos_world_m
        assert (q.x, q.y, q.z, q.w) == s.quat_world_xyzw
    for log_time, msg in fox["/cf1/pose"]:
        p = msg["pose"]["position"]
        assert (p["x"], p["y"], p["z"]) == sent_truths[log_time].pos_world_m
    trunks = [e for e in fox["/forest"][0][1]["entities"] if e["id"].startswith("trunk/")]
    assert [e["cylinders"][0]["pose"]["position"]["x"] for e in trunks] == [2.0, -1.0]
