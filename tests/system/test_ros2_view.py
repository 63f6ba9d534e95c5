"""The ROS 2 view on loopback Zenoh, read back by subscribers that share none of its code.

A hub router, a peer that publishes vehicle states as ``sim_bridge`` does, the bridge, and
two independent readers: a plain Zenoh client that decodes the CDR with ``rosbags``, and
``zenoh-ros2-sdk`` (a pure-Python rmw_zenoh peer tested by its authors against ROS 2 Jazzy),
which computes the type hash from the ``.msg`` definitions on its own, so a wrong hash would
leave it without a single sample. Multicast scouting is off; everything is on 127.0.0.1.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from canopy.ros2.rmw_zenoh import Attachment
from canopy.ros2_bridge import NODE_NAME, Ros2Bridge
from protocol.codec import encode
from protocol.frames import quat_xyzw_from_yaw_rad_scalar, rotate_vector_inverse_xyzw_scalar
from protocol.keys import Keys
from protocol.messages import VehicleState
from protocol.session import ZenohConfig, open_session

pytestmark = pytest.mark.system

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

POSE_KEY = ("0/cf1/pose/geometry_msgs::msg::dds_::PoseStamped_/"
            "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")
ODOM_KEY = ("0/cf1/odom/nav_msgs::msg::dds_::Odometry_/"
            "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0")
TF_KEY = ("0/tf/tf2_msgs::msg::dds_::TFMessage_/"
          "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087")
"""The data keys a ROS 2 Jazzy subscriber on rmw_zenoh declares, written out by hand."""

WANTED = 5
"""Samples each reader waits for."""


def state(step: int) -> VehicleState:
    """A distinct state per tick: moving, turning, tilted."""
    t = step * 0.01
    yaw = 0.1 + 0.01 * step
    qz = quat_xyzw_from_yaw_rad_scalar(yaw)
    tilt = math.sin(0.05)
    q = (tilt * qz[3], 0.0, qz[2] * math.cos(0.05), qz[3] * math.cos(0.05))
    return VehicleState(step_id=step, t_sim_s=t, pos_world_m=(0.5 + t, -1.0 + 0.5 * t, 1.2),
                        vel_world_m_s=(1.0, 0.5, -0.1), quat_world_xyzw=q,
                        omega_body_rad_s=(0.01, -0.02, 0.03), motor_rpm=(15000.0,) * 4)


@pytest.fixture
def hub(zenoh_endpoint: str) -> Iterator[zenoh.Session]:
    session = open_session(ZenohConfig.for_hub(zenoh_endpoint))
    yield session
    session.close()


@pytest.fixture
def bridge(hub: zenoh.Session, zenoh_endpoint: str, namespace: str
           ) -> Iterator[Ros2Bridge]:
    session = open_session(ZenohConfig.for_client(zenoh_endpoint))  # as its main() does
    view = Ros2Bridge(session, namespace, ["cf1"])
    stop = threading.Event()
    thread = threading.Thread(target=view.run, args=(stop,), daemon=True)
    thread.start()
    yield view
    stop.set()
    thread.join(timeout=10)
    view.close()
    session.close()


class Vehicle:
    """Publishes states at about 100 Hz of wall time from a thread, like sim_bridge."""

    def __init__(self, endpoint: str, namespace: str) -> None:
        self.session = open_session(ZenohConfig.for_stack(endpoint))
        self.publisher = self.session.declare_publisher(Keys(namespace, "cf1").vehicle_state)
        self.sent: dict[int, VehicleState] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        step = 0
        while not self._stop.is_set():
            s = state(step)
            self.sent[round(s.t_sim_s * 1e9)] = s
            self.publisher.put(encode(s))
            step += 1
            self._stop.wait(0.01)

    def __enter__(self) -> Vehicle:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.session.close()


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def test_that_an_independent_reader_gets_poses_odometry_and_tf_of_the_vehicle_state(
        bridge: Ros2Bridge, zenoh_endpoint: str, namespace: str) -> None:
    reader = open_session(ZenohConfig.for_client(zenoh_endpoint))
    got: dict[str, list[zenoh.Sample]] = {POSE_KEY: [], ODOM_KEY: [], TF_KEY: []}
    subs = [reader.declare_subscriber(key, got[key].append) for key in got]
    try:
        with Vehicle(zenoh_endpoint, namespace) as vehicle:
            wait_for(lambda: all(len(v) >= WANTED for v in got.values()), 30,
                     f"{WANTED} samples on each topic")
        poses = [TYPESTORE.deserialize_cdr(s.payload.to_bytes(), "geometry_msgs/msg/PoseStamped")
                 for s in got[POSE_KEY]]
        for msg in poses:
            sent = vehicle.sent[stamp_ns(msg.header.stamp)]
            p, q = msg.pose.position, msg.pose.orientation
            assert msg.header.frame_id == "world"
            assert (p.x, p.y, p.z) == sent.pos_world_m
            assert (q.x, q.y, q.z, q.w) == sent.quat_world_xyzw

        for sample in got[ODOM_KEY]:
            odom = TYPESTORE.deserialize_cdr(sample.payload.to_bytes(), "nav_msgs/msg/Odometry")
            sent = vehicle.sent[stamp_ns(odom.header.stamp)]
            lin, ang = odom.twist.twist.linear, odom.twist.twist.angular
            assert (odom.header.frame_id, odom.child_frame_id) == ("world", "cf1/base_link")
            assert odom.pose.pose.position.x == sent.pos_world_m[0]
            assert (lin.x, lin.y, lin.z) == pytest.approx(
                rotate_vector_inverse_xyzw_scalar(sent.quat_world_xyzw, sent.vel_world_m_s))
            assert (ang.x, ang.y, ang.z) == sent.omega_body_rad_s

        for sample in got[TF_KEY]:
            (tf,) = TYPESTORE.deserialize_cdr(sample.payload.to_bytes(),
                                              "tf2_msgs/msg/TFMessage").transforms
            sent = vehicle.sent[stamp_ns(tf.header.stamp)]
            assert (tf.header.frame_id, tf.child_frame_id) == ("world", "cf1/base_link")
            t = tf.transform.translation
            assert (t.x, t.y, t.z) == sent.pos_world_m

        attachments = [Attachment.decode(s.attachment.to_bytes()) for s in got[POSE_KEY]]
        sequence = [a.sequence_number for a in attachments]
        assert sequence == list(range(sequence[0], sequence[0] + len(sequence)))
        assert len({a.gid for a in attachments}) == 1
        assert all(abs(a.source_timestamp_ns - time.time_ns()) < 600 * 10**9 for a in attachments)
    finally:
        for sub in subs:
            sub.undeclare()
        reader.close()


def test_that_the_liveliness_tokens_have_rmw_zenohs_documented_form(
        hub: zenoh.Session, bridge: Ros2Bridge) -> None:
    zid = bridge.node.name.zid
    node = f"@ros2_lv/0/{zid}/0/0/NN/%/%/{NODE_NAME}"
    expected = {
        node,
        f"@ros2_lv/0/{zid}/0/1/MP/%/%/{NODE_NAME}/%tf/{TF_KEY.split('/', 2)[2]}/::,100:,:,:,,",
        f"@ros2_lv/0/{zid}/0/2/MP/%/%/{NODE_NAME}/%cf1%pose/{POSE_KEY.split('/', 3)[3]}"
        "/::,10:,:,:,,",
        f"@ros2_lv/0/{zid}/0/3/MP/%/%/{NODE_NAME}/%cf1%odom/{ODOM_KEY.split('/', 3)[3]}"
        "/::,10:,:,:,,",
    }
    found: set[str] = set()

    def tokens() -> bool:
        found.clear()
        found.update(str(r.ok.key_expr) for r in hub.liveliness().get("@ros2_lv/0/**",
                                                                       timeout=2.0)
                     if r.ok is not None)
        return found >= expected

    wait_for(tokens, 30, "the node's and publishers' liveliness tokens")
    assert found == expected


def test_that_a_ros_peer_linked_only_to_the_router_sees_the_tokens(
        bridge: Ros2Bridge, zenoh_endpoint: str) -> None:
    peer = open_session(ZenohConfig(mode="peer", connect=(zenoh_endpoint,),
                                    gossip_scouting=False))
    seen: set[str] = set()
    try:
        sub = peer.liveliness().declare_subscriber(
            "@ros2_lv/0/**", lambda s: seen.add(str(s.key_expr)), history=True)
        wait_for(lambda: len(seen) >= 4, 30, "the four tokens at a peer behind the router")
        sub.undeclare()
    finally:
        peer.close()
    assert {key.split("/")[5] for key in seen} == {"NN", "MP"}


def _write_msg_files(root: Path) -> None:
    """The ``.msg`` files of the three types and everything they nest (from rosbags)."""
    for name in ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry",
                 "tf2_msgs/msg/TFMessage"):
        text, _ = TYPESTORE.generate_msgdef(name, ros_version=2)
        sections = text.split("=" * 80 + "\n")
        for i, section in enumerate(sections):
            if i == 0:
                type_name, body = name, section
            else:
                header, body = section.split("\n", 1)
                package, short = header.removeprefix("MSG: ").split("/")
                type_name = f"{package}/msg/{short}"
            path = root.joinpath(*type_name.split("/")).with_suffix(".msg")
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body)


def test_that_zenoh_ros2_sdk_lists_the_topics_and_receives_the_pose(
        bridge: Ros2Bridge, zenoh_endpoint: str, namespace: str, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import zenoh_ros2_sdk.message_registry as registry
    from zenoh_ros2_sdk import ROS2Subscriber, ZenohSession, get_topic_names_and_types

    _write_msg_files(tmp_path)
    monkeypatch.setattr(registry, "_registry", registry.MessageRegistry(str(tmp_path)))
    monkeypatch.setenv("ZENOH_CONFIG_OVERRIDE", 'listen/endpoints=["tcp/127.0.0.1:0"]')
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    port = int(zenoh_endpoint.rsplit(":", 1)[1])
    poses: list[Any] = []
    subscriber = ROS2Subscriber("/cf1/pose", "geometry_msgs/msg/PoseStamped", poses.append,
                                router_ip="127.0.0.1", router_port=port)
    try:
        assert subscriber.keyexpr == POSE_KEY
        with Vehicle(zenoh_endpoint, namespace) as vehicle:
            wait_for(lambda: len(poses) >= WANTED, 30, f"{WANTED} poses at zenoh-ros2-sdk")
        topics: dict[str, list[str]] = {}

        def listed() -> bool:
            # A peer's liveliness query now and then comes back empty at once with zenoh
            # 1.10.2 (also between two plain peers); ask again, as `ros2 topic list` would.
            topics.update(get_topic_names_and_types(router_ip="127.0.0.1", router_port=port,
                                                    timeout=2.0))
            return {"/cf1/pose", "/cf1/odom", "/tf"} <= set(topics)

        wait_for(listed, 30, "zenoh-ros2-sdk to list the three topics")
        for msg in poses:
            sent = vehicle.sent[stamp_ns(msg.header.stamp)]
            p = msg.pose.position
            assert (p.x, p.y, p.z) == sent.pos_world_m
        assert topics["/cf1/pose"] == ["geometry_msgs/msg/PoseStamped"]
        assert topics["/cf1/odom"] == ["nav_msgs/msg/Odometry"]
        assert topics["/tf"] == ["tf2_msgs/msg/TFMessage"]
    finally:
        subscriber.close()
        ZenohSession.get_instance().close()


def test_that_a_malformed_state_is_counted_and_the_bridge_goes_on(
        bridge: Ros2Bridge, zenoh_endpoint: str, namespace: str) -> None:
    session = open_session(ZenohConfig.for_stack(zenoh_endpoint))
    try:
        publisher = session.declare_publisher(Keys(namespace, "cf1").vehicle_state)
        wait_for(lambda: (publisher.put(b"\x93not msgpack"), bridge.malformed.count >= 1)[1],
                 30, "the malformed sample to be counted")
        wait_for(lambda: (publisher.put(encode(state(7))), bridge.published["cf1"] >= 1)[1],
                 30, "a good state to be published after it")
    finally:
        session.close()
