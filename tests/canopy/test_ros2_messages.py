"""The ROS view's messages: RIHS01 hashes and CDR payloads against independent references.

The hashes are checked against published values (ROS 2 Jazzy's, as printed by ``ros2 topic
info -v`` and listed by rmw_zenoh's design document for ``std_msgs/String``) and against
``rosbags``' own REP-2011 implementation; the payloads against ``rosbags``' CDR reader and
writer (an implementation independent of ours).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from canopy.ros2 import messages as m

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

PUBLISHED_RIHS01 = {
    m.TIME: "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    m.HEADER: "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    m.POINT: "RIHS01_6963084842a9b04494d6b2941d11444708d892da2f4b09843b9c43f42a7f6881",
    m.QUATERNION: "RIHS01_8a765f66778c8ff7c8ab94afcc590a2ed5325a1d9a076ffff38fbce36f458684",
    m.VECTOR3: "RIHS01_cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
    m.POSE: "RIHS01_d501954e9476cea2996984e812054b68026ae0bfae789d9a10b23daf35cc90fa",
    m.TWIST: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    m.TRANSFORM: "RIHS01_beb83fbe698636351461f6f35d1abb20010c43d55374d81bd041f1ba2581fddc",
    m.POSE_WITH_COVARIANCE:
        "RIHS01_9a7c0fd234b7f45c6098745ecccd773ca1085670e64107135397aee31c02e1bb",
    m.TWIST_WITH_COVARIANCE:
        "RIHS01_49f574f033f095d8b6cd1beaca5ca7925e296e84af1716d16c89d38b059c8c18",
    m.TRANSFORM_STAMPED:
        "RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206",
    m.POSE_STAMPED: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    m.ODOMETRY: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    m.TF_MESSAGE: "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}
"""ROS 2 Jazzy's RIHS01 hashes of every type the view describes, as published."""

STRING_RIHS01 = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
"""``std_msgs/msg/String``: the example hash of rmw_zenoh's docs/design.md."""

T_NS = 12 * m.NS_PER_S + 340_000_000
POS = (1.25, -0.5, 1.75)
QUAT = (0.0, 0.0, math.sin(0.3), math.cos(0.3))


@pytest.mark.parametrize("type_name", sorted(m.TYPE_FIELDS))
def test_that_each_type_hash_is_the_published_jazzy_hash(type_name: str) -> None:
    assert m.rihs01(type_name) == PUBLISHED_RIHS01[type_name]


@pytest.mark.parametrize("type_name", sorted(m.TYPE_FIELDS))
def test_that_each_type_hash_equals_the_rosbags_rep2011_hash(type_name: str) -> None:
    assert m.rihs01(type_name) == TYPESTORE.hash_rihs01(type_name)


def test_that_the_hash_recipe_gives_rmw_zenohs_documented_string_hash(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(m.TYPE_FIELDS, "std_msgs/msg/String", (m.Field("data", m.STRING),))

    assert m.rihs01("std_msgs/msg/String") == STRING_RIHS01


def test_that_the_published_types_carry_dds_names_and_hashes() -> None:
    assert m.POSE_STAMPED_TYPE.dds_name == "geometry_msgs::msg::dds_::PoseStamped_"
    assert m.ODOMETRY_TYPE.dds_name == "nav_msgs::msg::dds_::Odometry_"
    assert m.TF_MESSAGE_TYPE.dds_name == "tf2_msgs::msg::dds_::TFMessage_"
    assert m.TF_MESSAGE_TYPE.type_hash == PUBLISHED_RIHS01[m.TF_MESSAGE]


def _stamp() -> object:
    return TYPESTORE.types[m.TIME](sec=12, nanosec=340_000_000)


def _header(frame_id: str) -> object:
    return TYPESTORE.types[m.HEADER](stamp=_stamp(), frame_id=frame_id)


def _pose() -> object:
    t = TYPESTORE.types
    return t[m.POSE](position=t[m.POINT](*POS), orientation=t[m.QUATERNION](*QUAT))


def test_that_a_pose_stamped_is_byte_for_byte_rosbags_cdr() -> None:
    ours = m.pose_stamped(T_NS, "world", POS, QUAT)
    msg = TYPESTORE.types[m.POSE_STAMPED](header=_header("world"), pose=_pose())

    assert ours == bytes(TYPESTORE.serialize_cdr(msg, m.POSE_STAMPED))
    back = TYPESTORE.deserialize_cdr(ours, m.POSE_STAMPED)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (12, 340_000_000)
    assert back.header.frame_id == "world"
    p, q = back.pose.position, back.pose.orientation
    assert (p.x, p.y, p.z, q.x, q.y, q.z, q.w) == (*POS, *QUAT)


def test_that_an_odometry_is_byte_for_byte_rosbags_cdr() -> None:
    t = TYPESTORE.types
    pose_cov = tuple(float(i) for i in range(36))
    ours = m.odometry(T_NS, "world", "cf1/base_link", pos=POS, quat_xyzw=QUAT,
                      linear_m_s=(0.1, 0.2, 0.3), angular_rad_s=(0.4, 0.5, 0.6),
                      pose_covariance=pose_cov)
    msg = t[m.ODOMETRY](
        header=_header("world"), child_frame_id="cf1/base_link",
        pose=t[m.POSE_WITH_COVARIANCE](pose=_pose(), covariance=np.array(pose_cov)),
        twist=t[m.TWIST_WITH_COVARIANCE](
            twist=t[m.TWIST](linear=t[m.VECTOR3](0.1, 0.2, 0.3),
                             angular=t[m.VECTOR3](0.4, 0.5, 0.6)),
            covariance=np.zeros(36)))

    assert ours == bytes(TYPESTORE.serialize_cdr(msg, m.ODOMETRY))
    back = TYPESTORE.deserialize_cdr(ours, m.ODOMETRY)
    assert back.child_frame_id == "cf1/base_link"
    assert back.pose.covariance.tolist() == list(pose_cov)
    assert back.twist.twist.angular.z == 0.6


def test_that_a_tf_message_of_two_transforms_is_byte_for_byte_rosbags_cdr() -> None:
    t = TYPESTORE.types
    frames = [m.Transform(T_NS, "world", "cf1/base_link", POS, QUAT),
              m.Transform(T_NS + 5, "world", "cf2/base_link", (0.0, 1.0, 2.0), (0, 0, 0, 1.0))]
    ours = m.tf_message(frames)
    msg = t[m.TF_MESSAGE](transforms=[
        t[m.TRANSFORM_STAMPED](
            header=t[m.HEADER](stamp=t[m.TIME](sec=f.t_ns // m.NS_PER_S,
                                               nanosec=f.t_ns % m.NS_PER_S),
                               frame_id=f.parent),
            child_frame_id=f.child,
            transform=t[m.TRANSFORM](translation=t[m.VECTOR3](*f.translation_m),
                                     rotation=t[m.QUATERNION](*f.rotation_xyzw)))
        for f in frames])

    assert ours == bytes(TYPESTORE.serialize_cdr(msg, m.TF_MESSAGE))
    back = TYPESTORE.deserialize_cdr(ours, m.TF_MESSAGE)
    assert [tf.child_frame_id for tf in back.transforms] == ["cf1/base_link", "cf2/base_link"]


def test_that_a_stamp_outside_builtin_time_is_refused() -> None:
    with pytest.raises(ValueError, match="does not fit"):
        m.split_stamp(-1)
    with pytest.raises(ValueError, match="does not fit"):
        m.split_stamp(2**31 * m.NS_PER_S)
    with pytest.raises(ValueError, match="36 entries"):
        m.odometry(0, "world", "b", pos=POS, quat_xyzw=QUAT, linear_m_s=POS,
                   angular_rad_s=POS, pose_covariance=(0.0,))
