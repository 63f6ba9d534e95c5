"""rmw_zenoh's naming, liveliness tokens, QoS strings and attachment, against the published design.

The expected strings are the examples of rmw_zenoh's ``docs/design.md`` (Jazzy), reproduced
field for field; the attachment is checked against Zenoh's own serializer (``zenoh.ext``,
which rmw_zenoh uses to write it) and against ``zenoh-ros2-sdk``'s reader.
"""

from __future__ import annotations

import pytest
import zenoh.ext
from zenoh_ros2_sdk.attachment import Attachment as SdkAttachment
from zenoh_ros2_sdk.entity import EndpointEntity, EntityKind, NodeEntity
from zenoh_ros2_sdk.keyexpr import endpoint_liveliness_keyexpr, node_liveliness_keyexpr
from zenoh_ros2_sdk.qos import QosDurability, QosProfile, QosReliability

from canopy.ros2.messages import POSE_STAMPED_TYPE, RosType
from canopy.ros2.rmw_zenoh import (
    TRANSIENT_LOCAL,
    Attachment,
    NodeName,
    Qos,
    gid_of,
    mangle,
    topic_key,
)

STRING = RosType("std_msgs/msg/String", "std_msgs::msg::dds_::String_",
                 "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")


def test_that_topic_keys_follow_the_design_examples() -> None:
    assert topic_key(0, "/chatter", STRING) == (
        "0/chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
    assert topic_key(0, "/robot1/chatter", STRING).startswith("0/robot1/chatter/std_msgs::")
    assert topic_key(2, "/cf1/pose", POSE_STAMPED_TYPE) == (
        "2/cf1/pose/geometry_msgs::msg::dds_::PoseStamped_/"
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")


def test_that_liveliness_tokens_reproduce_the_design_examples() -> None:
    listener = NodeName(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener")
    talker = NodeName(2, "8b20917502ee955ac4476e0266340d5c", 0, "talker")

    assert listener.token() == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    assert talker.publisher_token(10, "/chatter", STRING, Qos(depth=7)) == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        "std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")


def test_that_the_tokens_match_zenoh_ros2_sdks_builder() -> None:
    ours = NodeName(0, "1a2b", 3, "canopy_ros2_bridge")
    node = NodeEntity(domain_id=0, session_id="1a2b", node_id=3,
                      node_name="canopy_ros2_bridge")
    endpoint = EndpointEntity(node=node, entity_id=4, kind=EntityKind.PUBLISHER,
                              name="/cf1/pose", dds_type_name=POSE_STAMPED_TYPE.dds_name,
                              type_hash=POSE_STAMPED_TYPE.type_hash, qos=Qos().token())

    assert ours.token() == node_liveliness_keyexpr(node)
    assert ours.publisher_token(4, "/cf1/pose", POSE_STAMPED_TYPE, Qos()) == \
        endpoint_liveliness_keyexpr(endpoint)


@pytest.mark.parametrize(("qos", "text"), [
    (Qos(depth=10), "::,10:,:,:,,"),
    (Qos(depth=100), "::,100:,:,:,,"),
    (Qos(depth=42), "::,:,:,:,,"),
    (Qos(durability=TRANSIENT_LOCAL, depth=1), ":1:,1:,:,:,,"),
    (Qos(reliability=2, depth=5), "2::,5:,:,:,,"),
])
def test_that_qos_strings_leave_rmw_zenohs_defaults_empty(qos: Qos, text: str) -> None:
    assert qos.token() == text


def test_that_zenoh_ros2_sdk_reads_our_qos_string() -> None:
    profile = QosProfile.decode(Qos(depth=10).token())

    assert (profile.reliability, profile.durability, profile.history_depth) == \
        (QosReliability.RELIABLE, QosDurability.VOLATILE, 10)


def test_that_the_attachment_is_zenohs_serialization_and_reads_back() -> None:
    gid = gid_of("@ros2_lv/0/ab/0/1/MP/%/%/n/%t/x/y/::,10:,:,:,,")
    data = Attachment(7, 1_700_000_000_123_456_789, gid).encode()

    reference = zenoh.ext.z_serialize((zenoh.ext.Int64(7),
                                       zenoh.ext.Int64(1_700_000_000_123_456_789), gid))
    assert data == reference.to_bytes()
    assert len(data) == 33
    sdk = SdkAttachment.from_bytes(data)
    assert (sdk.sequence_id, sdk.timestamp_ns, sdk.gid) == (7, 1_700_000_000_123_456_789, gid)
    assert Attachment.decode(data) == Attachment(7, 1_700_000_000_123_456_789, gid)


def test_that_a_bad_attachment_or_gid_is_refused() -> None:
    with pytest.raises(ValueError, match="16 bytes"):
        Attachment(1, 2, b"short").encode()
    with pytest.raises(ValueError, match="at least 17"):
        Attachment.decode(b"\x00" * 10)
    with pytest.raises(ValueError, match="GID length"):
        Attachment.decode(b"\x00" * 16 + b"\x08" + b"\x00" * 8)


def test_that_names_are_mangled_into_one_chunk() -> None:
    assert mangle("/") == "%"
    assert mangle("") == "%"
    assert mangle("/cf1/odom") == "%cf1%odom"
    assert gid_of("a") != gid_of("b")
    assert len(gid_of("a")) == 16
