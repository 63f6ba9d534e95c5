"""The autopilot state machine: modes, commands, failsafes and runtime assurance, pure.

Time is an input (sim time, s); nothing here reads a clock, opens a socket or logs to
MAVLink. The onboard node feeds it:

- :meth:`Autopilot.update` once per vehicle state (100 Hz) → a :class:`Tick`: the motor
  command, the reference flown, the mode, and the events (STATUSTEXT material) since the
  last tick;
- :meth:`Autopilot.handle_command` for each decoded command → an :class:`Ack`
  (a ``MAV_RESULT`` and a reason);
- :meth:`Autopilot.on_offboard_setpoint` for each offboard setpoint (already converted to
  world ENU at the MAVLink boundary: position, velocity, acceleration, yaw or yaw rate,
  :class:`~onboard.offboard.OffboardSetpoint`), evaluated at every tick
  (:func:`~onboard.offboard.evaluate_at`); :meth:`Autopilot.on_setpoint` for a plain
  position + yaw;
- :meth:`Autopilot.on_gcs_heartbeat` for each ground-station heartbeat.

This module is only the state machine: nothing here knows a MAVLink frame or a mode number.
The wire encoding (PX4 custom modes, HEARTBEAT fields, command decoding) lives in
:mod:`protocol.px4` and :mod:`onboard.mavlink`. Modes (PX4 equivalents in
:mod:`onboard.mavlink.modes`):

============ ===========================================
mode         behaviour
============ ===========================================
STANDBY      disarmed, motors stopped
IDLE         armed on the ground, motors at idle speed
TAKEOFF      climbs along a ramp (≤ 0.5 m/s) → LOITER
LOITER       holds the position and yaw captured on entry
OFFBOARD     flies the streamed setpoint, with its feed-forward
LAND         descends (≤ 0.3 m/s), touchdown → disarm
RTL          retraces the flown path home → LAND (no path: LAND)
MISSION      flies the uploaded mission (:mod:`onboard.mission`), its own
             jerk-limited trajectory between the items; from the ground it
             first climbs to ``MIS_TAKEOFF_ALT`` unless item 0 is a take-off;
             at the end it holds the last position (a LAND or RTL item hands
             over to that mode)
============ ===========================================

Failsafes (all in sim time): offboard setpoint loss > ``offboard_loss_timeout_s``
(``COM_OF_LOSS_T``) → LOITER; GCS heartbeat loss > ``gcs_loss_timeout_s`` → LOITER, then
LAND after ``gcs_loss_land_delay_s`` (armed only once a GCS heartbeat has been seen);
OFFBOARD is refused unless a valid setpoint arrived within the last
``offboard_entry_window_s``; setpoints outside the geofence are rejected, those beyond the
trust radius clamped; a controller fault switches to the classical controller (latched
until the next arming); a collision disarms and stops the motors (:attr:`Autopilot.crashed`
until the next arming).

Altitudes in commands (take-off) are relative to home (the position at arming); the
MAVLink endpoint converts AMSL/NaN conventions before calling in.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from enum import Enum

from onboard.controllers.base import Controller, MotorRpm, Reference
from onboard.failsafe import (
    ArmingChanged,
    AssuranceLimits,
    CommandDenied,
    ControllerTakeover,
    CrashDetected,
    Event,
    FailsafeTriggered,
    Geofence,
    ModeChanged,
    RestartDetected,
    SetpointClamped,
    SetpointRejected,
    Severity,
    clamp_to_trust_radius,
    controller_fault,
)
from onboard.mission import Action as MissionAction
from onboard.mission import MissionLimits, MissionRunner, MissionStep
from onboard.mission import StepKind as MissionStepKind
from onboard.offboard import (
    OffboardSetpoint,
    SetpointQueue,
    evaluate_at,
    integrate,
    setpoint_time_s,
)
from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21, VehicleParams
from protocol.frames import wrap_angle_rad_scalar
from protocol.frames import yaw_rad_from_quat_xyzw_scalar as yaw_of
from protocol.messages import VehicleState
from protocol.px4 import FORCE_MAGIC, LandedState, MavResult, MissionState
from protocol.setpoints import OFFBOARD_TRUST_RADIUS_M

logger = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]

TRAIL_SPACING_M = 0.1
"""RTL: the flown path is remembered as a breadcrumb every this much travel, m."""
TRAIL_MAX_POINTS = 20_000
"""RTL: most breadcrumbs kept (2 km at the spacing; older ones are thinned beyond)."""
RTL_LEASH_M = 0.3
"""RTL: the reference waits while the vehicle is farther than this from it, m."""


# ----------------------------------------------------------------------------- modes


class Mode(Enum):
    """Flight modes of the autopilot."""

    STANDBY = "STANDBY"
    IDLE = "IDLE"
    TAKEOFF = "TAKEOFF"
    LOITER = "LOITER"
    OFFBOARD = "OFFBOARD"
    LAND = "LAND"
    RTL = "RTL"
    MISSION = "MISSION"



# ----------------------------------------------------------------------------- commands


@dataclass(frozen=True, slots=True)
class Arm:
    """``COMPONENT_ARM_DISARM`` with param1 = 1 (``force``: param2 = ``FORCE_MAGIC``)."""

    force: bool = False


@dataclass(frozen=True, slots=True)
class Disarm:
    """``COMPONENT_ARM_DISARM`` with param1 = 0 (``force`` allows disarming in flight)."""

    force: bool = False


@dataclass(frozen=True, slots=True)
class Takeoff:
    """``NAV_TAKEOFF``: climb to ``altitude_m`` above home (None: ``MIS_TAKEOFF_ALT``)."""

    altitude_m: float | None = None
    yaw_enu_rad: float | None = None


@dataclass(frozen=True, slots=True)
class Land:
    """``NAV_LAND`` here."""


@dataclass(frozen=True, slots=True)
class ReturnToLaunch:
    """``NAV_RETURN_TO_LAUNCH``."""


@dataclass(frozen=True, slots=True)
class StartMission:
    """``MISSION_START``: fly the mission from item ``first`` (None: the current item)."""

    first: int | None = None


@dataclass(frozen=True, slots=True)
class SetMissionCurrent:
    """``MISSION_SET_CURRENT`` / ``DO_SET_MISSION_CURRENT``: the item to fly next."""

    seq: int


@dataclass(frozen=True, slots=True)
class SetMode:
    """``DO_SET_MODE`` / ``SET_MODE``, already decoded (:mod:`onboard.mavlink.modes`)."""

    mode: Mode


Command = (Arm | Disarm | Takeoff | Land | ReturnToLaunch | SetMode | StartMission
           | SetMissionCurrent)


@dataclass(frozen=True, slots=True)
class Ack:
    """The answer to a command: a ``MAV_RESULT`` and a short reason (empty when accepted)."""

    result: MavResult
    reason: str = ""

    @property
    def accepted(self) -> bool:
        """True for ``MAV_RESULT_ACCEPTED``."""
        return self.result == MavResult.ACCEPTED


@dataclass(frozen=True, slots=True)
class SetpointResult:
    """What :meth:`Autopilot.on_setpoint` did with a setpoint."""

    accepted: bool
    reason: str = ""


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """Autopilot settings (exposed as MAVLink parameters by the node).

    Attributes:
        takeoff_alt_m: Default take-off altitude above home, m (``MIS_TAKEOFF_ALT``).
        takeoff_speed_m_s: Climb speed of the take-off ramp, m/s (≤ 0.5).
        land_speed_m_s: Descent speed, m/s (≤ 0.3).
        ramp_accel_m_s2: Acceleration of the take-off / RTL ramps, m/s² (smooth ends).
        takeoff_done_tol_m: Height error at which take-off is complete, m.
        rtl_speed_m_s: Speed of RTL along the retraced path, m/s.
        offboard_loss_timeout_s: Offboard setpoint loss timeout, s (``COM_OF_LOSS_T``).
        offboard_entry_window_s: OFFBOARD is accepted only if a valid setpoint arrived
            within this many seconds, s.
        offboard_entry_min_stream_s: ... and the unbroken stream (gaps ≤ the loss timeout)
            has lasted at least this long, s (0: one recent setpoint suffices, as MAVSDK
            ``offboard.start()`` needs).
        gcs_loss_timeout_s: GCS heartbeat loss timeout, s (0 disables).
        gcs_loss_land_delay_s: Time in the failsafe hold before landing, s.
        trust_radius_m: Offboard setpoints farther than this from the vehicle are clamped, m.
        geofence: Box in which setpoints are accepted.
        prearm_max_tilt_rad: Largest tilt to arm, rad.
        prearm_max_state_age_s: Largest age of the last state to arm, s.
        prearm_max_height_m: Largest height above the resting height to arm, m.
        prearm_max_speed_m_s: Largest speed to arm, m/s.
        idle_rpm_fraction: Motor speed when armed on the ground, × hover rpm.
        touchdown_height_m: Height above home below which landing may complete, m.
        touchdown_speed_m_s: Largest vertical speed of a touchdown, m/s.
        touchdown_hold_s: Time the touchdown condition must hold, s.
        assurance: Controller-fault limits (runtime assurance).
        mission: How missions are flown (speeds, limits, acceptance radius).
    """

    takeoff_alt_m: float = 1.0
    takeoff_speed_m_s: float = 0.5
    land_speed_m_s: float = 0.3
    ramp_accel_m_s2: float = 0.5
    takeoff_done_tol_m: float = 0.05
    rtl_speed_m_s: float = 0.5
    offboard_loss_timeout_s: float = 1.0
    offboard_entry_window_s: float = 0.5
    offboard_entry_min_stream_s: float = 0.0
    gcs_loss_timeout_s: float = 5.0
    gcs_loss_land_delay_s: float = 5.0
    trust_radius_m: float = OFFBOARD_TRUST_RADIUS_M
    geofence: Geofence = field(default_factory=Geofence)
    prearm_max_tilt_rad: float = math.radians(10.0)
    prearm_max_state_age_s: float = 0.1
    prearm_max_height_m: float = 0.1
    prearm_max_speed_m_s: float = 0.2
    idle_rpm_fraction: float = 0.3
    touchdown_height_m: float = 0.05
    touchdown_speed_m_s: float = 0.15
    touchdown_hold_s: float = 0.3
    assurance: AssuranceLimits = field(default_factory=AssuranceLimits)
    mission: MissionLimits = field(default_factory=MissionLimits)

    def __post_init__(self) -> None:
        """Enforce the issue's speed limits and positive timings."""
        if not 0.0 < self.takeoff_speed_m_s <= 0.5:
            raise ValueError("AutopilotConfig.takeoff_speed_m_s must be in (0, 0.5]")
        if not 0.0 < self.land_speed_m_s <= 0.3:
            raise ValueError("AutopilotConfig.land_speed_m_s must be in (0, 0.3]")
        for name in (
            "ramp_accel_m_s2",
            "offboard_loss_timeout_s",
            "offboard_entry_window_s",
            "trust_radius_m",
            "rtl_speed_m_s",
            "takeoff_alt_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"AutopilotConfig.{name} must be finite and > 0, got {value}")


# ----------------------------------------------------------------------------- output


@dataclass(frozen=True, slots=True)
class Tick:
    """The autopilot's answer to one vehicle state.

    Attributes:
        motor_rpm: Command for motors 0..3, rpm (all zero: motors stopped).
        reference: The reference flown this tick (None while on the ground).
        mode: Mode after this tick.
        armed: Armed after this tick.
        controller: Name of the controller that produced ``motor_rpm`` (``""`` if none).
        events: Events since the previous tick, oldest first.
        reached: Mission items reached since the previous tick (seq), oldest first.
    """

    motor_rpm: MotorRpm
    reference: Reference | None
    mode: Mode
    armed: bool
    controller: str
    events: tuple[Event, ...]
    reached: tuple[int, ...] = ()

    @property
    def motors_off(self) -> bool:
        """True when every motor is commanded to stop."""
        return not any(self.motor_rpm)


_AIRBORNE = (Mode.TAKEOFF, Mode.LOITER, Mode.OFFBOARD, Mode.LAND, Mode.RTL, Mode.MISSION)
_ZERO_RPM: MotorRpm = (0.0, 0.0, 0.0, 0.0)


class Autopilot:
    """The onboard autopilot state machine (pure; sim time in, commands and events out).

    Args:
        primary: The controller flown normally (the RL policy, or the PID itself).
        fallback: The verified classical controller runtime assurance switches to; None
            means the primary is the classical one (faults then trigger LAND).
        config: Settings.
        params: Vehicle parameters (hover rpm, resting height).
    """

    def __init__(
        self,
        primary: Controller,
        fallback: Controller | None = None,
        config: AutopilotConfig | None = None,
        params: VehicleParams = CRAZYFLIE_21,
    ) -> None:
        self.primary = primary
        self.fallback = fallback
        self.config = config if config is not None else AutopilotConfig()
        self.params = params
        self._events: list[Event] = []
        self.mode = Mode.STANDBY
        self._state: VehicleState | None = None
        self._state_t_s: float | None = None
        self._last_t_s: float | None = None
        self._home: Vec3 | None = None
        self._home_yaw_rad = 0.0
        self._hold_pos: Vec3 = (0.0, 0.0, 0.0)
        self._hold_yaw_rad = 0.0
        self._ramp_z_m = 0.0
        self._ramp_v_m_s = 0.0
        self._ramp_target_z_m = 0.0
        self._trail: list[Vec3] = []  # the flown path since arming (breadcrumbs), world ENU, m
        self._rtl_path: list[Vec3] = []  # RTL: the trail reversed, from where RTL began
        self._rtl_next = 0  # index in _rtl_path of the point the reference moves to
        self._touchdown_since_s: float | None = None
        self._setpoints = SetpointQueue()  # the one flown now, and those stamped for later
        self._setpoint_t_s: float | None = None  # its arrival
        self._vel_int_pos: Vec3 | None = None  # position reference of a velocity setpoint
        self._stream_start_s: float | None = None
        self._clamping = False
        self._last_reject_event_s = -math.inf
        self._gcs_seen = False
        self._gcs_last_s: float | None = None
        self._gcs_failsafe_since_s: float | None = None
        self._use_fallback = False
        self._crashed = False
        self._last_step_id: int | None = None  # of the last state: a step back = sim restart
        self.sim_restarts = 0
        self._mission: tuple[MissionStep, ...] = ()
        self._mission_index = 0
        self._mission_started = False
        self._runner: MissionRunner | None = None
        self._reached: list[int] = []

    # ------------------------------------------------------------------ read-outs
    @property
    def mission(self) -> tuple[MissionStep, ...]:
        """The mission loaded (:meth:`load_mission`), one step per item."""
        return self._mission

    @property
    def mission_current_seq(self) -> int:
        """The mission item being (or to be) flown; the item count once complete."""
        if self._runner is not None:
            return self._runner.current_seq
        return self._mission_index

    @property
    def mission_state(self) -> MissionState:
        """``MISSION_STATE`` for MISSION_CURRENT."""
        if not self._mission:
            return MissionState.NO_MISSION
        if self.mission_current_seq >= len(self._mission):
            return MissionState.COMPLETE
        if self.mode == Mode.MISSION:
            return MissionState.ACTIVE
        return MissionState.PAUSED if self._mission_started else MissionState.NOT_STARTED

    def mission_busy(self) -> str | None:
        """Why the mission may not be replaced now (None: it may): while it is being flown."""
        return "mission in progress" if self.mode == Mode.MISSION else None

    def load_mission(self, steps: tuple[MissionStep, ...], t_sim_s: float) -> bool:
        """Replace the mission (an accepted upload or a clear); False while one is flown."""
        if self.mission_busy() is not None:
            return False
        self._mission = steps
        self._mission_index = 0
        self._mission_started = False
        self._emit(Event(t_sim_s, f"mission of {len(steps)} items loaded", Severity.INFO))
        return True

    @property
    def _setpoint(self) -> Vec3 | None:
        """Position part of the latest accepted setpoint (None: none, or velocity only)."""
        sp = self._setpoints.current
        return sp.pos_world_m if sp is not None else None

    @property
    def _setpoint_yaw_rad(self) -> float | None:
        """Yaw of the latest accepted setpoint (None: none, or yaw rate / keep the yaw)."""
        sp = self._setpoints.current
        return sp.yaw_enu_rad if sp is not None else None

    @property
    def armed(self) -> bool:
        """True unless STANDBY."""
        return self.mode != Mode.STANDBY

    @property
    def using_fallback(self) -> bool:
        """True once runtime assurance has switched to the classical controller."""
        return self._use_fallback

    @property
    def home_world_m(self) -> Vec3 | None:
        """Position at the last arming, world ENU, m (None before the first)."""
        return self._home

    @property
    def landed_state(self) -> LandedState:
        """``MAV_LANDED_STATE`` for EXTENDED_SYS_STATE."""
        if self.mode in (Mode.STANDBY, Mode.IDLE):
            return LandedState.ON_GROUND
        if self.mode == Mode.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == Mode.LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def crashed(self) -> bool:
        """True from a collision in flight until the next arming."""
        return self._crashed

    def prearm_failure(self, t_sim_s: float) -> str | None:
        """Why arming would be refused now (None: the pre-arm checks pass).

        Args:
            t_sim_s: Sim time now, s.
        """
        c = self.config
        s = self._state
        if s is None or self._state_t_s is None:
            return "no vehicle state"
        if t_sim_s - self._state_t_s > c.prearm_max_state_age_s:
            return "vehicle state stale"
        qx, qy, _, _ = s.quat_world_xyzw
        if 1.0 - 2.0 * (qx * qx + qy * qy) < math.cos(c.prearm_max_tilt_rad):
            return "not level"
        if s.pos_world_m[2] - self._rest_z_m() > c.prearm_max_height_m:
            return "not on the ground"
        if math.sqrt(sum(v * v for v in s.vel_world_m_s)) > c.prearm_max_speed_m_s:
            return "moving"
        return None

    # ------------------------------------------------------------------ inputs
    def on_gcs_heartbeat(self, t_sim_s: float) -> None:
        """A ground-station HEARTBEAT arrived at sim time ``t_sim_s``."""
        self._gcs_seen = True
        self._gcs_last_s = t_sim_s

    def on_setpoint(
        self, pos_world_m: Vec3, yaw_enu_rad: float | None, t_sim_s: float
    ) -> SetpointResult:
        """A position setpoint (world ENU; yaw None = keep the current yaw reference).

        The same as :meth:`on_offboard_setpoint` with a position and a yaw only.
        """
        return self.on_offboard_setpoint(
            OffboardSetpoint(pos_world_m, yaw_enu_rad=yaw_enu_rad), t_sim_s)

    def on_offboard_setpoint(self, setpoint: OffboardSetpoint, t_sim_s: float) -> SetpointResult:
        """An offboard setpoint (world ENU), flown from the next tick on (one stamped for a
        later time than now: from that time on, :class:`~onboard.offboard.SetpointQueue`).

        Setpoints with a position outside the geofence or a non-finite part are rejected (the
        last valid one is kept and they do not count as proof of life); the STATUSTEXT for
        rejections is rate-limited to one per second.

        Args:
            setpoint: The setpoint (its stamp: :func:`~onboard.offboard.setpoint_time_s`).
            t_sim_s: Sim time of arrival, s.

        Returns:
            Whether it was accepted, and why not.
        """
        reason = setpoint.invalid_reason()
        if reason is not None:
            return self._reject(reason, t_sim_s)
        pos = setpoint.pos_world_m
        if pos is not None and not self.config.geofence.contains(pos):
            return self._reject("setpoint outside geofence", t_sim_s)
        last = self._setpoint_t_s
        if last is None or t_sim_s - last > self.config.offboard_loss_timeout_s:
            self._stream_start_s = t_sim_s
            self._setpoints.clear()  # a new stream: nothing queued by the last one is flown
        if pos is not None:
            self._vel_int_pos = None  # a later velocity-only setpoint starts afresh
        self._setpoints.push(setpoint, setpoint_time_s(setpoint.stamp_s, t_sim_s), t_sim_s)
        self._setpoint_t_s = t_sim_s
        return SetpointResult(True)

    def _reject(self, reason: str, t_sim_s: float) -> SetpointResult:
        if t_sim_s - self._last_reject_event_s >= 1.0:
            self._last_reject_event_s = t_sim_s
            self._emit(SetpointRejected(t_sim_s, reason, Severity.WARNING))
        return SetpointResult(False, reason)

    def handle_command(self, command: Command, t_sim_s: float) -> Ack:
        """Execute a command at sim time ``t_sim_s`` and answer it.

        Args:
            command: The decoded command.
            t_sim_s: Sim time of arrival, s.

        Returns:
            The ACK (``MAV_RESULT`` and a reason); refusals also produce a
            :class:`CommandDenied` event.
        """
        ack = self._dispatch(command, t_sim_s)
        if not ack.accepted:
            self._emit(
                CommandDenied(t_sim_s, f"{type(command).__name__}: {ack.reason}", Severity.WARNING)
            )
        return ack

    def _dispatch(self, command: Command, t: float) -> Ack:
        match command:
            case Arm(force=force):
                return self._arm(force, t)
            case Disarm(force=force):
                return self._disarm_cmd(force, t)
            case Takeoff(altitude_m=alt, yaw_enu_rad=yaw):
                return self._takeoff(alt, yaw, t)
            case Land():
                return self._land(t, "commanded")
            case ReturnToLaunch():
                return self._rtl(t)
            case SetMode(mode=mode):
                return self._set_mode(mode, t)
            case StartMission(first=first):
                if first is not None:
                    ack = self._set_mission_current(first, t)
                    if not ack.accepted:
                        return ack
                return self._set_mode(Mode.MISSION, t)
            case SetMissionCurrent(seq=seq):
                return self._set_mission_current(seq, t)
        return Ack(MavResult.UNSUPPORTED, "unknown command")  # pragma: no cover

    def _arm(self, force: bool, t: float) -> Ack:
        if self.armed:
            return Ack(MavResult.ACCEPTED)
        if not force:
            reason = self.prearm_failure(t)
            if reason is not None:
                return Ack(MavResult.DENIED, f"pre-arm: {reason}")
        s = self._state
        self._home = s.pos_world_m if s is not None else (0.0, 0.0, self._rest_z_m())
        self._trail = []
        self._home_yaw_rad = yaw_of(s.quat_world_xyzw) if s is not None else 0.0
        self._use_fallback = False
        self._crashed = False
        self.primary.reset()
        if self.fallback is not None:
            self.fallback.reset()
        self._gcs_failsafe_since_s = None
        self._set(Mode.IDLE, t, "armed")
        self._emit(ArmingChanged(t, "armed" + (" (forced)" if force else ""), Severity.INFO))
        return Ack(MavResult.ACCEPTED)

    def _disarm_cmd(self, force: bool, t: float) -> Ack:
        if not self.armed:
            return Ack(MavResult.ACCEPTED)
        if self.mode != Mode.IDLE and not force and not self._on_ground():
            return Ack(MavResult.DENIED, f"in flight (force with {FORCE_MAGIC})")
        self._disarm(t, "commanded" + (" (forced)" if force else ""))
        return Ack(MavResult.ACCEPTED)

    def _takeoff(self, altitude_m: float | None, yaw_enu_rad: float | None, t: float) -> Ack:
        if not self.armed:
            return Ack(MavResult.DENIED, "disarmed")
        if self.mode not in (Mode.IDLE, Mode.TAKEOFF, Mode.LOITER):
            return Ack(MavResult.TEMPORARILY_REJECTED, f"not in {self.mode.value}")
        alt = (
            self.config.takeoff_alt_m
            if altitude_m is None or math.isnan(altitude_m)
            else altitude_m
        )
        home = self._home or (0.0, 0.0, self._rest_z_m())
        target_z = home[2] + alt
        if not (math.isfinite(alt) and alt > 0.0) or not self.config.geofence.contains(
            (home[0], home[1], target_z)
        ):
            return Ack(MavResult.DENIED, f"bad altitude {alt}")
        s = self._state
        pos = s.pos_world_m if s is not None else home
        self._hold_pos = (pos[0], pos[1], target_z)
        if yaw_enu_rad is not None and math.isfinite(yaw_enu_rad):
            self._hold_yaw_rad = yaw_enu_rad
        elif self.mode == Mode.IDLE:
            self._hold_yaw_rad = yaw_of(s.quat_world_xyzw) if s is not None else self._home_yaw_rad
        self._ramp_z_m = pos[2]
        self._ramp_v_m_s = s.vel_world_m_s[2] if s is not None and self.mode != Mode.IDLE else 0.0
        self._ramp_target_z_m = target_z
        self._set(Mode.TAKEOFF, t, f"to {alt:.1f} m")
        return Ack(MavResult.ACCEPTED)

    def _land(self, t: float, reason: str) -> Ack:
        if not self.armed:
            return Ack(MavResult.DENIED, "disarmed")
        if self.mode == Mode.LAND:
            return Ack(MavResult.ACCEPTED)
        s = self._state
        pos = s.pos_world_m if s is not None else (0.0, 0.0, 0.0)
        self._hold_pos = pos
        if self.mode == Mode.IDLE:
            self._disarm(t, "land on the ground")
            return Ack(MavResult.ACCEPTED)
        self._ramp_z_m = pos[2]
        self._touchdown_since_s = None
        self._set(Mode.LAND, t, reason)
        return Ack(MavResult.ACCEPTED)

    def _rtl(self, t: float) -> Ack:
        if self.mode not in _AIRBORNE:
            return Ack(MavResult.DENIED, "not flying")
        if self.mode == Mode.RTL:
            return Ack(MavResult.ACCEPTED)
        s = self._state
        pos = s.pos_world_m if s is not None else (0.0, 0.0, 0.0)
        if not self._trail:
            # No flown path to retrace (e.g. restarted in the air): a straight line home could
            # cross a trunk, so land where it is.
            self._land(t, "RTL: no known path home, landing here")
            return Ack(MavResult.ACCEPTED)
        self._rtl_path = [pos, *reversed(self._trail)]
        self._rtl_next = 1
        self._hold_pos = pos
        self._set(Mode.RTL, t, "commanded: retracing the flown path")
        return Ack(MavResult.ACCEPTED)

    def _set_mode(self, mode: Mode, t: float) -> Ack:
        if mode == self.mode:
            return Ack(MavResult.ACCEPTED)
        if mode == Mode.OFFBOARD:
            return self._enter_offboard(t)
        if mode == Mode.LOITER:
            if self.mode in _AIRBORNE:
                self._enter_hold(t, "commanded")
            return Ack(MavResult.ACCEPTED)  # on the ground STANDBY/IDLE already report LOITER
        if mode == Mode.TAKEOFF:
            return self._takeoff(None, None, t)
        if mode == Mode.LAND:
            return self._land(t, "commanded")
        if mode == Mode.RTL:
            return self._rtl(t)
        if mode == Mode.MISSION:
            return self._enter_mission(t)
        return Ack(MavResult.UNSUPPORTED, f"mode {mode.value}")

    def _set_mission_current(self, seq: int, t: float) -> Ack:
        if not 0 <= seq < len(self._mission):
            return Ack(MavResult.DENIED, f"no mission item {seq}")
        self._mission_index = seq
        if self._runner is not None:  # flying: go to that item from here
            self._runner = None
            self._start_runner(t, from_ground=False)
        return Ack(MavResult.ACCEPTED)

    def _enter_mission(self, t: float) -> Ack:
        if not self.armed:
            return Ack(MavResult.DENIED, "disarmed")
        if not self._mission:
            return Ack(MavResult.DENIED, "no mission")
        home = self._home or (0.0, 0.0, self._rest_z_m())
        for step in self._mission:
            if step.xy is not None or step.z is not None:
                z = home[2] if step.z is None else (
                    home[2] + step.z if step.z_relative else step.z)
                xy = step.xy if step.xy is not None else home[:2]
                if not self.config.geofence.contains((xy[0], xy[1], z)):
                    return Ack(MavResult.DENIED, f"mission item {step.seq} outside geofence")
        if self._mission_index >= len(self._mission):
            self._mission_index = 0  # a complete mission starts again
        from_ground = self.mode == Mode.IDLE
        if self.mode in _AIRBORNE:
            self._hold_yaw_rad = self._current_reference_yaw()
        elif self._state is not None:
            self._hold_yaw_rad = yaw_of(self._state.quat_world_xyzw)
        self._gcs_failsafe_since_s = None
        self._set(Mode.MISSION, t, f"from item {self._mission_index}")
        self._start_runner(t, from_ground=from_ground)
        return Ack(MavResult.ACCEPTED)

    def _start_runner(self, t: float, *, from_ground: bool) -> None:
        s = self._state
        home = self._home or (0.0, 0.0, self._rest_z_m())
        here = s.pos_world_m if s is not None else home
        first = self._mission[self._mission_index]
        climb = from_ground and first.kind != MissionStepKind.TAKEOFF
        self._runner = MissionRunner(
            self._mission, self._mission_index, home=home, start_pos=here,
            start_yaw_rad=self._hold_yaw_rad, t_s=t, limits=self.config.mission,
            takeoff_z=home[2] + self.config.takeoff_alt_m if climb else None)
        self._mission_started = True

    def _enter_offboard(self, t: float) -> Ack:
        c = self.config
        if not self.armed:
            return Ack(MavResult.DENIED, "disarmed")
        if self._setpoint_t_s is None or t - self._setpoint_t_s > c.offboard_entry_window_s:
            return Ack(MavResult.DENIED, "no setpoint stream")
        if self._stream_start_s is None or t - self._stream_start_s < c.offboard_entry_min_stream_s:
            return Ack(MavResult.DENIED, "setpoint stream too short")
        self._clamping = False
        self._vel_int_pos = None
        self._gcs_failsafe_since_s = None
        if self.mode == Mode.IDLE and self._state is not None:
            self._hold_yaw_rad = yaw_of(self._state.quat_world_xyzw)
        elif self.mode in _AIRBORNE:
            self._hold_yaw_rad = self._current_reference_yaw()
        self._set(Mode.OFFBOARD, t, "commanded")
        return Ack(MavResult.ACCEPTED)

    # ------------------------------------------------------------------ tick
    def update(self, state: VehicleState, t_sim_s: float) -> Tick:
        """Advance the state machine by one vehicle state and compute the motor command.

        Args:
            state: The vehicle state of this tick.
            t_sim_s: Sim time of this tick, s (normally ``state.t_sim_s``).

        Returns:
            The tick's motor command, reference, mode and events.
        """
        if self._last_step_id is not None and state.step_id < self._last_step_id:
            self._on_sim_restart(state, t_sim_s)
        first = self._last_step_id is None
        self._last_step_id = state.step_id
        dt = CONTROL_DT_S if self._last_t_s is None else max(0.0, t_sim_s - self._last_t_s)
        dt = min(dt, 0.1)
        self._last_t_s = t_sim_s
        self._state = state
        self._state_t_s = t_sim_s
        self._setpoints.advance(t_sim_s)
        c = self.config
        if self.armed and self.mode != Mode.RTL and not self._on_ground():
            self._record_trail(state.pos_world_m)

        if self.armed and state.collision:
            self._emit(
                CrashDetected(t_sim_s, "crash: collision, motors stopped", Severity.CRITICAL)
            )
            self._crashed = True
            self._disarm(t_sim_s, "crash")
            return self._tick(_ZERO_RPM, None, "")

        if first and self._gcs_seen:  # a GCS heartbeat before the first state: it came now
            self._gcs_last_s = t_sim_s
        if first and not self.armed and self._airborne(state):
            self._resume_airborne(state, t_sim_s)

        self._check_failsafes(t_sim_s)

        reference = self._reference(state, t_sim_s, dt)
        if self.mode == Mode.STANDBY:
            return self._tick(_ZERO_RPM, None, "")
        if self.mode == Mode.IDLE or reference is None:
            idle = c.idle_rpm_fraction * self.params.hover_rpm
            return self._tick((idle, idle, idle, idle), None, "")
        return self._fly(state, reference, t_sim_s)

    def _fly(self, state: VehicleState, reference: Reference, t: float) -> Tick:
        limits = self.config.assurance
        controller = self.fallback if (self._use_fallback and self.fallback) else self.primary
        rpm = controller.compute(state, reference, t)
        fault = controller_fault(rpm, state, reference.pos_world_m, limits)
        if fault is None:
            return self._tick(rpm, reference, controller.name)
        if self.fallback is not None and not self._use_fallback:
            self._use_fallback = True
            self.fallback.reset()
            self._emit(
                ControllerTakeover(
                    t, f"RA: {fault}, {self.fallback.name} takes over", Severity.CRITICAL
                )
            )
            rpm = self.fallback.compute(state, reference, t)
            if all(math.isfinite(v) for v in rpm):
                return self._tick(rpm, reference, self.fallback.name)
            controller = self.fallback
        # The classical controller itself is off its envelope: land, and never send NaN.
        if not all(math.isfinite(v) for v in rpm):
            hover = self.params.hover_rpm
            rpm = (hover, hover, hover, hover)
            self._emit(FailsafeTriggered(t, f"{controller.name} fault: {fault}", Severity.CRITICAL))
            if self.mode != Mode.LAND:
                self._land(t, "controller fault")
        return self._tick(rpm, reference, controller.name)

    def _check_failsafes(self, t: float) -> None:
        c = self.config
        if self.mode == Mode.OFFBOARD:
            last = self._setpoint_t_s
            if last is None or t - last > c.offboard_loss_timeout_s:
                self._emit(
                    FailsafeTriggered(t, "offboard lost: failsafe -> HOLD", Severity.WARNING)
                )
                self._enter_hold(t, "offboard loss")
        if (
            c.gcs_loss_timeout_s > 0.0
            and self._gcs_seen
            and self._gcs_last_s is not None
            and self.mode in _AIRBORNE
        ):
            lost = t - self._gcs_last_s > c.gcs_loss_timeout_s
            if lost and self._gcs_failsafe_since_s is None:
                self._gcs_failsafe_since_s = t
                self._emit(
                    FailsafeTriggered(t, "GCS link lost: failsafe -> HOLD", Severity.WARNING)
                )
                if self.mode not in (Mode.LAND, Mode.LOITER):
                    self._enter_hold(t, "GCS link loss")
            elif lost and self._gcs_failsafe_since_s is not None and self.mode == Mode.LOITER:
                if t - self._gcs_failsafe_since_s >= c.gcs_loss_land_delay_s:
                    self._emit(
                        FailsafeTriggered(t, "GCS link lost: failsafe -> LAND", Severity.WARNING)
                    )
                    self._land(t, "GCS link loss")
            elif not lost and self._gcs_failsafe_since_s is not None:
                self._gcs_failsafe_since_s = None
                self._emit(Event(t, "GCS link regained", Severity.INFO))

    def _reference(self, state: VehicleState, t: float, dt: float) -> Reference | None:
        c = self.config
        mode = self.mode
        if mode in (Mode.STANDBY, Mode.IDLE):
            return None
        if mode == Mode.LOITER:
            return Reference(self._hold_pos, self._hold_yaw_rad)
        if mode == Mode.TAKEOFF:
            z, vz = self._advance_ramp(self._ramp_target_z_m, c.takeoff_speed_m_s, dt)
            hx, hy, _ = self._hold_pos
            if (
                abs(z - self._ramp_target_z_m) < 1e-9
                and abs(state.pos_world_m[2] - self._ramp_target_z_m) < c.takeoff_done_tol_m
            ):
                self._hold_pos = (hx, hy, self._ramp_target_z_m)
                self._set(Mode.LOITER, t, "take-off complete")
            return Reference((hx, hy, z), self._hold_yaw_rad, (0.0, 0.0, vz))
        if mode == Mode.LAND:
            return self._land_reference(state, t, dt)
        if mode == Mode.RTL:
            return self._rtl_reference(state, t, dt)
        if mode == Mode.MISSION:
            return self._mission_reference(state, t)
        return self._offboard_reference(state, t, dt)

    def _mission_reference(self, state: VehicleState, t: float) -> Reference:
        runner = self._runner
        assert runner is not None
        out = runner.update(state.pos_world_m, t)
        self._reached.extend(out.reached)
        for seq in out.reached:
            self._emit(Event(t, f"mission item {seq} reached", Severity.INFO))
        self._mission_index = runner.index
        ref = out.reference
        self._hold_yaw_rad = ref.yaw_enu_rad
        if runner.finished and out.reached:
            self._emit(Event(t, "mission complete", Severity.INFO))
        if out.action == MissionAction.LAND:
            self._land(t, "mission land")
        elif out.action == MissionAction.RTL:
            self._rtl(t)
        return ref

    def _offboard_reference(self, state: VehicleState, t: float, dt: float) -> Reference:
        """The latest setpoint evaluated now: extrapolated, integrated, clamped."""
        c = self.config
        sp = self._setpoints.current
        assert sp is not None
        ev = evaluate_at(sp, self._setpoints.current_t_s, t)
        vel = ev.vel_world_m_s
        pos = ev.pos_world_m
        if pos is None:  # velocity only: integrate, from the vehicle's position
            assert vel is not None
            here = self._vel_int_pos if self._vel_int_pos is not None else state.pos_world_m
            step = integrate(here, vel, dt)
            if c.geofence.contains(step):
                # kept within the trust radius, so a blocked vehicle does not wind it up
                here, _ = clamp_to_trust_radius(step, state.pos_world_m, c.trust_radius_m)
            else:
                vel = (0.0, 0.0, 0.0)  # stop at the fence
            self._vel_int_pos = pos = here
        target, clamped = clamp_to_trust_radius(pos, state.pos_world_m, c.trust_radius_m)
        if clamped and not self._clamping:
            self._emit(
                SetpointClamped(t, f"setpoint clamped to {c.trust_radius_m:.1f} m", Severity.NOTICE)
            )
        self._clamping = clamped
        rate = ev.yaw_rate_enu_rad_s
        if ev.yaw_enu_rad is not None:
            self._hold_yaw_rad = ev.yaw_enu_rad
        elif rate is not None:
            self._hold_yaw_rad = wrap_angle_rad_scalar(self._hold_yaw_rad + rate * dt)
        return Reference(target, self._hold_yaw_rad, vel, ev.acc_world_m_s2, rate)

    def _land_reference(self, state: VehicleState, t: float, dt: float) -> Reference:
        c = self.config
        home_z = self._home[2] if self._home is not None else self._rest_z_m()
        floor_z = home_z - 0.2  # below the ground, so the thrust keeps dropping at touchdown
        self._ramp_z_m = max(floor_z, self._ramp_z_m - c.land_speed_m_s * dt)
        near_ground = state.pos_world_m[2] - home_z < c.touchdown_height_m
        slow = abs(state.vel_world_m_s[2]) < c.touchdown_speed_m_s
        if (near_ground or state.in_contact) and slow:
            if self._touchdown_since_s is None:
                self._touchdown_since_s = t
            elif t - self._touchdown_since_s >= c.touchdown_hold_s:
                self._disarm(t, "landed")
        else:
            self._touchdown_since_s = None
        hx, hy, _ = self._hold_pos
        vz = -c.land_speed_m_s if self._ramp_z_m > floor_z else 0.0
        return Reference((hx, hy, self._ramp_z_m), self._hold_yaw_rad, (0.0, 0.0, vz))

    def _rtl_reference(self, state: VehicleState, t: float, dt: float) -> Reference:
        """RTL retraces the flown path (safe: it was flown) at ``rtl_speed_m_s``, the reference
        never more than :data:`RTL_LEASH_M` ahead of the vehicle (no corner is cut), then
        lands at the trail's first point (above home)."""
        c = self.config
        ref = self._hold_pos
        path = self._rtl_path
        if math.dist(state.pos_world_m, ref) < RTL_LEASH_M:
            budget = c.rtl_speed_m_s * dt
            while budget > 0.0 and self._rtl_next < len(path):
                target = path[self._rtl_next]
                gap = math.dist(ref, target)
                if gap <= budget:
                    ref, budget = target, budget - gap
                    self._rtl_next += 1
                else:
                    f = budget / gap
                    ref = (ref[0] + (target[0] - ref[0]) * f, ref[1] + (target[1] - ref[1]) * f,
                           ref[2] + (target[2] - ref[2]) * f)
                    budget = 0.0
            self._hold_pos = ref
        if self._rtl_next >= len(path) and math.hypot(
                state.pos_world_m[0] - ref[0], state.pos_world_m[1] - ref[1]) < 0.1:
            self._land(t, "RTL at home")
        return Reference(ref, self._hold_yaw_rad)

    def _record_trail(self, pos: Vec3) -> None:
        """Add a breadcrumb each :data:`TRAIL_SPACING_M` of travel (at most
        :data:`TRAIL_MAX_POINTS`: beyond, the oldest half is thinned)."""
        trail = self._trail
        if trail and math.dist(trail[-1], pos) < TRAIL_SPACING_M:
            return
        trail.append(pos)
        if len(trail) > TRAIL_MAX_POINTS:
            self._trail = trail[: TRAIL_MAX_POINTS // 2 : 2] + trail[TRAIL_MAX_POINTS // 2:]

    def _advance_ramp(self, target_z: float, v_max: float, dt: float) -> tuple[float, float]:
        """Move the ramp reference towards ``target_z``: trapezoidal speed, smooth stop."""
        a = self.config.ramp_accel_m_s2
        remaining = target_z - self._ramp_z_m
        direction = 1.0 if remaining >= 0.0 else -1.0
        v_stop = math.sqrt(2.0 * a * abs(remaining))
        v = min(v_max, v_stop, abs(self._ramp_v_m_s) + a * dt)
        step = v * dt
        if step >= abs(remaining):
            self._ramp_z_m, self._ramp_v_m_s = target_z, 0.0
        else:
            self._ramp_z_m += direction * step
            self._ramp_v_m_s = direction * v
        return self._ramp_z_m, self._ramp_v_m_s

    # ------------------------------------------------------------------ restarts
    def _airborne(self, state: VehicleState) -> bool:
        """Flying: not touching anything, above the touchdown height over the ground (the
        world's z = 0 plane; home is not known yet) and the rotors at least at half the hover
        speed (a vehicle that was being flown, not one dropped or parked up high)."""
        rpm = state.motor_rpm
        return (not state.in_contact
                and state.pos_world_m[2] - self._rest_z_m() > self.config.touchdown_height_m
                and sum(rpm) / len(rpm) > 0.5 * self.params.hover_rpm)

    def _resume_airborne(self, state: VehicleState, t: float) -> None:
        """This autopilot (re)started with the vehicle in the air (a restarted onboard
        process, the simulator frozen in lockstep meanwhile): arm and hold where it is
        instead of cutting the motors. Home is the point below; the GCS may resume the
        mission (offboard) or the failsafes take over as usual."""
        x, y, _ = state.pos_world_m
        self._home = (x, y, self._rest_z_m())
        self._home_yaw_rad = yaw_of(state.quat_world_xyzw)
        self.primary.reset()
        if self.fallback is not None:
            self.fallback.reset()
        self._emit(RestartDetected(t, "restarted in the air: holding", Severity.CRITICAL))
        self._emit(ArmingChanged(t, "armed: restarted in the air", Severity.INFO))
        self._hold_yaw_rad = self._home_yaw_rad
        self._enter_hold(t, "restarted in the air")

    def _on_sim_restart(self, state: VehicleState, t: float) -> None:
        """The simulator restarted (its step counter went back): the vehicle is on the ground
        at its spawn point and sim time began again. Forget everything that belongs to the old
        timeline (setpoints, timers, home), disarm and report it; never fly on."""
        was_armed = self.armed
        previous = self._last_step_id
        restarts, mission = self.sim_restarts + 1, self._mission
        Autopilot.__init__(self, self.primary, self.fallback, self.config, self.params)
        self.sim_restarts = restarts
        self._mission = mission  # an uploaded mission is the vehicle's, not the timeline's
        self.primary.reset()
        if self.fallback is not None:
            self.fallback.reset()
        self._emit(RestartDetected(
            t, f"sim restarted (step {previous} -> {state.step_id})", Severity.CRITICAL))
        if was_armed:
            self._emit(ArmingChanged(t, "disarmed: simulator restarted", Severity.INFO))
        logger.warning("simulator restarted (step %s -> %d): disarmed, timeline reset",
                       previous, state.step_id)

    # ------------------------------------------------------------------ helpers
    def _enter_hold(self, t: float, reason: str) -> None:
        s = self._state
        self._hold_yaw_rad = self._current_reference_yaw()
        if s is not None:
            self._hold_pos = s.pos_world_m
        self._set(Mode.LOITER, t, reason)

    def _current_reference_yaw(self) -> float:
        if self.mode == Mode.OFFBOARD and self._setpoint_yaw_rad is not None:
            return self._setpoint_yaw_rad
        return self._hold_yaw_rad

    def _disarm(self, t: float, reason: str) -> None:
        self._set(Mode.STANDBY, t, reason)
        self._emit(ArmingChanged(t, f"disarmed: {reason}", Severity.INFO))

    def _set(self, mode: Mode, t: float, reason: str) -> None:
        if mode == self.mode:
            return
        old = self.mode
        self.mode = mode
        if old == Mode.MISSION:
            if self._runner is not None:
                self._mission_index = self._runner.index
            self._runner = None
        logger.info("mode %s -> %s (%s) at t=%.2f s", old.value, mode.value, reason, t)
        self._emit(ModeChanged(t, f"{old.value} -> {mode.value}: {reason}", Severity.INFO))

    def _emit(self, event: Event) -> None:
        self._events.append(event)

    def _tick(self, rpm: MotorRpm, reference: Reference | None, controller: str) -> Tick:
        events = tuple(self._events)
        self._events.clear()
        reached = tuple(self._reached)
        self._reached.clear()
        return Tick(rpm, reference, self.mode, self.armed, controller, events, reached)

    def _on_ground(self) -> bool:
        s = self._state
        if s is None:
            return True
        home_z = self._home[2] if self._home is not None else self._rest_z_m()
        return s.in_contact or s.pos_world_m[2] - home_z < self.config.touchdown_height_m

    def _rest_z_m(self) -> float:
        return self.params.collision_height_m / 2.0

