"""Tests of the autopilot state machine and every failsafe, with a fake clock.

Unit tests drive :class:`Autopilot` with hand-made states and a fake controller; the
flight tests close the loop with the PID controller and the PyBullet vehicle.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from onboard.autopilot import (
    Ack,
    Arm,
    Autopilot,
    AutopilotConfig,
    Disarm,
    Land,
    Mode,
    ReturnToLaunch,
    SetMode,
    Takeoff,
)
from onboard.controllers import Reference
from onboard.controllers.pid import CascadedPidController
from onboard.failsafe import (
    ArmingChanged,
    ControllerTakeover,
    CrashDetected,
    FailsafeTriggered,
    Geofence,
    ModeChanged,
    RestartDetected,
    SetpointClamped,
    SetpointRejected,
    clamp_to_trust_radius,
)
from onboard.mavlink.modes import (
    decode_do_set_mode,
    decode_px4_custom_mode,
    heartbeat_fields,
    px4_custom_mode,
)
from onboard.offboard import MAX_QUEUED, OffboardSetpoint, SetpointQueue
from protocol.airframe import CRAZYFLIE_21
from protocol.messages import VehicleState
from protocol.px4 import LandedState, MavResult, heartbeat_base_mode

REST_Z = CRAZYFLIE_21.collision_height_m / 2
HOVER = CRAZYFLIE_21.hover_rpm


class FakeController:
    """Records its calls; answers hover rpm, or NaN once ``faulty`` is set."""

    def __init__(self, name: str = "fake") -> None:
        self.name = name
        self.faulty = False
        self.calls: list[tuple[VehicleState, Reference, float]] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def compute(self, state, reference, t_sim_s):
        self.calls.append((state, reference, t_sim_s))
        if self.faulty:
            return (math.nan, HOVER, HOVER, HOVER)
        return (HOVER, HOVER, HOVER, HOVER)


class FakeClock:
    """Sim time that the test advances by hand."""

    def __init__(self) -> None:
        self.t = 0.0

    def advance(self, dt: float) -> float:
        self.t = round(self.t + dt, 9)
        return self.t


def make_state(  # noqa: PLR0917 - a test factory with defaults
    t=0.0,
    pos=(0.0, 0.0, REST_Z),
    vel=(0.0, 0.0, 0.0),
    quat=(0.0, 0.0, 0.0, 1.0),
    omega=(0.0, 0.0, 0.0),
    collision=False,
    in_contact=None,
) -> VehicleState:
    return VehicleState(
        step_id=round(t * 100),
        t_sim_s=t,
        pos_world_m=pos,
        vel_world_m_s=vel,
        quat_world_xyzw=quat,
        omega_body_rad_s=omega,
        motor_rpm=(0.0,) * 4,
        in_contact=pos[2] <= REST_Z + 1e-6 if in_contact is None else in_contact,
        collision=collision,
    )


def events_of(ticks, kind):
    return [e for tick in ticks for e in tick.events if isinstance(e, kind)]


def hovering_autopilot(config=None, pos=(0.0, 0.0, 1.0), primary=None, fallback=None):
    """An autopilot armed, airborne in LOITER at ``pos`` (forced past the ground checks)."""
    clock = FakeClock()
    primary = primary or FakeController()
    sut = Autopilot(primary, fallback, config)
    sut.update(make_state(0.0), 0.0)
    assert sut.handle_command(Arm(), 0.0).accepted
    assert sut.handle_command(Takeoff(pos[2] - REST_Z), 0.0).accepted
    sut.update(make_state(clock.advance(0.01), pos=pos), clock.t)
    sut.handle_command(SetMode(Mode.LOITER), clock.t)
    assert sut.mode == Mode.LOITER
    return sut, clock, primary


def stream(sut, clock, setpoint, yaw, seconds, *, rate_hz=20, pos=(0.0, 0.0, 1.0)):
    """Stream setpoints at ``rate_hz`` while ticking at 100 Hz; returns the ticks."""
    ticks = []
    every = round(100 / rate_hz)
    for k in range(round(seconds * 100)):
        t = clock.advance(0.01)
        if k % every == 0:
            sut.on_setpoint(setpoint, yaw, t)
        ticks.append(sut.update(make_state(t, pos=pos), t))
    return ticks


def tick_for(sut, clock, seconds, pos=(0.0, 0.0, 1.0)):
    return [
        sut.update(make_state(clock.advance(0.01), pos=pos), clock.t)
        for _ in range(round(seconds * 100))
    ]


# ----------------------------------------------------------------------------- mode encoding


@pytest.mark.parametrize(
    ("mode", "custom_mode"),
    [
        (Mode.LOITER, 0x03040000),  # 50593792, the value MAVProxy/MAVSDK saw
        (Mode.STANDBY, 0x03040000),
        (Mode.TAKEOFF, 0x02040000),
        (Mode.OFFBOARD, 0x00060000),
        (Mode.LAND, 0x06040000),
        (Mode.RTL, 0x05040000),
    ],
)
def test_that_modes_encode_in_the_px4_custom_mode(mode: Mode, custom_mode: int) -> None:
    assert px4_custom_mode(mode) == custom_mode
    if mode != Mode.STANDBY:
        assert decode_px4_custom_mode(custom_mode) == mode


def test_that_base_mode_is_29_disarmed_and_has_the_armed_bit_armed() -> None:
    assert heartbeat_base_mode(False) == 29
    assert heartbeat_base_mode(True) == 29 | 128


@pytest.mark.parametrize(
    ("params", "profile", "expected"),
    [
        ((129, 6, 0), "px4", Mode.OFFBOARD),  # MAVSDK offboard.start()
        ((129, 4, 3), "px4", Mode.LOITER),  # MAVSDK offboard.stop() / hold
        ((1, 4, 2), "px4", Mode.TAKEOFF),
        ((1, 4, 6), "px4", Mode.LAND),
        ((1, 4, 5), "px4", Mode.RTL),
        ((1, 3, 0), "px4", Mode.LOITER),  # POSCTL → hold
        ((1, 4, 4), "px4", Mode.MISSION),  # AUTO.MISSION
        ((1, 9, 0), "px4", Mode.LAND),  # ArduCopter LAND understood under PX4 too
        ((1, 5, 0), "px4", Mode.LOITER),  # ArduCopter LOITER
        ((1, 16, 0), "px4", Mode.LOITER),  # ArduCopter POSHOLD
        ((1, 4, 0), "ardupilot", Mode.OFFBOARD),  # GUIDED, as MAVSDK sends to ArduPilot
        ((1, 6, 0), "ardupilot", Mode.RTL),
        ((1, 9, 0), "ardupilot", Mode.LAND),
        ((1, 5, 0), "ardupilot", Mode.LOITER),
        ((1, 3, 0), "ardupilot", Mode.MISSION),  # AUTO (mission)
        ((1, 1, 0), "ardupilot", None),  # ACRO: not offered
        ((0, 6, 0), "px4", None),  # CUSTOM_MODE_ENABLED missing
        ((math.nan, 6, 0), "px4", None),
        ((1, 6.5, 0), "px4", None),
    ],
)
def test_that_do_set_mode_decodes_both_encodings(params, profile, expected) -> None:
    assert decode_do_set_mode(*params, profile=profile) == expected


def test_that_an_unknown_profile_is_an_error() -> None:
    with pytest.raises(ValueError, match="profile"):
        decode_do_set_mode(1, 4, 3, profile="inav")


# ----------------------------------------------------------------------------- arming


def test_that_arming_is_refused_without_a_state() -> None:
    sut = Autopilot(FakeController())
    ack = sut.handle_command(Arm(), 0.0)
    assert ack.result == MavResult.DENIED and "no vehicle state" in ack.reason
    assert not sut.armed


def test_that_arming_is_refused_when_tilted() -> None:
    sut = Autopilot(FakeController())
    tilted = (math.sin(math.radians(15) / 2), 0.0, 0.0, math.cos(math.radians(15) / 2))
    sut.update(make_state(0.0, quat=tilted), 0.0)
    ack = sut.handle_command(Arm(), 0.0)
    assert ack == Ack(MavResult.DENIED, "pre-arm: not level")
    assert sut.prearm_failure(0.0) == "not level"
    tick = sut.update(make_state(0.01, quat=tilted), 0.01)
    assert tick.motors_off and not tick.armed
    assert [e.text for e in tick.events if "pre-arm" in e.text]


def test_that_arming_is_refused_in_the_air_and_on_a_stale_state() -> None:
    sut = Autopilot(FakeController())
    sut.update(make_state(0.0, pos=(0.0, 0.0, 1.0)), 0.0)
    assert sut.handle_command(Arm(), 0.0).reason == "pre-arm: not on the ground"
    sut.update(make_state(1.0), 1.0)
    assert sut.handle_command(Arm(), 1.5).reason == "pre-arm: vehicle state stale"


def test_that_force_arming_skips_the_checks() -> None:
    sut = Autopilot(FakeController())
    assert sut.handle_command(Arm(force=True), 0.0).accepted
    assert sut.armed and sut.mode == Mode.IDLE


def test_that_arming_on_the_ground_idles_the_motors_and_disarm_stops_them() -> None:
    sut = Autopilot(FakeController())
    assert sut.update(make_state(0.0), 0.0).motors_off
    assert sut.prearm_failure(0.0) is None
    assert sut.handle_command(Arm(), 0.0).accepted
    tick = sut.update(make_state(0.01), 0.01)
    assert tick.armed and tick.mode == Mode.IDLE
    np.testing.assert_allclose(tick.motor_rpm, 0.3 * HOVER)
    assert events_of([tick], ArmingChanged)
    assert heartbeat_fields(sut.mode, sut.armed, sut.crashed) == (29 | 128, 0x03040000, 4)
    assert sut.landed_state == LandedState.ON_GROUND
    assert sut.handle_command(Disarm(), 0.02).accepted
    assert sut.update(make_state(0.03), 0.03).motors_off
    assert heartbeat_fields(sut.mode, sut.armed, sut.crashed) == (29, 0x03040000, 3)


def test_that_disarm_in_flight_needs_force() -> None:
    sut, clock, _ = hovering_autopilot()
    assert sut.handle_command(Disarm(), clock.t).result == MavResult.DENIED
    assert sut.handle_command(Disarm(force=True), clock.t).accepted
    assert sut.update(make_state(clock.advance(0.01), pos=(0, 0, 1)), clock.t).motors_off


def test_that_takeoff_needs_arming_and_a_sane_altitude() -> None:
    sut = Autopilot(FakeController())
    sut.update(make_state(0.0), 0.0)
    assert sut.handle_command(Takeoff(1.0), 0.0).result == MavResult.DENIED
    sut.handle_command(Arm(), 0.0)
    assert sut.handle_command(Takeoff(50.0), 0.0).result == MavResult.DENIED  # above the fence
    assert sut.handle_command(Takeoff(-1.0), 0.0).result == MavResult.DENIED
    assert sut.handle_command(Takeoff(None), 0.0).accepted  # MIS_TAKEOFF_ALT
    assert sut.mode == Mode.TAKEOFF


def test_that_the_takeoff_reference_ramps_at_most_half_a_metre_per_second() -> None:
    sut = Autopilot(FakeController())
    sut.update(make_state(0.0), 0.0)
    sut.handle_command(Arm(), 0.0)
    sut.handle_command(Takeoff(1.0), 0.0)
    zs = [t.reference.pos_world_m[2] for t in tick_for(sut, FakeClock(), 3.0, pos=(0, 0, REST_Z))]
    speeds = np.diff(zs) / 0.01
    assert speeds.max() <= 0.5 + 1e-9
    assert zs[-1] == pytest.approx(REST_Z + 1.0)
    assert sut.mode == Mode.TAKEOFF  # the vehicle (fake state) never climbed: not complete


# ----------------------------------------------------------------------------- offboard


def test_that_offboard_is_refused_without_a_setpoint_stream() -> None:
    sut, clock, _ = hovering_autopilot()
    ticks = tick_for(sut, clock, 0.1)
    ack = sut.handle_command(SetMode(Mode.OFFBOARD), clock.t)
    assert ack.result == MavResult.DENIED and "stream" in ack.reason
    assert sut.mode == Mode.LOITER
    ticks = tick_for(sut, clock, 0.01)
    assert any("stream" in e.text for e in ticks[0].events)


def test_that_offboard_is_refused_when_the_stream_stopped_over_half_a_second_ago() -> None:
    sut, clock, _ = hovering_autopilot()
    stream(sut, clock, (1.0, 0.0, 1.0), 0.0, 1.0)
    tick_for(sut, clock, 0.6)
    assert sut.handle_command(SetMode(Mode.OFFBOARD), clock.t).result == MavResult.DENIED


def test_that_offboard_is_accepted_with_a_stream_and_flies_the_setpoint() -> None:
    sut, clock, primary = hovering_autopilot()
    stream(sut, clock, (1.0, 0.5, 1.2), 1.0, 0.5)
    assert sut.handle_command(SetMode(Mode.OFFBOARD), clock.t).accepted
    ticks = stream(sut, clock, (1.0, 0.5, 1.2), 1.0, 0.5)
    assert sut.mode == Mode.OFFBOARD
    assert ticks[-1].reference == Reference((1.0, 0.5, 1.2), 1.0)
    assert primary.calls[-1][1] == Reference((1.0, 0.5, 1.2), 1.0)
    assert heartbeat_fields(sut.mode, sut.armed, sut.crashed)[1] == 0x00060000


def test_that_a_minimum_stream_duration_can_be_required() -> None:
    sut, clock, _ = hovering_autopilot(AutopilotConfig(offboard_entry_min_stream_s=0.5))
    stream(sut, clock, (1.0, 0.0, 1.0), 0.0, 0.3)
    assert sut.handle_command(SetMode(Mode.OFFBOARD), clock.t).reason == "setpoint stream too short"
    stream(sut, clock, (1.0, 0.0, 1.0), 0.0, 0.3)
    assert sut.handle_command(SetMode(Mode.OFFBOARD), clock.t).accepted


def test_that_setpoint_loss_holds_after_exactly_one_second_of_sim_time() -> None:
    sut, clock, _ = hovering_autopilot()
    stream(sut, clock, (0.5, 0.0, 1.0), 0.0, 0.5, pos=(0.3, 0.0, 1.0))
    sut.handle_command(SetMode(Mode.OFFBOARD), clock.t)
    stream(sut, clock, (0.5, 0.0, 1.0), 0.0, 0.5, pos=(0.3, 0.0, 1.0))
    ticks = tick_for(sut, clock, 0.99, pos=(0.4, 0.0, 1.0))
    modes = [t.mode for t in ticks]
    loss_index = modes.index(Mode.LOITER)
    t_loss = ticks[loss_index].events[0].t_sim_s
    assert sut.mode == Mode.LOITER
    fs = events_of(ticks, FailsafeTriggered)
    assert len(fs) == 1 and "offboard lost" in fs[0].text
    # The loss fires on the first tick more than 1.0 s after the last setpoint.
    sp_t = sut._setpoint_t_s  # the last accepted setpoint
    assert 1.0 < t_loss - sp_t <= 1.0 + 0.0100001
    assert all(m == Mode.OFFBOARD for m in modes[:loss_index])
    assert ticks[-1].reference.pos_world_m == (0.4, 0.0, 1.0)  # holds where it was


def test_that_a_setpoint_outside_the_geofence_is_rejected_with_a_statustext() -> None:
    config = AutopilotConfig(geofence=Geofence((-2.0, -2.0, 0.0), (2.0, 2.0, 2.0)))
    sut, clock, _ = hovering_autopilot(config)
    assert sut.on_setpoint((0.5, 0.0, 1.0), 0.0, clock.t).accepted
    result = sut.on_setpoint((3.0, 0.0, 1.0), 0.0, clock.advance(0.01))
    assert not result.accepted and "geofence" in result.reason
    assert not sut.on_setpoint((0.0, 0.0, math.nan), 0.0, clock.advance(0.01)).accepted
    ticks = tick_for(sut, clock, 0.01)
    rejected = events_of(ticks, SetpointRejected)
    assert len(rejected) == 1 and "geofence" in rejected[0].text  # rate-limited to 1/s
    sut.handle_command(SetMode(Mode.OFFBOARD), clock.t)
    tick = tick_for(sut, clock, 0.01)[0]
    assert tick.reference.pos_world_m == (0.5, 0.0, 1.0)  # the last valid one is flown


def test_that_a_far_setpoint_is_clamped_to_the_trust_radius() -> None:
    sut, clock, _ = hovering_autopilot(pos=(0.0, 0.0, 1.0))
    stream(sut, clock, (6.0, 0.0, 1.0), 0.0, 0.3)
    assert sut.handle_command(SetMode(Mode.OFFBOARD), clock.t).accepted
    ticks = stream(sut, clock, (6.0, 0.0, 1.0), 0.0, 0.3)
    np.testing.assert_allclose(ticks[-1].reference.pos_world_m, (2.5, 0.0, 1.0))
    assert len(events_of(ticks, SetpointClamped)) == 1
    ticks = stream(sut, clock, (6.0, 8.0, 1.0), 0.0, 0.1, pos=(3.0, 0.0, 1.0))
    ref = np.array(ticks[-1].reference.pos_world_m)
    assert np.linalg.norm(ref - (3.0, 0.0, 1.0)) == pytest.approx(2.5)
    k = 2.5 / math.hypot(3.0, 8.0)  # along the line to the setpoint
    np.testing.assert_allclose(ref, (3.0 + 3.0 * k, 8.0 * k, 1.0))


def test_that_clamp_to_trust_radius_leaves_near_setpoints_alone() -> None:
    assert clamp_to_trust_radius((1, 1, 1), (0, 0, 0), 2.5) == ((1, 1, 1), False)
    ref, clamped = clamp_to_trust_radius((0, 0, 10), (0, 0, 0), 2.5)
    assert clamped and ref == (0, 0, 2.5)


def test_that_a_position_only_setpoint_keeps_the_yaw_reference() -> None:
    sut, clock, _ = hovering_autopilot()
    stream(sut, clock, (0.5, 0.0, 1.0), 0.7, 0.2)
    sut.handle_command(SetMode(Mode.OFFBOARD), clock.t)
    assert stream(sut, clock, (0.5, 0.0, 1.0), 0.7, 0.2)[-1].reference.yaw_enu_rad == 0.7
    ticks = stream(sut, clock, (0.5, 0.5, 1.0), None, 0.2)
    assert ticks[-1].reference.yaw_enu_rad == pytest.approx(0.7)


# ----------------------------------------------------------------------------- GCS link loss


def test_that_gcs_heartbeat_loss_holds_then_lands() -> None:
    config = AutopilotConfig(gcs_loss_timeout_s=3.0, gcs_loss_land_delay_s=2.0)
    sut, clock, _ = hovering_autopilot(config)
    sut.on_gcs_heartbeat(clock.t)
    stream(sut, clock, (0.5, 0.0, 1.0), 0.0, 0.5)
    sut.on_gcs_heartbeat(clock.t)
    t_hb = clock.t
    sut.handle_command(SetMode(Mode.OFFBOARD), clock.t)
    ticks = stream(sut, clock, (0.5, 0.0, 1.0), 0.0, 3.0)  # the GCS streams, no heartbeat
    assert sut.mode == Mode.OFFBOARD  # exactly 3.0 s: not yet
    ticks = stream(sut, clock, (0.5, 0.0, 1.0), 0.0, 0.02)
    assert sut.mode == Mode.LOITER
    fs = events_of(ticks, FailsafeTriggered)
    assert fs and "GCS link lost" in fs[0].text and fs[0].t_sim_s - t_hb > 3.0
    ticks = tick_for(sut, clock, 1.9)
    assert sut.mode == Mode.LOITER
    ticks = tick_for(sut, clock, 0.2)
    assert sut.mode == Mode.LAND
    assert any("LAND" in e.text for e in events_of(ticks, FailsafeTriggered))


def test_that_a_returning_heartbeat_cancels_the_pending_land() -> None:
    sut, clock, _ = hovering_autopilot(
        AutopilotConfig(gcs_loss_timeout_s=1.0, gcs_loss_land_delay_s=1.0)
    )
    sut.on_gcs_heartbeat(clock.t)
    tick_for(sut, clock, 1.5)
    assert sut.mode == Mode.LOITER
    sut.on_gcs_heartbeat(clock.t)
    ticks = tick_for(sut, clock, 0.01)
    assert any("regained" in e.text for t in ticks for e in t.events)
    for _ in range(30):
        sut.on_gcs_heartbeat(clock.t)
        tick_for(sut, clock, 0.1)
    assert sut.mode == Mode.LOITER


def test_that_no_gcs_failsafe_fires_before_any_heartbeat_was_seen() -> None:
    sut, clock, _ = hovering_autopilot(AutopilotConfig(gcs_loss_timeout_s=1.0))
    ticks = tick_for(sut, clock, 5.0)
    assert not events_of(ticks, FailsafeTriggered)
    assert sut.mode == Mode.LOITER


# ----------------------------------------------------------------------------- RA and crash


def test_that_a_non_finite_rl_output_hands_over_to_the_classical_controller() -> None:
    rl = FakeController("rl")
    classical = FakeController("pid")
    sut, clock, _ = hovering_autopilot(primary=rl, fallback=classical)
    assert tick_for(sut, clock, 0.01)[0].controller == "rl"
    rl.faulty = True
    tick = tick_for(sut, clock, 0.01)[0]
    assert tick.controller == "pid"
    assert all(math.isfinite(v) for v in tick.motor_rpm)
    takeover = events_of([tick], ControllerTakeover)
    assert len(takeover) == 1 and "non-finite" in takeover[0].text
    assert sut.using_fallback
    rl.faulty = False  # latched: stays on the classical controller
    assert tick_for(sut, clock, 0.5)[-1].controller == "pid"


@pytest.mark.parametrize(
    ("state_kwargs", "reason"),
    [
        (
            {"quat": (math.sin(math.radians(70) / 2), 0.0, 0.0, math.cos(math.radians(70) / 2))},
            "tilt",
        ),
        ({"omega": (0.0, 0.0, 20.0)}, "rate"),
        ({"pos": (0.0, 0.0, 4.5)}, "pos error"),
    ],
)
def test_that_attitude_rate_or_position_errors_beyond_limits_trigger_takeover(
    state_kwargs, reason
) -> None:
    rl, classical = FakeController("rl"), FakeController("pid")
    sut, clock, _ = hovering_autopilot(primary=rl, fallback=classical)
    tick = sut.update(
        make_state(clock.advance(0.01), **{"pos": (0.0, 0.0, 1.0), **state_kwargs}), clock.t
    )
    assert tick.controller == "pid"
    assert reason in events_of([tick], ControllerTakeover)[0].text


def test_that_a_faulty_classical_controller_lands_and_never_sends_nan() -> None:
    pid = FakeController("pid")
    sut, clock, _ = hovering_autopilot(primary=pid)
    pid.faulty = True
    tick = tick_for(sut, clock, 0.01)[0]
    assert all(math.isfinite(v) for v in tick.motor_rpm)
    assert sut.mode == Mode.LAND


def test_that_a_crash_disarms_and_stops_the_motors() -> None:
    sut, clock, _ = hovering_autopilot()
    tick = sut.update(make_state(clock.advance(0.01), pos=(0, 0, 1), collision=True), clock.t)
    assert tick.motors_off and not tick.armed and tick.mode == Mode.STANDBY
    assert len(events_of([tick], CrashDetected)) == 1
    assert tick_for(sut, clock, 0.1)[-1].motors_off


def test_that_rtl_and_land_are_refused_on_the_ground() -> None:
    sut = Autopilot(FakeController())
    sut.update(make_state(0.0), 0.0)
    assert sut.handle_command(ReturnToLaunch(), 0.0).result == MavResult.DENIED
    assert sut.handle_command(Land(), 0.0).result == MavResult.DENIED


def test_that_mode_changes_are_reported_as_events() -> None:
    sut, clock, _ = hovering_autopilot()
    sut.handle_command(Land(), clock.t)
    tick = tick_for(sut, clock, 0.01)[0]
    changed = events_of([tick], ModeChanged)
    assert any(e.text == "LOITER -> LAND: commanded" for e in changed)
    assert all(len(e.text) <= 50 for e in tick.events)


# ----------------------------------------------------------------------------- closed loop


physics = pytest.importorskip("sim_bridge.physics")


@pytest.fixture
def sim():
    vehicle = physics.VehicleSim()
    yield vehicle
    vehicle.close()


def _run(sut, sim, state, seconds, on_tick=None):
    log = []
    for _ in range(round(seconds * 100)):
        t = state.t_sim_s
        if on_tick is not None:
            on_tick(t)
        tick = sut.update(state, t)
        state = sim.step(tick.motor_rpm)
        log.append((t, tick, state))
    return state, log


def test_that_a_full_flight_takes_off_flies_offboard_and_lands_in_pybullet(sim) -> None:
    state = sim.reset()
    sut = Autopilot(CascadedPidController())
    state, _ = _run(sut, sim, state, 0.1)
    assert sut.handle_command(Arm(), state.t_sim_s).accepted
    assert sut.handle_command(Takeoff(1.0), state.t_sim_s).accepted
    state, log = _run(sut, sim, state, 4.5)
    z = np.array([s.pos_world_m[2] for _, _, s in log])
    assert sut.mode == Mode.LOITER
    assert z.max() < REST_Z + 1.0 + 0.05  # no take-off overshoot beyond 5 cm
    climb_rate = np.diff(z) / 0.01
    assert climb_rate.max() < 0.5 + 0.1
    target = (1.5, 0.0, z[-1])

    def send(t):
        sut.on_setpoint(target, math.pi / 2, t)

    state, _ = _run(sut, sim, state, 0.3, send)
    assert sut.handle_command(SetMode(Mode.OFFBOARD), state.t_sim_s).accepted
    state, log = _run(sut, sim, state, 6.0, send)
    err = np.array([math.dist(s.pos_world_m, target) for _, _, s in log[-200:]])
    assert err.max() < 0.05
    assert sut.handle_command(SetMode(Mode.LOITER), state.t_sim_s).accepted
    assert sut.handle_command(Land(), state.t_sim_s).accepted
    state, log = _run(sut, sim, state, 6.0)
    z = np.array([s.pos_world_m[2] for _, _, s in log])
    assert np.diff(z).min() / 0.01 > -0.3 - 0.1  # descent ≤ 0.3 m/s (+ tracking slack)
    assert sut.mode == Mode.STANDBY and not sut.armed
    assert log[-1][1].motors_off
    assert not any(s.collision for _, _, s in log)


def test_that_rtl_returns_home_and_lands_in_pybullet(sim) -> None:
    state = sim.reset()
    sut = Autopilot(CascadedPidController())
    state, _ = _run(sut, sim, state, 0.1)
    sut.handle_command(Arm(), state.t_sim_s)
    sut.handle_command(Takeoff(1.0), state.t_sim_s)
    state, _ = _run(sut, sim, state, 4.0)

    def send(t):
        sut.on_setpoint((2.0, 1.0, 1.0), 0.0, t)

    state, _ = _run(sut, sim, state, 0.3, send)
    sut.handle_command(SetMode(Mode.OFFBOARD), state.t_sim_s)
    state, _ = _run(sut, sim, state, 3.0, send)
    assert sut.handle_command(ReturnToLaunch(), state.t_sim_s).accepted
    state, _ = _run(sut, sim, state, 12.0)
    assert sut.mode == Mode.STANDBY
    assert math.hypot(state.pos_world_m[0], state.pos_world_m[1]) < 0.1


# ----------------------------------------------------------------------------- feed-forward


def offboard_autopilot(pos=(0.0, 0.0, 1.0), config=None):
    """An autopilot flying OFFBOARD on a position setpoint at ``pos`` (vehicle there too)."""
    sut, clock, primary = hovering_autopilot(config, pos=pos)
    stream(sut, clock, pos, 0.0, 0.1, pos=pos)
    assert sut.handle_command(SetMode(Mode.OFFBOARD), clock.t).accepted
    return sut, clock, primary


def test_that_the_flown_reference_does_not_depend_on_when_the_setpoint_arrived() -> None:
    p, v, a = (0.2, 0.0, 1.0), (0.5, -0.2, 0.1), (0.4, 0.0, -0.2)
    refs = []
    for delay_ticks in (0, 1):
        sut, clock, _ = offboard_autopilot()
        t0 = clock.t
        sp = OffboardSetpoint(p, v, a, 0.3, None, stamp_s=t0)
        tick_for(sut, clock, 0.01 * delay_ticks)
        assert sut.on_offboard_setpoint(sp, clock.t).accepted
        tick_for(sut, clock, 0.03 - 0.01 * delay_ticks)
        assert clock.t == pytest.approx(t0 + 0.03)
        refs.append(sut.update(make_state(t0 + 0.03, pos=(0.0, 0.0, 1.0)), t0 + 0.03).reference)
    assert refs[0] == refs[1]
    dt = 0.03
    assert refs[0].pos_world_m == pytest.approx(
        [p[k] + v[k] * dt + 0.5 * a[k] * dt * dt for k in range(3)])
    assert refs[0].vel_world_m_s == pytest.approx([v[k] + a[k] * dt for k in range(3)])
    assert refs[0].acc_world_m_s2 == a and refs[0].yaw_enu_rad == 0.3


def test_that_a_setpoint_stamped_ahead_is_flown_from_its_time_whenever_it_arrived() -> None:
    """The stamped preview: the planned reference sent before its time, each sample flown from
    its own time on (never earlier: no lead), however far ahead it came."""
    refs = []
    for ahead_s in (0.01, 0.05, 0.2):  # 0.01: each sample arrives just before its tick
        sut, clock, _ = offboard_autopilot()
        t0 = clock.t
        samples = [OffboardSetpoint((0.1 * k, 0.0, 1.0), (1.0, 0.0, 0.0), None, 0.0,
                                    stamp_s=t0 + 0.02 * k) for k in range(1, 11)]
        sent, flown = 0, []
        for _ in range(25):
            while sent < len(samples) and samples[sent].stamp_s <= clock.t + ahead_s + 1e-9:
                assert sut.on_offboard_setpoint(samples[sent], clock.t).accepted
                sent += 1
            flown.append(tick_for(sut, clock, 0.01)[-1].reference.pos_world_m)
        refs.append(flown)
    assert refs[1] == refs[0] and refs[2] == refs[0]
    sut, clock, _ = offboard_autopilot()
    sp = OffboardSetpoint((0.5, 0.0, 1.0), stamp_s=clock.t + 0.1)
    sut.on_offboard_setpoint(sp, clock.t)  # ahead: the hover setpoint is flown until then
    assert tick_for(sut, clock, 0.09)[-1].reference.pos_world_m == (0.0, 0.0, 1.0)
    assert tick_for(sut, clock, 0.02)[-1].reference.pos_world_m == (0.5, 0.0, 1.0)


def test_that_a_newer_setpoint_drops_the_queued_ones_stamped_at_or_after_it() -> None:
    queue = SetpointQueue()
    first = OffboardSetpoint((0.0, 0.0, 1.0))
    queue.push(first, 1.0, 1.2)  # arrived after its time: current at once
    for t in (1.3, 1.4, 1.5):
        queue.push(OffboardSetpoint((t, 0.0, 1.0)), t, 1.2)
    assert queue.current is first and queue.queued == 3
    newer = OffboardSetpoint((9.0, 0.0, 1.0))
    queue.push(newer, 1.4, 1.25)  # the newest word holds from 1.4 s on
    assert queue.queued == 2
    queue.advance(1.45)
    assert queue.current is newer and queue.current_t_s == 1.4 and queue.queued == 0
    late = SetpointQueue()  # a setpoint that comes after its time, queued ones before it
    late.push(first, 1.0, 1.0)
    for t in (1.3, 1.4):
        late.push(OffboardSetpoint((t, 0.0, 1.0)), t, 1.1)
    behind = OffboardSetpoint((1.35, 0.0, 1.0))
    late.push(behind, 1.35, 1.36)
    late.advance(1.5)  # the 1.3 s one was sent before it: never flown after it
    assert late.current is behind and late.queued == 0
    empty = SetpointQueue()
    empty.push(first, 2.0, 1.9)  # a stream's first setpoint: current at once, even ahead
    assert empty.current is first and empty.queued == 0
    for k in range(MAX_QUEUED + 5):  # a flood of future stamps stays bounded
        empty.push(first, 3.0 + k, 1.9)
    assert empty.queued == MAX_QUEUED and empty.dropped == 5  # counted, not silent
    empty.advance(1e9)
    assert empty.current_t_s == 3.0 + MAX_QUEUED + 4 and empty.queued == 0


def test_that_extrapolation_stops_at_half_a_second_and_foreign_stamps_count_from_arrival() -> None:
    sut, clock, _ = offboard_autopilot()
    sp = OffboardSetpoint((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), stamp_s=clock.t)
    sut.on_offboard_setpoint(sp, clock.t)
    ref = tick_for(sut, clock, 0.8)[-1].reference
    assert ref.pos_world_m == pytest.approx((0.5, 0.0, 1.0))  # Δt clamped to 0.5 s
    # MAVSDK stamps its own clock: a stamp far from the sim time counts as the arrival.
    for stamp in (1e6, -5.0):
        sut.on_offboard_setpoint(dataclasses.replace(sp, stamp_s=stamp), clock.t)
        ref = tick_for(sut, clock, 0.1)[-1].reference
        assert ref.pos_world_m == pytest.approx((0.1, 0.0, 1.0))


def test_that_a_velocity_setpoint_integrates_from_the_vehicle_position() -> None:
    sut, clock, primary = offboard_autopilot(pos=(0.3, 0.1, 1.0))
    vel = OffboardSetpoint(None, (0.5, 0.0, -0.1), yaw_enu_rad=0.2, stamp_s=clock.t)
    ticks = []
    for _ in range(20):  # 1 s at 20 Hz
        sut.on_offboard_setpoint(dataclasses.replace(vel, stamp_s=clock.t), clock.t)
        ticks += tick_for(sut, clock, 0.05, pos=(0.3, 0.1, 1.0))
    assert sut.mode == Mode.OFFBOARD
    ref = ticks[-1].reference
    assert ref.pos_world_m == pytest.approx((0.3 + 0.5, 0.1, 1.0 - 0.1))
    assert ref.vel_world_m_s == (0.5, 0.0, -0.1) and ref.yaw_enu_rad == 0.2
    assert primary.calls[-1][1] == ref
    # A position setpoint, then velocity again: integration restarts at the vehicle.
    sut.on_offboard_setpoint(OffboardSetpoint((0.0, 0.0, 1.0)), clock.t)
    tick_for(sut, clock, 0.05, pos=(1.0, 1.0, 1.0))
    sut.on_offboard_setpoint(dataclasses.replace(vel, stamp_s=clock.t), clock.t)
    ref = tick_for(sut, clock, 0.01, pos=(1.0, 1.0, 1.0))[0].reference
    assert ref.pos_world_m == pytest.approx((1.005, 1.0, 0.999))


def test_that_a_velocity_reference_neither_winds_up_nor_leaves_the_geofence() -> None:
    config = AutopilotConfig(geofence=Geofence((-2.0, -2.0, 0.0), (2.0, 2.0, 2.0)),
                             trust_radius_m=1.0)
    sut, clock, _ = offboard_autopilot(config=config)
    vel = OffboardSetpoint(None, (1.0, 0.0, 0.0), yaw_enu_rad=0.0)
    for _ in range(80):  # 4 s at 1 m/s, the vehicle stuck at the start
        sut.on_offboard_setpoint(vel, clock.t)
        ref = tick_for(sut, clock, 0.05)[-1].reference
    assert ref.pos_world_m == pytest.approx((1.0, 0.0, 1.0))
    for _ in range(40):  # the vehicle follows to the fence (x = 2): the reference stops there
        sut.on_offboard_setpoint(vel, clock.t)
        ref = tick_for(sut, clock, 0.05, pos=(1.9, 0.0, 1.0))[-1].reference
    assert 1.99 <= ref.pos_world_m[0] <= 2.0 and ref.vel_world_m_s == (0.0, 0.0, 0.0)


def test_that_a_yaw_rate_setpoint_integrates_the_yaw_reference() -> None:
    sut, clock, _ = offboard_autopilot()
    sp = OffboardSetpoint((0.0, 0.0, 1.0), yaw_rate_enu_rad_s=0.5)
    for _ in range(20):
        sut.on_offboard_setpoint(sp, clock.t)
        ref = tick_for(sut, clock, 0.05)[-1].reference
    assert ref.yaw_enu_rad == pytest.approx(0.5) and ref.yaw_rate_enu_rad_s == 0.5


def test_that_the_trust_radius_clamps_the_position_part_and_keeps_the_feed_forward() -> None:
    sut, clock, _ = offboard_autopilot()
    sp = OffboardSetpoint((5.0, 0.0, 1.0), (0.5, 0.0, 0.0), (0.1, 0.0, 0.0), 0.0)
    sut.on_offboard_setpoint(sp, clock.t)
    ticks = tick_for(sut, clock, 0.05)
    ref = ticks[-1].reference
    assert math.dist(ref.pos_world_m, (0.0, 0.0, 1.0)) == pytest.approx(2.5)
    assert ref.vel_world_m_s[0] > 0.5 and ref.acc_world_m_s2 == (0.1, 0.0, 0.0)
    assert len(events_of(ticks, SetpointClamped)) == 1
    outside = OffboardSetpoint((0.0, 100.0, 1.0), (0.5, 0.0, 0.0))
    assert "geofence" in sut.on_offboard_setpoint(outside, clock.t).reason
    bad = OffboardSetpoint((0.0, 0.0, 1.0), (math.nan, 0.0, 0.0))
    assert not sut.on_offboard_setpoint(bad, clock.t).accepted


# ----------------------------------------------------------------------------- restarts


def test_that_an_autopilot_started_in_the_air_holds_instead_of_cutting_the_motors() -> None:
    sut = Autopilot(FakeController())
    airborne = dataclasses.replace(make_state(30.0, pos=(2.0, 3.0, 1.2)),
                                   motor_rpm=(CRAZYFLIE_21.hover_rpm,) * 4)
    tick = sut.update(airborne, 30.0)
    assert sut.armed and sut.mode == Mode.LOITER
    assert not tick.motors_off
    assert tick.reference is not None and tick.reference.pos_world_m == (2.0, 3.0, 1.2)
    assert [e.text for e in tick.events if isinstance(e, RestartDetected)] == [
        "restarted in the air: holding"]
    assert sut.home_world_m is not None and sut.home_world_m[:2] == (2.0, 3.0)
    # a parked vehicle up high with its rotors stopped is not "flying": nothing arms
    parked = Autopilot(FakeController())
    parked.update(make_state(30.0, pos=(2.0, 3.0, 1.2)), 30.0)
    assert not parked.armed


def test_that_a_simulator_restart_disarms_and_forgets_the_old_timeline() -> None:
    sut, clock, _ = hovering_autopilot()
    ticks = stream(sut, clock, (0.5, 0.0, 1.0), 0.0, 1.0)
    assert sut.armed
    assert ticks[-1].reference is not None
    restarted = make_state(0.0)  # step 0, on the ground at the spawn point
    tick = sut.update(restarted, 0.0)
    assert not sut.armed and sut.mode == Mode.STANDBY and tick.motors_off
    assert sut.sim_restarts == 1
    texts = [e.text for e in tick.events if isinstance(e, RestartDetected)]
    assert texts and texts[0].startswith("sim restarted (step ")
    assert sut.update(make_state(0.01), 0.01).motors_off  # and stays down

# ----------------------------------------------------------------------------- missions


def test_that_auto_mission_needs_a_mission_inside_the_geofence_and_reports_its_state() -> None:
    from onboard.autopilot import StartMission
    from onboard.mission import MissionStep, StepKind
    from protocol.px4 import MissionState

    sut, clock, _ = hovering_autopilot()
    assert sut.mission_state == MissionState.NO_MISSION
    assert sut.handle_command(SetMode(Mode.MISSION), clock.t).result == MavResult.DENIED
    far = (MissionStep(0, StepKind.WAYPOINT, (500.0, 0.0), 1.0),)
    assert sut.load_mission(far, clock.t)
    assert sut.handle_command(StartMission(), clock.t).result == MavResult.DENIED  # geofence
    mission = (MissionStep(0, StepKind.WAYPOINT, (0.0, 0.3), 1.0),
               MissionStep(1, StepKind.LOITER, hold_s=0.5))
    assert sut.load_mission(mission, clock.t)
    assert sut.mission_state == MissionState.NOT_STARTED
    assert sut.handle_command(StartMission(), clock.t).accepted
    assert sut.mode == Mode.MISSION and sut.mission_state == MissionState.ACTIVE
    assert not sut.load_mission((), clock.t)  # not while it is flown
    ticks, pos = [], (0.0, 0.0, 1.0)
    for _ in range(1000):  # a perfect tracker: the vehicle sits on the reference
        tick = sut.update(make_state(clock.advance(0.01), pos=pos), clock.t)
        ticks.append(tick)
        pos = tick.reference.pos_world_m
        if sut.mission_state == MissionState.COMPLETE:
            break
    assert [s for t in ticks for s in t.reached] == [0, 1]
    assert sut.mission_state == MissionState.COMPLETE and sut.mission_current_seq == 2
    assert sut.mode == Mode.MISSION  # holds the last position, as PX4 does
    assert ticks[-1].reference.pos_world_m == pytest.approx((0.0, 0.3, 1.0 + REST_Z))
    assert sut.handle_command(ReturnToLaunch(), clock.t).accepted and sut.mode == Mode.RTL


def _point_to_polyline_m(p, polyline) -> float:
    best = math.inf
    q = np.asarray(p)
    for a_m, b_m in itertools.pairwise(polyline):
        a, ab = np.asarray(a_m), np.asarray(b_m) - np.asarray(a_m)
        u = 0.0 if not ab.any() else float(np.clip(np.dot(q - a, ab) / np.dot(ab, ab), 0, 1))
        best = min(best, float(np.linalg.norm(q - (a + u * ab))))
    return best


def test_that_rtl_retraces_the_flown_path_instead_of_a_straight_line_home() -> None:
    sut, clock, _ = hovering_autopilot()
    flown = [(0.0, 0.0, 1.0), (0.0, 2.0, 1.0), (2.0, 2.0, 1.0)]  # from hovering_autopilot's
    pos = flown[0]
    for goal in flown[1:]:  # an L: north 2 m, then east 2 m (a perfect tracker)
        while math.dist(pos, goal) > 1e-9:
            d = math.dist(pos, goal)
            f = min(1.0, 0.005 / d)
            pos = tuple(p + (g - p) * f for p, g in zip(pos, goal, strict=True))
            t = clock.advance(0.01)
            sut.on_setpoint(pos, 0.0, t)
            sut.update(make_state(t, pos=pos), t)
            if sut.mode != Mode.OFFBOARD:
                assert sut.handle_command(SetMode(Mode.OFFBOARD), t).accepted
    assert sut.handle_command(ReturnToLaunch(), clock.t).accepted and sut.mode == Mode.RTL
    refs = []
    for _ in range(3000):
        t = clock.advance(0.01)
        tick = sut.update(make_state(t, pos=pos), t)
        if tick.reference is None or sut.mode != Mode.RTL:
            break
        pos = tick.reference.pos_world_m  # the vehicle sits on the reference
        refs.append(pos)
    assert sut.mode == Mode.LAND
    # on the flown L: a corner is cut by at most half a breadcrumb spacing
    assert max(_point_to_polyline_m(p, flown) for p in refs) < 0.04
    assert min(math.dist(p, (0.0, 2.0, 1.0)) for p in refs) < 0.05  # via the corner
    assert math.hypot(pos[0], pos[1]) < 0.3  # and it lands near home


def test_that_rtl_without_a_known_path_lands_where_it_is() -> None:
    sut = Autopilot(FakeController())
    airborne = dataclasses.replace(make_state(30.0, pos=(2.0, 3.0, 1.2)),
                                   motor_rpm=(CRAZYFLIE_21.hover_rpm,) * 4)
    sut.update(airborne, 30.0)  # restarted in the air: no trail
    assert sut.handle_command(ReturnToLaunch(), 30.0).accepted
    assert sut.mode == Mode.LAND
