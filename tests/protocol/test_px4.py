"""The MAVLink/PX4 profile of protocol/px4.py: mode round trips, the ArduCopter table, ids."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from protocol import px4
from protocol.setpoints import (
    ASSURANCE_MAX_POS_ERR_M,
    GROUND_TRUST_MARGIN_M,
    OFFBOARD_TRUST_RADIUS_M,
    ground_trust_radius_m,
)


@pytest.mark.parametrize("mode", px4.SUPPORTED_PX4_MODES)
def test_that_every_offered_mode_round_trips_through_the_custom_mode(mode: px4.Px4Mode) -> None:
    custom = px4.encode_px4_custom_mode(mode)
    assert custom == (mode.main << 16) | (mode.sub << 24)
    assert px4.decode_px4_custom_mode(custom) == mode
    assert px4.supported_px4_mode(mode) == mode
    assert px4.decode_do_set_mode(1, mode.main, mode.sub) == mode


def test_that_the_custom_mode_values_are_px4s() -> None:
    assert px4.encode_px4_custom_mode(px4.PX4_AUTO_LOITER) == 0x03040000  # MAVProxy's 50593792
    assert px4.encode_px4_custom_mode(px4.PX4_OFFBOARD) == 0x00060000
    assert px4.decode_px4_custom_mode(0x02040000) == px4.PX4_AUTO_TAKEOFF


def test_that_modes_not_offered_decode_to_none_and_manual_ones_to_hold() -> None:
    assert px4.supported_px4_mode(px4.Px4Mode(px4.Px4Main.AUTO, px4.Px4AutoSub.MISSION)) \
        == px4.PX4_AUTO_MISSION
    assert px4.supported_px4_mode(px4.Px4Mode(px4.Px4Main.AUTO, px4.Px4AutoSub.READY)) is None
    assert px4.supported_px4_mode(px4.Px4Mode(px4.Px4Main.MANUAL)) is None
    assert px4.supported_px4_mode(px4.Px4Mode(px4.Px4Main.POSCTL)) == px4.PX4_AUTO_LOITER
    assert px4.supported_px4_mode(px4.Px4Mode(px4.Px4Main.OFFBOARD, 3)) == px4.PX4_OFFBOARD


@pytest.mark.parametrize(("number", "mode"), sorted(px4.ARDUCOPTER_AS_PX4.items()))
def test_that_the_arducopter_table_decodes_under_both_profiles(number: int,
                                                              mode: px4.Px4Mode) -> None:
    assert mode in px4.SUPPORTED_PX4_MODES
    assert px4.decode_do_set_mode(1, number, 0, profile="ardupilot") == mode
    if number not in (px4.Px4Main.AUTO, px4.Px4Main.OFFBOARD, px4.Px4Main.POSCTL):
        assert px4.decode_do_set_mode(1, number, 0, profile="px4") == mode  # ArduCopter-only


def test_that_do_set_mode_needs_the_custom_flag_and_whole_numbers() -> None:
    assert px4.decode_do_set_mode(0, 6, 0) is None
    assert px4.decode_do_set_mode(1, 6.5, 0) is None
    assert px4.decode_do_set_mode(1, float("nan"), 0) is None
    with pytest.raises(ValueError, match="profile"):
        px4.decode_do_set_mode(1, 4, 3, profile="inav")


def test_that_the_command_names_are_pymavlinks_numbers() -> None:
    for cmd in px4.MavCmd:
        assert cmd.value == getattr(mavlink, f"MAV_CMD_{cmd.name}")
    assert px4.MavCmd.COMPONENT_ARM_DISARM == 400 and px4.MavCmd.DO_SET_MODE == 176
    assert [r.value for r in px4.MavResult] == list(range(7))


def test_that_frame_msg_id_reads_v1_and_v2_headers() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = mav.command_long_encode(1, 1, px4.MavCmd.NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
    assert px4.frame_msg_id(frame) == mavlink.MAVLINK_MSG_ID_COMMAND_LONG
    assert px4.frame_msg_id(bytes([px4.MAVLINK1_MAGIC, 9, 0, 1, 1, 0])) == 0
    assert px4.frame_msg_id(b"junk") is None


def test_that_select_frames_keeps_the_wanted_whole_frames_in_order() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mav.heartbeat_encode(2, 12, 29, 0, 4).pack(mav)
    att = mav.attitude_encode(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(mav)
    text = mav.statustext_encode(6, b"hello").pack(mav)
    wanted = frozenset((mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_STATUSTEXT))

    assert px4.select_frames(att + hb + att + text, wanted) == hb + text
    assert px4.select_frames(att + att, wanted) == b""  # nothing wanted: nothing to parse
    assert px4.select_frames(b"", wanted) == b""
    assert px4.select_frames(hb + att[:7], wanted) is None  # a torn frame: parse it all
    assert px4.select_frames(b"junk" + hb, wanted) is None  # bytes before a frame: likewise


def test_that_the_crash_signal_is_a_heartbeat_status_latched_over_the_arming_state() -> None:
    assert px4.heartbeat_system_status(armed=True, crashed=False) == mavlink.MAV_STATE_ACTIVE
    assert px4.heartbeat_system_status(armed=False, crashed=False) == mavlink.MAV_STATE_STANDBY
    crashed = px4.heartbeat_system_status(armed=False, crashed=True)
    assert crashed == mavlink.MAV_STATE_EMERGENCY and px4.is_crash_status(crashed)
    assert not px4.is_crash_status(mavlink.MAV_STATE_ACTIVE)
    assert px4.heartbeat_base_mode(False) == 29 and px4.heartbeat_base_mode(True) == 29 | 128
    assert px4.is_armed(29 | 128) and not px4.is_armed(29)


def test_that_param_ids_decode_from_padded_bytes_and_str() -> None:
    assert px4.param_id_str(b"OFB_TRUST_RAD\x00\x00\x00") == "OFB_TRUST_RAD"
    assert px4.param_id_str("MIS_TAKEOFF_ALT") == "MIS_TAKEOFF_ALT"


def test_that_the_three_radii_nest() -> None:
    assert ground_trust_radius_m() == OFFBOARD_TRUST_RADIUS_M - GROUND_TRUST_MARGIN_M == 2.0
    assert ground_trust_radius_m() < OFFBOARD_TRUST_RADIUS_M < ASSURANCE_MAX_POS_ERR_M
    assert ground_trust_radius_m(3.0) == 2.5
    assert 0.0 < ground_trust_radius_m(0.4) == 0.2
    with pytest.raises(ValueError):
        ground_trust_radius_m(0.0)


def test_that_the_setpoint_masks_are_mavsdks_and_each_says_what_it_uses() -> None:
    # MAVSDK offboard_impl.cpp: set_position_ned, set_velocity_ned, set_position_velocity_ned,
    # set_position_velocity_acceleration_ned (LOCAL_NED), set_velocity_body (BODY_NED).
    assert (px4.TYPE_MASK_POSITION_YAW, px4.TYPE_MASK_VELOCITY_YAW,
            px4.TYPE_MASK_POSITION_VELOCITY_YAW,
            px4.TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW,
            px4.TYPE_MASK_VELOCITY_YAW_RATE) == (2552, 2503, 2496, 2048, 1479)
    assert len(px4.SETPOINT_TYPE_MASKS) == 10
    for mask, used in px4.SETPOINT_TYPE_MASKS.items():
        assert px4.type_mask_of(used) == mask
        assert used.position or used.velocity
        # both yaw fields only in the full setpoint (yaw + its rate as feed-forward)
        assert not (used.yaw and used.yaw_rate) or mask == px4.TYPE_MASK_FULL == 0
    assert px4.type_mask_of(px4.SetpointFields(False, False, False, False, False)) == 0xDFF
