"""Unit tests of the pure MAVLink endpoint with pymavlink-encoded frames and fake clocks.

A ``Gcs`` helper encodes frames as a ground station (255/190) would and decodes what the
endpoint answers; vehicle states are hand-made (no physics), sim and wall time are advanced
by hand.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from onboard.autopilot import Arm, Autopilot, AutopilotConfig, Mode
from onboard.controllers.pid import CascadedPidController
from onboard.mavlink import (
    CAPABILITIES,
    EndpointConfig,
    MavlinkEndpoint,
    signing_key_from_passphrase,
)
from onboard.mavlink.modes import px4_custom_mode
from protocol import frames
from protocol.airframe import CRAZYFLIE_21
from protocol.messages import VehicleState
from protocol.px4 import (
    SETPOINT_TYPE_MASKS,
    TYPE_MASK_POSITION,
    TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW_RATE,
    TYPE_MASK_POSITION_YAW,
    SetpointFields,
    type_mask_of,
)

REST_Z = CRAZYFLIE_21.collision_height_m / 2
WALL0 = 1.75e9  # a Unix time
NAN = float("nan")
FULL_POS, FULL_VEL, FULL_ACC = (1.0, 0.5, -1.0), (0.1, 0.2, -0.3), (0.01, 0.02, -0.03)
FULL_YAW, FULL_YAW_RATE = 0.5, 0.25  # NED, rad and rad/s


class Gcs:
    """A ground station's pymavlink encoder/decoder (system 255, component 190)."""

    def __init__(self, key: bytes | None = None, system: int = 255) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=190)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = int((WALL0 - 1420070400) * 1e5)

    def frame(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def decode(self, frames_: list[bytes]) -> list[mavlink.MAVLink_message]:
        out = []
        for f in frames_:
            msg = self.mav.decode(bytearray(f))
            out.append(msg)
        return out

    def cmd(self, command: int, *p: float, target: int = 1) -> bytes:
        params = list(p) + [0.0] * (7 - len(p))
        return self.frame(self.mav.command_long_encode(target, 1, command, 0, *params))

    def setpoint(self, x: float, y: float, z: float, *, yaw: float = 0.0,
                 mask: int = TYPE_MASK_POSITION_YAW, frame: int = 1) -> bytes:
        return self.frame(self.mav.set_position_target_local_ned_encode(
            0, 1, 1, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0))

    def full_setpoint(self, mask: int, frame: int, *, time_boot_ms: int = 0) -> bytes:
        """A setpoint with every field set (FULL_*), whichever the mask uses."""
        return self.frame(self.mav.set_position_target_local_ned_encode(
            time_boot_ms, 1, 1, frame, mask, *FULL_POS, *FULL_VEL, *FULL_ACC, FULL_YAW,
            FULL_YAW_RATE))


def state(step: int = 0, *, pos=(0.0, 0.0, REST_Z), yaw_enu: float = 0.0, tilt_rad: float = 0.0,
          vel=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0)) -> VehicleState:
    q = frames.quat_xyzw_from_euler_rad(tilt_rad, 0.0, yaw_enu)
    return VehicleState(step_id=step, t_sim_s=step * 0.01, pos_world_m=tuple(pos),
                        vel_world_m_s=tuple(vel), quat_world_xyzw=tuple(float(v) for v in q),
                        omega_body_rad_s=tuple(omega), motor_rpm=(0.0, 0.0, 0.0, 0.0),
                        in_contact=True)


class Rig:
    """Autopilot + endpoint + a GCS, with a step counter and a fake wall clock."""

    def __init__(self, key: bytes | None = None, config: EndpointConfig | None = None) -> None:
        self.pid = CascadedPidController()
        self.autopilot = Autopilot(self.pid, config=AutopilotConfig())
        if key is not None:
            config = EndpointConfig(signing_key=key)
        self.endpoint = MavlinkEndpoint(self.autopilot, config, pid_controllers=[self.pid],
                                        t_wall_s=WALL0)
        self.gcs = Gcs()
        self.step = 0
        self.wall = WALL0
        self.last_state: VehicleState | None = None

    def tick(self, s: VehicleState | None = None, dt_wall: float = 0.01) -> list:
        if s is None:
            s = state(self.step)
        self.last_state = s
        tick = self.autopilot.update(s, s.t_sim_s)
        self.step = s.step_id + 1
        self.wall += dt_wall
        return self.gcs.decode(self.endpoint.on_tick(s, tick, self.wall))

    def send(self, frame: bytes) -> list:
        return self.gcs.decode(self.endpoint.on_frame(frame, self.wall))

    def run(self, seconds: float, **kw) -> list:
        out = []
        for _ in range(round(seconds / 0.01)):
            out += self.tick(state(self.step, **kw))
        return out


def of_type(msgs: list, name: str) -> list:
    return [m for m in msgs if m.get_type() == name]


def acks(msgs: list) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in of_type(msgs, "COMMAND_ACK")]


# ----------------------------------------------------------------------------- telemetry


def test_that_the_heartbeat_is_px4_profile_and_paced_at_1_hz_of_wall_time() -> None:
    rig = Rig()
    msgs = rig.run(3.5)
    hbs = of_type(msgs, "HEARTBEAT")
    assert len(hbs) == 4
    hb = hbs[0]
    assert (hb.type, hb.autopilot, hb.base_mode, hb.system_status) == (2, 12, 29, 3)
    assert hb.custom_mode == 0x03040000
    assert hbs[0].get_srcSystem() == 1 and hbs[0].get_srcComponent() == 1
    # The sim may run 10x faster than the wall clock: heartbeats stay at 1 Hz of wall time.
    rig2 = Rig()
    out = []
    for _ in range(1000):
        out += rig2.tick(state(rig2.step), dt_wall=0.001)
    assert len(of_type(out, "HEARTBEAT")) == 1


def test_that_poll_keeps_the_heartbeat_flowing_without_any_state() -> None:
    rig = Rig()
    frames_ = []
    for i in range(30):
        frames_ += rig.endpoint.poll(WALL0 + i * 0.1)
    msgs = rig.gcs.decode(frames_)
    assert len(of_type(msgs, "HEARTBEAT")) == 3
    assert of_type(msgs, "ATTITUDE") == []  # nothing stateful before a state


def test_that_telemetry_is_converted_to_ned_frd_and_stamped_with_sim_time() -> None:
    rig = Rig()
    rig.tick(state(0))  # home = first position, at the origin
    s = state(250, pos=(1.0, 2.0, 3.0), yaw_enu=0.0, vel=(0.5, -0.25, 0.1),
              omega=(0.1, 0.2, 0.3))
    rig.wall += 10.0
    msgs = rig.tick(s)
    lp = of_type(msgs, "LOCAL_POSITION_NED")[0]
    assert (lp.x, lp.y, lp.z) == pytest.approx((2.0, 1.0, -3.0))
    assert (lp.vx, lp.vy, lp.vz) == pytest.approx((-0.25, 0.5, -0.1))
    assert lp.time_boot_ms == 2500
    att = of_type(msgs, "ATTITUDE")[0]
    assert att.yaw == pytest.approx(math.pi / 2)  # facing east
    assert (att.roll, att.pitch) == pytest.approx((0.0, 0.0), abs=1e-6)
    assert (att.rollspeed, att.pitchspeed, att.yawspeed) == pytest.approx((0.1, -0.2, -0.3))
    aq = of_type(msgs, "ATTITUDE_QUATERNION")[0]
    assert (aq.q1, aq.q2, aq.q3, aq.q4) == pytest.approx(
        (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)), abs=1e-6)
    gp = of_type(msgs, "GLOBAL_POSITION_INT")[0]
    assert gp.lat > 473977420 and gp.lon > 85455940  # north and east of the origin
    assert gp.lat - 473977420 == pytest.approx(2.0 / 6378137.0 * 180 / math.pi * 1e7, abs=1)
    assert gp.alt == 491000 and gp.relative_alt == round((3.0 - REST_Z) * 1000)
    assert gp.hdg == 9000
    assert of_type(msgs, "SYS_STATUS") and of_type(msgs, "EXTENDED_SYS_STATE")
    home = rig.gcs.decode(rig.endpoint.on_frame(
        rig.gcs.cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 242), rig.wall))
    hp = of_type(home, "HOME_POSITION")[0]
    assert (hp.latitude, hp.longitude, hp.altitude) == (473977420, 85455940, round(
        (488.0 + REST_Z) * 1000))
    origin = of_type(rig.gcs.decode(rig.endpoint.on_frame(
        rig.gcs.cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 49), rig.wall)), "GPS_GLOBAL_ORIGIN")[0]
    assert (origin.latitude, origin.longitude, origin.altitude) == (473977420, 85455940, 488000)


def test_that_sys_status_reports_prearm_and_geofence_health() -> None:
    rig = Rig()
    msgs = rig.run(0.3)
    health = of_type(msgs, "SYS_STATUS")[-1].onboard_control_sensors_health
    assert health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert health & mavlink.MAV_SYS_STATUS_GEOFENCE
    msgs = rig.run(0.5, tilt_rad=math.radians(30))
    health = of_type(msgs, "SYS_STATUS")[-1].onboard_control_sensors_health
    assert not health & mavlink.MAV_SYS_STATUS_PREARM_CHECK


# ----------------------------------------------------------------------------- commands


def test_that_arm_is_acked_and_the_heartbeat_shows_it() -> None:
    rig = Rig()
    rig.tick()
    msgs = rig.send(rig.gcs.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    ack = of_type(msgs, "COMMAND_ACK")[0]
    assert (ack.command, ack.result) == (400, 0)
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert rig.autopilot.armed
    hb = of_type(rig.run(1.1), "HEARTBEAT")[-1]
    assert hb.base_mode == 29 | 128 and hb.system_status == 4


def test_that_a_crash_is_reported_in_the_heartbeat_until_the_next_arming() -> None:
    rig = Rig()
    rig.tick()
    rig.send(rig.gcs.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    rig.tick()
    crash = dataclasses.replace(state(rig.step), collision=True)
    msgs = rig.tick(crash)
    assert not rig.autopilot.armed and rig.autopilot.crashed
    hb = of_type(msgs, "HEARTBEAT")[-1]  # announced at once, with the disarm
    assert hb.system_status == mavlink.MAV_STATE_EMERGENCY and not hb.base_mode & 128
    assert any("crash" in t.text for t in of_type(msgs, "STATUSTEXT"))
    assert of_type(rig.run(1.1), "HEARTBEAT")[-1].system_status == mavlink.MAV_STATE_EMERGENCY
    rig.send(rig.gcs.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    hb = of_type(rig.tick(), "HEARTBEAT")[-1]
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE and not rig.autopilot.crashed


def test_that_arm_refused_when_tilted_is_denied_with_a_statustext() -> None:
    rig = Rig()
    rig.tick(state(0, tilt_rad=math.radians(30)))
    msgs = rig.send(rig.gcs.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    assert acks(msgs) == [(400, mavlink.MAV_RESULT_DENIED)]
    texts = of_type(rig.tick(state(1, tilt_rad=math.radians(30))), "STATUSTEXT")
    assert any("not level" in t.text for t in texts)


def test_that_every_command_gets_an_ack_and_unknown_ones_unsupported() -> None:
    rig = Rig()
    rig.tick()
    assert acks(rig.send(rig.gcs.cmd(31337))) == [(31337, mavlink.MAV_RESULT_UNSUPPORTED)]
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_MISSION_START))) == [
        (300, mavlink.MAV_RESULT_DENIED)]
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_NAV_LAND))) == [
        (21, mavlink.MAV_RESULT_DENIED)]  # disarmed
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.5))) == [
        (400, mavlink.MAV_RESULT_DENIED)]
    # Addressed to another vehicle: not ours to answer.
    assert rig.send(rig.gcs.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=7)) == []
    assert rig.endpoint.stats.not_for_us == 1
    # COMMAND_INT too.
    msg = rig.gcs.mav.command_int_encode(1, 1, 0, 31337, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert acks(rig.send(rig.gcs.frame(msg))) == [(31337, mavlink.MAV_RESULT_UNSUPPORTED)]


def _armed_rig() -> Rig:
    rig = Rig()
    rig.tick()
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))) == [(400, 0)]
    rig.tick()
    return rig


@pytest.mark.parametrize(("p7", "expected_alt_m"), [
    (NAN, 1.0), (2.0, 2.0), (488.0 + REST_Z + 1.5, 1.5)])
def test_that_takeoff_altitude_nan_relative_and_amsl_are_all_above_home(
        p7: float, expected_alt_m: float) -> None:
    rig = _armed_rig()
    msgs = rig.send(rig.gcs.cmd(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, p7))
    assert acks(msgs) == [(22, 0)]
    assert rig.autopilot.mode == Mode.TAKEOFF
    assert rig.autopilot._ramp_target_z_m == pytest.approx(REST_Z + expected_alt_m, abs=1e-4)


def test_that_mis_takeoff_alt_set_by_param_is_the_default_takeoff_altitude() -> None:
    rig = _armed_rig()
    msg = rig.gcs.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 2.5,
                                       mavlink.MAV_PARAM_TYPE_REAL32)
    pv = of_type(rig.send(rig.gcs.frame(msg)), "PARAM_VALUE")[0]
    assert (pv.param_id, pv.param_value) == ("MIS_TAKEOFF_ALT", 2.5)
    rig.send(rig.gcs.cmd(mavlink.MAV_CMD_NAV_TAKEOFF, *([NAN] * 7)))
    assert rig.autopilot._ramp_target_z_m == pytest.approx(REST_Z + 2.5)


def test_that_offboard_is_denied_without_a_stream_and_accepted_with_one() -> None:
    rig = _armed_rig()
    offboard = (mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    assert acks(rig.send(rig.gcs.cmd(*offboard))) == [(176, mavlink.MAV_RESULT_DENIED)]
    rig.send(rig.gcs.setpoint(0.0, 0.0, -1.0, yaw=math.pi / 2))
    rig.tick()
    assert acks(rig.send(rig.gcs.cmd(*offboard))) == [(176, 0)]
    assert rig.autopilot.mode == Mode.OFFBOARD
    hb = rig.endpoint._heartbeat()
    assert hb.custom_mode == px4_custom_mode(Mode.OFFBOARD) == 6 << 16
    # Hold: (129, 4, 3) as MAVSDK sends it; ArduCopter LAND (9) is understood too.
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_DO_SET_MODE, 129, 4, 3))) == [(176, 0)]
    assert rig.autopilot.mode == Mode.LOITER
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 9, 0))) == [(176, 0)]
    assert rig.autopilot.mode == Mode.LAND
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 1, 0))) == [
        (176, mavlink.MAV_RESULT_DENIED)]  # MANUAL: not offered
    legacy = rig.gcs.mav.set_mode_encode(1, 1, px4_custom_mode(Mode.LOITER))
    assert acks(rig.send(rig.gcs.frame(legacy))) == [(176, 0)]
    assert rig.autopilot.mode == Mode.LOITER


def test_that_local_ned_setpoints_reach_the_autopilot_in_enu() -> None:
    rig = _armed_rig()
    rig.send(rig.gcs.setpoint(1.0, 2.0, -3.0, yaw=math.radians(30)))
    ap = rig.autopilot
    assert ap._setpoint == pytest.approx((2.0, 1.0, 3.0))
    assert ap._setpoint_yaw_rad == pytest.approx(math.radians(60))
    rig.send(rig.gcs.setpoint(1.0, 2.0, -2.0, yaw=NAN, mask=TYPE_MASK_POSITION))
    assert ap._setpoint == pytest.approx((2.0, 1.0, 2.0))
    assert ap._setpoint_yaw_rad is None


def test_that_body_ned_setpoints_are_offsets_in_the_heading_frame() -> None:
    rig = Rig()
    rig.tick(state(0, pos=(1.0, 1.0, REST_Z), yaw_enu=math.pi / 2))  # facing north
    rig.send(rig.gcs.setpoint(1.0, 0.5, -1.0, yaw=math.radians(90), frame=8))
    ap = rig.autopilot
    # forward 1 m = north, right 0.5 m = east, 1 m up; yaw 90° to the right = facing east.
    assert ap._setpoint == pytest.approx((1.5, 2.0, 1.0 + REST_Z))
    assert ap._setpoint_yaw_rad == pytest.approx(0.0, abs=1e-6)  # float32 on the wire


@pytest.mark.parametrize(("mask", "frame"), [
    (3527, 1), (TYPE_MASK_POSITION_YAW, 7), (TYPE_MASK_POSITION_YAW, 4),
    (TYPE_MASK_POSITION, 9)])
def test_that_other_masks_and_frames_are_rejected_with_a_statustext(mask: int, frame: int) -> None:
    rig = _armed_rig()
    msgs = rig.send(rig.gcs.setpoint(1.0, 1.0, -1.0, mask=mask, frame=frame))
    assert rig.autopilot._setpoint is None
    assert rig.endpoint.stats.rejected_setpoints == 1
    assert "unsupported" in of_type(msgs, "STATUSTEXT")[0].text


def test_that_a_setpoint_outside_the_geofence_is_rejected() -> None:
    rig = _armed_rig()
    rig.send(rig.gcs.setpoint(0.0, 100.0, -1.0))
    assert rig.autopilot._setpoint is None
    texts = of_type(rig.tick(), "STATUSTEXT")
    assert any("geofence" in t.text for t in texts)


# ----------------------------------------------------------------------------- parameters


def test_that_the_parameter_list_holds_the_gains_and_autopilot_settings() -> None:
    rig = Rig()
    msg = rig.gcs.mav.param_request_list_encode(1, 1)
    values = of_type(rig.send(rig.gcs.frame(msg)), "PARAM_VALUE")
    names = [v.param_id for v in values]
    assert {"MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_DL_LOSS_T", "OFB_TRUST_RAD",
            "GF_NORTH_MIN", "GF_DOWN_MAX", "CP_PKP_XY"} <= set(names)
    assert all(v.param_count == len(values) for v in values)
    assert [v.param_index for v in values] == list(range(len(values)))
    by_name = {v.param_id: v.param_value for v in values}
    assert by_name["COM_OF_LOSS_T"] == 1.0 and by_name["OFB_TRUST_RAD"] == 2.5
    # Default geofence x,y in [-15, 15], z in [0, 5] ENU → down in [-5, 0].
    assert (by_name["GF_DOWN_MIN"], by_name["GF_DOWN_MAX"]) == (-5.0, 0.0)
    read = rig.gcs.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1)
    assert of_type(rig.send(rig.gcs.frame(read)), "PARAM_VALUE")[0].param_value == 1.0
    read = rig.gcs.mav.param_request_read_encode(1, 1, b"", 0)
    assert of_type(rig.send(rig.gcs.frame(read)), "PARAM_VALUE")[0].param_id == names[0]


def test_that_param_set_changes_the_autopilot_and_the_controller() -> None:
    rig = Rig()

    def set_(name: str, value: float) -> float:
        msg = rig.gcs.mav.param_set_encode(1, 1, name.encode(), value,
                                           mavlink.MAV_PARAM_TYPE_REAL32)
        return of_type(rig.send(rig.gcs.frame(msg)), "PARAM_VALUE")[0].param_value

    assert set_("COM_OF_LOSS_T", 2.0) == 2.0
    assert rig.autopilot.config.offboard_loss_timeout_s == 2.0
    assert set_("CP_PKP_XY", 5.0) == 5.0
    assert rig.pid.gains.pos_kp_xy == 5.0
    assert set_("OFB_TRUST_RAD", 1.5) == 1.5 and rig.autopilot.config.trust_radius_m == 1.5
    assert set_("GF_DOWN_MIN", -3.0) == -3.0
    assert rig.autopilot.config.geofence.max_world_m[2] == 3.0
    # Refused values leave the parameter as it was.
    assert set_("COM_OF_LOSS_T", -1.0) == 2.0
    assert set_("CP_PKP_XY", -1.0) == 5.0
    assert set_("GF_DOWN_MIN", 1.0) == -3.0  # min above max
    rig.send(rig.gcs.frame(rig.gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", NAN, 9)))
    assert rig.endpoint.stats.invalid == 1
    assert rig.autopilot.config.offboard_loss_timeout_s == 2.0


@pytest.mark.parametrize(("name", "value", "param_type", "reason"), [
    ("COM_OF_LOSS_T", 1e5, mavlink.MAV_PARAM_TYPE_REAL32, "100000 not in (0, 3600]"),  # above
    ("COM_DL_LOSS_T", -1.0, mavlink.MAV_PARAM_TYPE_REAL32, "-1 not in [0, 3600]"),  # below
    ("OFB_TRUST_RAD", 3.5, mavlink.MAV_PARAM_TYPE_REAL32, "3.5 not in (0, 3]"),
    ("MIS_TAKEOFF_ALT", 0.0, mavlink.MAV_PARAM_TYPE_REAL32, "0 not in (0, 100]"),  # > 0
    ("CP_PKP_XY", -1.0, mavlink.MAV_PARAM_TYPE_REAL32, "CP_PKP_XY refused"),  # PidGains
    ("GF_EAST_MIN", 40.0, mavlink.MAV_PARAM_TYPE_REAL32, "GF_EAST_MIN must be <"),
    ("COM_OF_LOSS_T", 2.0, mavlink.MAV_PARAM_TYPE_INT32, "type INT32, not REAL32"),
    ("COM_OF_LOSS_T", 2.0, mavlink.MAV_PARAM_TYPE_UINT8, "type UINT8, not REAL32"),
    ("COM_OF_LOSS_T", 2.0, 99, "type 99, not REAL32"),
    ("COM_OF_LOSS_T", math.inf, mavlink.MAV_PARAM_TYPE_REAL32, "not finite"),
    ("COM_OF_LOSS_T", NAN, mavlink.MAV_PARAM_TYPE_REAL32, "not finite"),
])
def test_that_a_refused_param_set_keeps_the_old_value_and_reports_it(
        name: str, value: float, param_type: int, reason: str) -> None:
    rig = Rig()
    before = rig.endpoint.param_values()
    config = rig.autopilot.config
    msgs = rig.send(rig.gcs.frame(rig.gcs.mav.param_set_encode(1, 1, name.encode(), value,
                                                               param_type)))
    (pv,) = of_type(msgs, "PARAM_VALUE")
    assert (pv.param_id, pv.param_value, pv.param_type) == (
        name, before[name], mavlink.MAV_PARAM_TYPE_REAL32)
    assert any(t.text.startswith(f"{name} refused: ") and reason in t.text
               for t in of_type(msgs, "STATUSTEXT")), [t.text for t in of_type(msgs, "STATUSTEXT")]
    assert rig.endpoint.param_values() == before and rig.autopilot.config == config
    assert rig.endpoint.stats.rejected_params == 1
    assert rig.endpoint.stats.invalid == (0 if math.isfinite(value) else 1)
    # The same value with the right type, where it is in range, is taken.
    if param_type != mavlink.MAV_PARAM_TYPE_REAL32:
        msgs = rig.send(rig.gcs.frame(rig.gcs.mav.param_set_encode(
            1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)))
        assert of_type(msgs, "PARAM_VALUE")[0].param_value == value
        assert rig.endpoint.stats.rejected_params == 1


def test_that_a_param_set_of_an_unknown_id_is_refused_with_a_statustext_only() -> None:
    rig = Rig()
    before = rig.endpoint.param_values()
    msgs = rig.send(rig.gcs.frame(rig.gcs.mav.param_set_encode(
        1, 1, b"NOT_A_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)))
    assert of_type(msgs, "PARAM_VALUE") == []
    assert [t.text for t in of_type(msgs, "STATUSTEXT")] == ["unknown param NOT_A_PARAM"]
    assert rig.endpoint.param_values() == before and rig.endpoint.stats.rejected_params == 1


# ----------------------------------------------------------------------------- services


def test_that_message_intervals_and_requests_are_honoured() -> None:
    rig = Rig()
    rig.tick()
    msgs = rig.send(rig.gcs.cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 1e6))
    assert acks(msgs) == [(511, 0)]
    assert rig.endpoint.stream_interval_s(245) == 1.0
    rig.send(rig.gcs.cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1))
    assert of_type(rig.run(1.0), "ATTITUDE") == []
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e6))) == [
        (511, mavlink.MAV_RESULT_DENIED)]
    msgs = rig.send(rig.gcs.cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 148))
    assert acks(msgs) == [(512, 0)]
    av = of_type(msgs, "AUTOPILOT_VERSION")[0]
    assert av.capabilities == CAPABILITIES
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT  # missions are flown
    assert not av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    assert of_type(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)),
                   "AUTOPILOT_VERSION")
    assert of_type(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_GET_HOME_POSITION)), "HOME_POSITION")
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 435))) == [
        (512, mavlink.MAV_RESULT_DENIED)]


def test_that_timesync_requests_are_answered_with_sim_time() -> None:
    rig = Rig()
    rig.tick(state(123))
    msgs = rig.send(rig.gcs.frame(rig.gcs.mav.timesync_encode(0, 987654321)))
    ts = of_type(msgs, "TIMESYNC")[0]
    assert (ts.tc1, ts.ts1) == (1_230_000_000, 987654321)
    assert rig.send(rig.gcs.frame(rig.gcs.mav.timesync_encode(5, 6))) == []


def test_that_ftp_gets_a_nak_and_a_mission_upload_starts_with_a_request() -> None:
    rig = Rig()
    payload = [0] * 251
    payload[0], payload[3] = 7, 4  # seq 7, OpenFileRO
    msgs = rig.send(rig.gcs.frame(rig.gcs.mav.file_transfer_protocol_encode(0, 1, 1, payload)))
    reply = of_type(msgs, "FILE_TRANSFER_PROTOCOL")[0].payload
    assert (reply[0], reply[3], reply[4], reply[5], reply[12]) == (8, 129, 1, 4, 10)
    msgs = rig.send(rig.gcs.frame(rig.gcs.mav.mission_request_list_encode(1, 1, 0)))
    assert of_type(msgs, "MISSION_COUNT")[0].count == 0
    msgs = rig.send(rig.gcs.frame(rig.gcs.mav.mission_count_encode(1, 1, 3, 0)))
    assert [m.seq for m in of_type(msgs, "MISSION_REQUEST_INT")] == [0]
    msgs = rig.send(rig.gcs.frame(rig.gcs.mav.mission_count_encode(1, 1, 3, 1)))  # fence
    assert of_type(msgs, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_UNSUPPORTED


def test_that_gcs_heartbeats_feed_the_link_loss_failsafe() -> None:
    rig = Rig()
    rig.tick()
    assert not rig.autopilot._gcs_seen
    rig.send(rig.gcs.frame(rig.gcs.mav.heartbeat_encode(6, 8, 0, 0, 0)))
    assert rig.autopilot._gcs_seen
    assert rig.autopilot._gcs_last_s == pytest.approx(0.0)


def test_that_a_gcs_heard_for_the_first_time_gets_a_heartbeat_at_once() -> None:
    rig = Rig()
    rig.run(0.2)  # the first 1 Hz heartbeat has gone; the next is ~0.8 s away
    hello = rig.gcs.frame(rig.gcs.mav.heartbeat_encode(6, 8, 0, 0, 0))
    hbs = of_type(rig.send(hello), "HEARTBEAT")
    assert len(hbs) == 1 and hbs[0].type == 2  # the vehicle's, answering the new GCS
    assert of_type(rig.send(hello), "HEARTBEAT") == []  # a GCS already heard: the 1 Hz one
    other = Gcs(system=246)
    assert len(of_type(rig.send(other.frame(other.mav.heartbeat_encode(6, 8, 0, 0, 0))),
                       "HEARTBEAT")) == 1
    other_vehicle = Gcs(system=7)  # a quadrotor's heartbeat, not a GCS's: no answer
    assert of_type(rig.send(other_vehicle.frame(other_vehicle.mav.heartbeat_encode(
        2, 12, 0, 0, 0))), "HEARTBEAT") == []


# ----------------------------------------------------------------------------- bad input


def test_that_bad_frames_are_counted_by_kind_and_never_raise() -> None:
    rig = _armed_rig()
    good = rig.gcs.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (0xFE, 0xFE, 0x00)  # message id 65278: not in the dialect
    assert rig.send(bytes(bad_crc)) == []
    assert rig.send(b"") == [] and rig.send(b"\x00" * 20) == [] and rig.send(good[:9]) == []
    assert rig.send(good + b"xx") == []  # length mismatch
    assert rig.send(bytes(unknown)) == []
    assert rig.send(rig.gcs.setpoint(NAN, 0.0, -1.0)) == []
    st = rig.endpoint.stats
    assert (st.undecodable, st.unknown, st.invalid) == (5, 1, 1)
    sys_status = of_type(rig.run(0.3), "SYS_STATUS")[-1]
    assert sys_status.errors_comm == 7
    assert (sys_status.errors_count1, sys_status.errors_count2, sys_status.errors_count4) == (
        5, 1, 1)
    assert sys_status.drop_rate_comm > 0


def test_that_thousands_of_random_and_garbled_frames_leave_the_autopilot_flying() -> None:
    rig = _armed_rig()
    rig.send(rig.gcs.cmd(mavlink.MAV_CMD_NAV_TAKEOFF, *([NAN] * 7)))
    mode = rig.autopilot.mode
    rng = np.random.default_rng(7)
    templates = [
        rig.gcs.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196),
        rig.gcs.cmd(mavlink.MAV_CMD_DO_SET_MODE, 129, 4, 6),
        rig.gcs.setpoint(5.0, 5.0, -1.0),
        rig.gcs.frame(rig.gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.0, 9)),
    ]
    for i in range(3000):
        kind = i % 3
        if kind == 0:
            frame = rng.bytes(int(rng.integers(0, 300)))
        elif kind == 1:
            frame = bytearray(templates[int(rng.integers(len(templates)))])
            for _ in range(int(rng.integers(1, 4))):
                frame[int(rng.integers(len(frame)))] ^= int(rng.integers(1, 256))
            frame = bytes(frame)
        else:
            frame = templates[int(rng.integers(len(templates)))][: int(rng.integers(0, 20))]
        rig.endpoint.on_frame(frame, rig.wall)
    assert rig.autopilot.mode == mode and rig.autopilot.armed
    assert rig.autopilot.config.offboard_loss_timeout_s == 1.0
    st = rig.endpoint.stats
    assert st.received == 3000 + 2 and st.dropped >= 2900


# ----------------------------------------------------------------------------- signing


def test_that_with_a_key_only_correctly_signed_commands_are_accepted() -> None:
    key = signing_key_from_passphrase("canopy")
    rig = Rig(key=key)
    rig.tick()
    arm = (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert rig.endpoint.on_frame(Gcs().cmd(*arm), rig.wall) == []  # unsigned
    assert rig.endpoint.on_frame(Gcs().cmd(*arm), rig.wall) == []
    wrong = Gcs(key=signing_key_from_passphrase("wrong"))
    assert rig.endpoint.on_frame(wrong.cmd(*arm), rig.wall) == []
    assert not rig.autopilot.armed
    assert rig.endpoint.stats.bad_signature == 3
    right = Gcs(key=key)
    out = rig.endpoint.on_frame(right.cmd(*arm), rig.wall)
    assert [(m.command, m.result) for m in right.decode(out)] == [(400, 0)]
    assert rig.autopilot.armed
    # Telemetry still flows, signed: a client with the key verifies it, one without reads it.
    telemetry = rig.endpoint.poll(rig.wall + 5.0)
    assert telemetry and all(f[2] & mavlink.MAVLINK_IFLAG_SIGNED for f in telemetry)
    assert of_type(right.decode(telemetry), "HEARTBEAT")
    assert of_type(Gcs().decode(telemetry), "HEARTBEAT")
    # A replayed frame (old timestamp) is refused.
    replay = right.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert right.decode(rig.endpoint.on_frame(replay, rig.wall))[0].result == 0
    rig.autopilot.handle_command(Arm(), 0.0)
    assert rig.endpoint.on_frame(replay, rig.wall) == []


# ----------------------------------------------------------------------------- feed-forward

def _enu(v_ned) -> tuple[float, float, float]:
    return tuple(float(x) for x in frames.ned_to_enu(v_ned))


@pytest.mark.parametrize("mask", sorted(SETPOINT_TYPE_MASKS))
def test_that_every_accepted_local_ned_mask_reaches_the_autopilot_with_just_its_fields(
        mask: int) -> None:
    used = SETPOINT_TYPE_MASKS[mask]
    rig = _armed_rig()
    rig.send(rig.gcs.full_setpoint(mask, mavlink.MAV_FRAME_LOCAL_NED, time_boot_ms=20))
    sp = rig.autopilot._setpoints.current
    assert rig.endpoint.stats.rejected_setpoints == 0 and sp is not None
    approx = pytest.approx

    def part(flag: bool, expected):
        return approx(expected, abs=1e-6) if flag else None

    assert sp.pos_world_m == part(used.position, _enu(FULL_POS))
    assert sp.vel_world_m_s == part(used.velocity, _enu(FULL_VEL))
    assert sp.acc_world_m_s2 == part(used.acceleration, _enu(FULL_ACC))
    assert sp.yaw_enu_rad == part(used.yaw, math.pi / 2 - FULL_YAW)
    assert sp.yaw_rate_enu_rad_s == part(used.yaw_rate, -FULL_YAW_RATE)
    assert sp.stamp_s == 0.02
    assert type_mask_of(used) == mask


@pytest.mark.parametrize("mask", sorted(SETPOINT_TYPE_MASKS))
def test_that_every_accepted_body_ned_mask_is_rotated_by_the_heading(mask: int) -> None:
    used = SETPOINT_TYPE_MASKS[mask]
    rig = Rig()
    here = (1.0, 1.0, REST_Z)
    rig.tick(state(0, pos=here, yaw_enu=math.pi / 2))  # facing north: forward = north
    rig.send(rig.gcs.full_setpoint(mask, mavlink.MAV_FRAME_BODY_NED))
    sp = rig.autopilot._setpoints.current
    assert sp is not None

    def flu_north(v):  # forward/right/down while facing north → ENU
        return pytest.approx((v[1], v[0], -v[2]), abs=1e-6)

    if used.position:
        offset = [a - b for a, b in zip(sp.pos_world_m, here, strict=True)]
        assert offset == flu_north(FULL_POS)
    assert sp.vel_world_m_s == (flu_north(FULL_VEL) if used.velocity else None)
    assert sp.acc_world_m_s2 == (flu_north(FULL_ACC) if used.acceleration else None)
    if used.yaw:
        assert sp.yaw_enu_rad == pytest.approx(math.pi / 2 - FULL_YAW)
    assert sp.yaw_rate_enu_rad_s == (pytest.approx(-FULL_YAW_RATE) if used.yaw_rate else None)


@pytest.mark.parametrize("mask", [
    455,  # velocity with both yaw and yaw rate
    504,  # position with both
    3527,  # velocity with neither
    3135,  # acceleration only
    2048 | 512,  # position + velocity + force
    4095,  # nothing
])
def test_that_masks_px4_does_not_take_from_mavsdk_are_refused(mask: int) -> None:
    rig = _armed_rig()
    msgs = rig.send(rig.gcs.full_setpoint(mask, mavlink.MAV_FRAME_LOCAL_NED))
    assert rig.autopilot._setpoints.current is None and rig.endpoint.stats.rejected_setpoints == 1
    assert f"type_mask {mask} unsupported" in of_type(msgs, "STATUSTEXT")[0].text


def test_that_position_target_local_ned_echoes_the_feed_forward_flown() -> None:
    rig = _armed_rig()
    mask = TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW_RATE
    rig.send(rig.gcs.full_setpoint(mask, mavlink.MAV_FRAME_LOCAL_NED, time_boot_ms=10))
    rig.tick()
    assert acks(rig.send(rig.gcs.cmd(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0))) == [(176, 0)]
    now_s = rig.step * 0.01
    rig.tick()
    msgs = rig.send(rig.gcs.cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 85))
    t = of_type(msgs, "POSITION_TARGET_LOCAL_NED")[0]
    dt = now_s - 0.01  # stamp 10 ms, evaluated at the tick
    assert (t.x, t.y, t.z) == pytest.approx(
        [p + v * dt + 0.5 * a * dt * dt for p, v, a in zip(FULL_POS, FULL_VEL, FULL_ACC,
                                                            strict=True)], abs=1e-5)
    assert (t.vx, t.vy, t.vz) == pytest.approx(
        [v + a * dt for v, a in zip(FULL_VEL, FULL_ACC, strict=True)], abs=1e-5)
    assert (t.afx, t.afy, t.afz) == pytest.approx(FULL_ACC, abs=1e-6)
    assert t.yaw_rate == pytest.approx(FULL_YAW_RATE)
    # the yaw flown (integrated from the rate) and the yaw rate: no ignore bit at all
    assert t.type_mask == type_mask_of(SetpointFields(True, True, True, True, True)) == 0
    assert t.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
