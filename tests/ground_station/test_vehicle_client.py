"""The ground-side MAVLink client core, against frames a vehicle would send."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from ground_station.vehicle_client import VehicleClient


def _vehicle() -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    return mav


def _decode(frame: bytes) -> mavlink2.MAVLink_message:
    mav = _vehicle()
    return mav.parse_char(frame)


def test_that_telemetry_is_converted_to_enu_and_sim_time() -> None:
    sut = VehicleClient()
    veh = _vehicle()
    sut.feed(veh.local_position_ned_encode(12_340, 2.0, 1.0, -1.5, 0.2, 0.1, -0.3).pack(veh), 5.0)
    sut.feed(veh.attitude_encode(12_350, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(veh), 5.0)
    custom = (6 << 16)
    sut.feed(veh.heartbeat_encode(2, 12, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
                                  | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom, 4)
             .pack(veh), 5.1)
    tel = sut.telemetry
    assert tel.pos_world_m == (1.0, 2.0, 1.5)
    assert tel.vel_world_m_s == pytest.approx((0.1, 0.2, 0.3), abs=1e-6)  # float32 fields
    assert tel.t_sim_s == 12.35
    assert tel.yaw_enu_rad == pytest.approx(math.pi / 2)  # NED yaw 0 (north) is ENU +90°
    assert tel.armed and tel.in_offboard
    assert tel.last_heartbeat_wall_s == 5.1


def test_that_setpoints_use_position_yaw_mask_in_local_ned() -> None:
    sut = VehicleClient()
    msg = _decode(sut.setpoint((1.0, 2.0, 3.0), 0.0, t_sim_s=4.5))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.type_mask, msg.coordinate_frame) == (2552, mavlink2.MAV_FRAME_LOCAL_NED)
    assert (msg.x, msg.y, msg.z) == (2.0, 1.0, -3.0)
    assert abs(msg.yaw - math.pi / 2) < 1e-6
    assert msg.time_boot_ms == 4500 and (msg.target_system, msg.target_component) == (1, 1)


def test_that_commands_are_encoded_as_px4_expects_and_acks_recorded() -> None:
    sut = VehicleClient()
    mode = _decode(sut.set_mode_offboard())
    assert mode.command == mavlink2.MAV_CMD_DO_SET_MODE
    assert (mode.param1, mode.param2, mode.param3) == (1.0, 6.0, 0.0)
    arm = _decode(sut.arm())
    assert arm.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and arm.param1 == 1.0
    takeoff = _decode(sut.takeoff())
    assert math.isnan(takeoff.param7)
    veh = _vehicle()
    sut.feed(veh.command_ack_encode(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0).pack(veh), 1.0)
    assert sut.acks[mavlink2.MAV_CMD_COMPONENT_ARM_DISARM] == 0
    sut.arm()  # a new request forgets the old ack
    assert mavlink2.MAV_CMD_COMPONENT_ARM_DISARM not in sut.acks


def test_that_garbage_and_other_systems_are_ignored() -> None:
    sut = VehicleClient()
    assert sut.feed(b"\xfd\x09garbage-not-a-frame", 1.0) == []
    other = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    sut.feed(other.local_position_ned_encode(1, 9.0, 9.0, -9.0, 0, 0, 0).pack(other), 1.0)
    assert sut.telemetry.pos_world_m is None


def test_that_feed_forward_setpoints_carry_ned_velocity_and_acceleration() -> None:
    sut = VehicleClient()
    pos, vel, acc = (1.0, 2.0, 3.0), (0.3, -0.2, 0.1), (0.5, 0.25, -0.75)

    msg = _decode(sut.setpoint(pos, 0.0, t_sim_s=4.5, vel_world_m_s=vel, acc_world_m_s2=acc))

    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    # MAVSDK's set_position_velocity_acceleration_ned: only the yaw rate ignored (2048).
    assert msg.type_mask == mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE == 2048
    assert msg.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
    assert not msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET  # an acceleration
    assert (msg.x, msg.y, msg.z) == (2.0, 1.0, -3.0)
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((-0.2, 0.3, -0.1), abs=1e-7)  # N, E, D
    assert (msg.afx, msg.afy, msg.afz) == pytest.approx((0.25, 0.5, 0.75), abs=1e-7)
    assert abs(msg.yaw - math.pi / 2) < 1e-6 and msg.yaw_rate == 0.0
    assert msg.time_boot_ms == 4500
    with pytest.raises(ValueError, match="both"):
        sut.setpoint(pos, 0.0, t_sim_s=4.5, vel_world_m_s=vel)


def test_that_a_setpoint_is_stamped_with_its_sim_time_to_the_millisecond() -> None:
    sut = VehicleClient()
    for ms in (1_001, 1_003, 2_500):  # ms / 1000 * 1000 falls just below 1001 and 1003
        assert _decode(sut.setpoint((0.0, 0.0, 1.0), 0.0, t_sim_s=ms / 1000)).time_boot_ms == ms


def test_that_a_yaw_rate_makes_the_full_setpoint_with_the_ned_rate() -> None:
    sut = VehicleClient()
    msg = _decode(sut.setpoint((1.0, 2.0, 3.0), 0.0, t_sim_s=1.0, vel_world_m_s=(0.1, 0, 0),
                               acc_world_m_s2=(0, 0, 0), yaw_rate_enu_rad_s=0.4))
    assert msg.type_mask == 0  # every field used: yaw and its rate, as PX4 takes them
    assert msg.yaw_rate == pytest.approx(-0.4)  # ENU counter-clockwise = NED negative


def test_that_with_the_vehicle_key_every_command_is_signed_so_the_vehicle_verifies_it() -> None:
    import hashlib
    import time

    from protocol.px4 import signing_timestamp

    key = hashlib.sha256(b"mission key").digest()
    sut = VehicleClient()
    sut.use_signing(key, time.time())
    vehicle = _vehicle()
    vehicle.signing.secret_key = key
    vehicle.signing.timestamp = signing_timestamp(time.time())
    for frame in (sut.arm(), sut.heartbeat(), sut.param_set("MIS_TAKEOFF_ALT", 1.0)):
        assert frame[2] & mavlink2.MAVLINK_IFLAG_SIGNED
        assert vehicle.decode(bytearray(frame))._signed  # verified with the key
    other = _vehicle()
    other.signing.secret_key = hashlib.sha256(b"another key").digest()
    with pytest.raises(mavlink2.MAVError, match="signature"):
        other.decode(bytearray(sut.arm()))
    sut.use_signing(None, time.time())
    assert not sut.arm()[2] & mavlink2.MAVLINK_IFLAG_SIGNED
    with pytest.raises(ValueError, match="32 bytes"):
        sut.use_signing(b"short", time.time())
