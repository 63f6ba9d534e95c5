"""The mission executor: flies a :class:`~ground_station.plan.MissionPlan` through MAVLink.

A pure state machine, driven like MAVSDK drives an offboard app: the caller feeds it the
vehicle's frames (:meth:`MissionExecutor.on_frame`) and calls :meth:`MissionExecutor.tick`
often (on every frame and at least at 20 Hz of wall time); both take the wall time as an
argument, and every frame to send comes back as bytes.

Phases: ``waiting`` (for telemetry) → ``arming`` (sets MIS_TAKEOFF_ALT, arms) →
``taking_off`` → ``starting_offboard`` (streams the first setpoint for 0.5 s of sim time,
then asks for OFFBOARD) → ``following`` (the reference of :mod:`ground_station.reference`,
indexed by the sim time read from telemetry; a setpoint for every new telemetry sample and
at least every 50 ms of wall time) → ``landing`` → ``completed``. ``abort`` → hold, then land
→ ``aborted``. Failures (``failed``) say why: arming refused, the vehicle disarmed or
crashed in the air (the typed crash signal of :mod:`protocol.px4` in its HEARTBEAT, never the
wording of a STATUSTEXT), the link never came.

Trust radius: when the vehicle links, the executor reads its ``OFB_TRUST_RAD``
(PARAM_REQUEST_READ, asked again when offboard starts if unanswered) and keeps the follower's
carrot :data:`protocol.setpoints.GROUND_TRUST_MARGIN_M` inside it; if no answer has come when
the reference starts, the follower keeps the protocol default (2.0 m against 2.5 m).

Feed-forward (``feedforward``, on by default; ``--no-feedforward`` turns it off): every
setpoint carries the reference's velocity and acceleration
(:meth:`~ground_station.reference.ReferenceFollower.update`: those of the clock as it ran) in
SET_POSITION_TARGET_LOCAL_NED with
:data:`protocol.px4.TYPE_MASK_FULL` (position, velocity, acceleration, yaw and yaw rate),
stamped with the sim time of the sample; off,
the frames are position + yaw (:data:`protocol.px4.TYPE_MASK_POSITION_YAW`) as before.

Stamped preview: each setpoint is the reference at the telemetry's sim time plus
:data:`SETPOINT_PREVIEW_S`, stamped with that time, so it reaches the vehicle before its time
and waits there until then (:class:`onboard.offboard.SetpointQueue`): the vehicle flies each
sample at its own time (no lead), and what it flies no longer depends on how late in sim time
the ground station's setpoints arrive — which at ``--speed max``, or with the cores shared, is
tens of milliseconds, over which the vehicle would otherwise extrapolate the last setpoint
holding its acceleration. The follower (its gates and its trust-radius carrot) judges the
vehicle's position of that telemetry sample. The planned reference is logged at the stamps.

Telemetry loss (no frame for ``telemetry_timeout_s`` of wall time) pauses the mission: the
reference clock cannot advance (it runs on telemetry time) and the last setpoint keeps
streaming, so the vehicle holds; when telemetry returns the mission resumes, re-entering
OFFBOARD if the vehicle left it meanwhile.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

from ground_station.plan import ARRIVAL_SUFFIX, MissionPlan, build_segments
from ground_station.reference import ReferenceFollower, ReferenceSample
from ground_station.vehicle_client import VehicleClient
from protocol.messages import SEGMENT_KINDS, PlannedReference
from protocol.px4 import MavCmd, MavResult
from protocol.setpoints import TRUST_RADIUS_PARAM, ground_trust_radius_m

logger = logging.getLogger(__name__)

SETPOINT_PREVIEW_S = 0.4
"""How far ahead of the telemetry's sim time each setpoint is sampled and stamped, s: the
setpoint's sim-time latency it absorbs (``--speed max`` at ~13x real time with the lockstep
link: ~30 ms of wall time; 0.2 s until the link made the loop faster, README "The reference and
the setpoints it streams"). Below the vehicle's stamp window
(:data:`onboard.offboard.MAX_EXTRAPOLATION_S`, 0.5 s)."""

SETPOINT_PERIOD_WALL_S = 0.05
GCS_HEARTBEAT_PERIOD_S = 1.0
GCS_HEARTBEAT_PERIOD_SIM_S = 0.5
COMMAND_RETRY_S = 0.5
OFFBOARD_PRESTREAM_SIM_S = 0.6
TAKEOFF_SETTLED_M = 0.05
TAKEOFF_SETTLED_M_S = 0.05
TAKEOFF_SETTLE_SIM_S = 0.5
START_TOLERANCE_M = 0.5
ACTIVE_PHASES = ("waiting", "arming", "taking_off", "starting_offboard", "following",
                 "landing", "aborting")
FINAL_PHASES = ("completed", "aborted", "failed")
ABORT_HOLD_SIM_S = 1.0
"""An abort holds the vehicle where it is for this long (sim time, s) before it lands."""


@dataclass(slots=True)
class Progress:
    """What the mission daemon reports (``canopy mission status``)."""

    phase: str = "waiting"
    label: str = ""
    segment: int = 0
    segments_total: int = 0
    targets_inspected: int = 0
    targets_total: int = 0
    t_sim_s: float = 0.0
    paused: bool = False
    failure: str | None = None
    events: list[str] = field(default_factory=list)

    def to_map(self) -> dict[str, Any]:
        """A plain dict (msgpack/JSON)."""
        return {"phase": self.phase, "label": self.label, "segment": self.segment,
                "segments_total": self.segments_total,
                "targets_inspected": self.targets_inspected,
                "targets_total": self.targets_total, "t_sim_s": self.t_sim_s,
                "paused": self.paused, "failure": self.failure, "events": self.events[-20:]}


class ExecutorBase:
    """What both executors share: the plan, the client, the progress, and the start of a tick.

    The GCS heartbeat pacing, the telemetry-loss pause and resume, the crash failure and the
    simulator-restart abort (:meth:`_tick_prelude`), the start-position check
    (:meth:`_at_start`), the abort's hold-then-land (:meth:`abort`, ``_phase_aborting``) and
    the command retry pacing. A subclass sets :attr:`PAUSE_EVENT` and
    :attr:`CRASH_IGNORED_PHASES` and supplies its phases (``_phase_<name>``).

    Args:
        plan: The plan.
        client: The MAVLink client (a new one by default).
        telemetry_timeout_s: Wall time without a frame after which the link counts as lost, s.
        segments_total: ``progress.segments_total``.
    """

    PAUSE_EVENT = "telemetry lost: pausing (vehicle holds)"
    """The event of a telemetry loss."""
    CRASH_IGNORED_PHASES: tuple[str, ...] = ("waiting", "arming")
    """Phases in which a crash report does not fail the mission (the vehicle is on the ground)."""

    def __init__(self, plan: MissionPlan, client: VehicleClient | None, *,
                 telemetry_timeout_s: float, segments_total: int) -> None:
        self.plan = plan
        self.client = client if client is not None else VehicleClient()
        self.telemetry_timeout_s = telemetry_timeout_s
        self.progress = Progress(segments_total=segments_total,
                                 targets_total=plan.targets_total)
        self._last_command_wall: float | None = None
        self._abort_hold_from_sim_s: float | None = None  # sim time the abort's hold began
        self._last_heartbeat_wall: float | None = None
        self._last_heartbeat_sim = 0.0

    def abort(self, reason: str = "operator abort") -> None:
        """Hold, then land; the mission ends ``aborted``."""
        if self.progress.phase in FINAL_PHASES:
            return
        self._event(f"abort: {reason}")
        self.progress.phase = "aborting"
        self._last_command_wall = None
        self._abort_hold_from_sim_s = None

    # ------------------------------------------------------------------ helpers
    def _event(self, text: str) -> None:
        logger.info("mission %s: %s", self.plan.mission, text)
        self.progress.events.append(text)

    def _fail(self, why: str) -> None:
        self.progress.phase = "failed"
        self.progress.failure = why
        self._event(f"failed: {why}")

    def _retry_due(self, wall_s: float) -> bool:
        if self._last_command_wall is None or wall_s - self._last_command_wall >= COMMAND_RETRY_S:
            self._last_command_wall = wall_s
            return True
        return False

    def _on_link_change(self, wall_s: float) -> None:
        """Called when the link is lost or back (after its event); nothing by default."""

    def _tick_prelude(self, wall_s: float) -> tuple[list[bytes], bool]:
        """The start of every tick: the frames to send, and whether the tick stops here.

        Sends the GCS heartbeat when due; stops in a final phase; pauses or resumes on
        telemetry loss or return; fails on a crash in flight; aborts on a simulator restart.
        """
        out: list[bytes] = []
        tel = self.client.telemetry
        prog = self.progress
        # Proof of life for the vehicle's GCS-loss failsafe, which counts sim time: at least
        # 1 Hz of wall time *and* 2 Hz of sim time (at --speed max the sim runs ~30x).
        if self._last_heartbeat_wall is None or \
                wall_s - self._last_heartbeat_wall >= GCS_HEARTBEAT_PERIOD_S or \
                tel.t_sim_s - self._last_heartbeat_sim >= GCS_HEARTBEAT_PERIOD_SIM_S:
            self._last_heartbeat_wall = wall_s
            self._last_heartbeat_sim = tel.t_sim_s
            out.append(self.client.heartbeat())
        if prog.phase in FINAL_PHASES:
            return out, True
        linked = tel.last_rx_wall_s is not None and \
            wall_s - tel.last_rx_wall_s <= self.telemetry_timeout_s
        if prog.phase != "waiting" and linked == prog.paused:
            prog.paused = not linked
            self._event(self.PAUSE_EVENT if prog.paused else "telemetry back: resuming")
            self._on_link_change(wall_s)
        prog.t_sim_s = tel.t_sim_s
        if tel.crashed and prog.phase not in self.CRASH_IGNORED_PHASES:
            self._fail("the vehicle reported a crash")
            return out, True
        if tel.sim_restarts and prog.phase != "waiting":
            # A new timeline: the vehicle is back on the ground at its spawn point, disarmed by
            # its autopilot; nothing of the plan's sim-time schedule holds any more.
            prog.phase = "aborted"
            prog.failure = ("the simulator restarted: the vehicle is back at its spawn point, "
                            "disarmed; mission aborted")
            self._event("aborted: the simulator restarted")
            return out, True
        return out, False

    def _run_phase(self, wall_s: float) -> list[bytes]:
        """Run the current phase's handler (``_phase_<phase>``); return its frames."""
        frames: list[bytes] = getattr(self, f"_phase_{self.progress.phase}")(wall_s)
        return frames

    def _at_start(self) -> bool:
        """Whether the vehicle has reported a position and a heartbeat at the mission start.

        False while it has not yet, or when it is elsewhere (then the mission has failed).
        """
        tel = self.client.telemetry
        if tel.pos_world_m is None or tel.last_heartbeat_wall_s is None:
            return False
        dx = tel.pos_world_m[0] - self.plan.start_m[0]
        dy = tel.pos_world_m[1] - self.plan.start_m[1]
        if math.hypot(dx, dy) > START_TOLERANCE_M:
            self._fail(f"the vehicle is at ({tel.pos_world_m[0]:.2f}, {tel.pos_world_m[1]:.2f})"
                       f" m, not at the mission start ({self.plan.start_m[0]:.2f}, "
                       f"{self.plan.start_m[1]:.2f}) m")
            return False
        return True

    def _phase_aborting(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        if not tel.armed:
            self.progress.phase = "aborted"
            return []
        if self._abort_hold_from_sim_s is None:  # first: hold where it is
            self._abort_hold_from_sim_s = tel.t_sim_s
            self._last_command_wall = wall_s
            return [self.client.set_mode_hold()]
        if tel.t_sim_s - self._abort_hold_from_sim_s >= ABORT_HOLD_SIM_S:  # then land
            self.progress.phase = "landing"
            self._last_command_wall = wall_s
            return [self.client.land()]
        return []


class MissionExecutor(ExecutorBase):
    """Flies one plan. Not thread-safe: call from one loop."""

    def __init__(self, plan: MissionPlan, client: VehicleClient | None = None, *,
                 telemetry_timeout_s: float = 1.0,
                 feedforward: bool = True, hold_start: bool = False,
                 preview_s: float = SETPOINT_PREVIEW_S) -> None:
        """``hold_start``: in ``following``, hold the reference's first pose until
        :meth:`release_at` names the sim time its clock starts at (a fleet's common start;
        :attr:`holding_start` says when it holds). ``preview_s``: the stamped preview, s (0:
        each setpoint is the reference at its telemetry's time)."""
        segments = build_segments(plan)
        super().__init__(plan, client, telemetry_timeout_s=telemetry_timeout_s,
                         segments_total=len(segments))
        self.feedforward = feedforward
        self.preview_s = preview_s
        self.segments = segments
        self.follower = ReferenceFollower(self.segments)
        # Inspection targets: the gated holds, less the arrival gates of scans and orbits.
        self._gated = {i for i, s in enumerate(self.segments)
                       if s.release is not None and not s.label.endswith(ARRIVAL_SUFFIX)}
        self._last_setpoint_wall: float | None = None
        self._last_setpoint: ReferenceSample | None = None
        self._last_setpoint_t_s = 0.0  # its stamp, s
        self._done_at_s: float | None = None  # the stamp at which the reference was complete
        self._answer = True  # this tick may send a setpoint (see tick)
        self._telemetry_t_at_send = -1.0
        self._offboard_stream_from: float | None = None
        self._settled_since: float | None = None
        self._trust_radius_settled = False
        # The planned reference, published on gs/reference for the log (see take_references).
        labels = list(plan.target_labels)
        self._target_of_segment = [
            labels.index(s.label) if i in self._gated and s.label in labels else -1
            for i, s in enumerate(self.segments)]
        self._references: list[PlannedReference] = []
        self._reference_seq = 0
        self._reference_t = -1.0
        self._hold_start = hold_start
        self._release_sim_s: float | None = None
        self._clock_started = not hold_start

    # ------------------------------------------------------------------ the common start
    @property
    def holding_start(self) -> bool:
        """True while the vehicle is in offboard at the reference's first pose, waiting for
        :meth:`release_at` (or for the sim time it named)."""
        return self.progress.phase == "following" and not self._clock_started

    def release_at(self, t_sim_s: float) -> None:
        """Start the reference clock at sim time ``t_sim_s``, s (``hold_start`` only)."""
        self._release_sim_s = t_sim_s

    # ------------------------------------------------------------------ inputs
    def on_frame(self, frame: bytes, wall_s: float) -> None:
        """One MAVLink frame from the vehicle."""
        self.client.feed(frame, wall_s)

    # ------------------------------------------------------------------ helpers
    @property
    def _t_ref_s(self) -> float:
        """The sim time the reference is sampled and stamped at: the telemetry's plus the
        stamped preview, s."""
        return self.client.telemetry.t_sim_s + self.preview_s

    def _setpoint(self, sample: ReferenceSample, wall_s: float) -> bytes:
        if sample is not self._last_setpoint:  # a resent sample keeps its stamp
            self._last_setpoint_t_s = self._t_ref_s
        self._last_setpoint = sample
        self._last_setpoint_wall = wall_s
        self._telemetry_t_at_send = self.client.telemetry.t_sim_s
        if not self.feedforward:
            return self.client.setpoint(sample.pos_world_m, sample.yaw_enu_rad,
                                        self._last_setpoint_t_s)
        return self.client.setpoint(sample.pos_world_m, sample.yaw_enu_rad,
                                    self._last_setpoint_t_s,
                                    vel_world_m_s=sample.vel_world_m_s,
                                    acc_world_m_s2=sample.acc_world_m_s2,
                                    yaw_rate_enu_rad_s=sample.yaw_rate_enu_rad_s)

    def _record_reference(self, t_sim_s: float, sample: ReferenceSample) -> None:
        """Queue the planned reference of a new sim time (before the trust-radius clamp; its
        derivatives are the follower's, those of the clock as it ran)."""
        if t_sim_s <= self._reference_t or sample.done:
            return
        self._reference_t = t_sim_s
        index = sample.segment_index
        self._references.append(PlannedReference(
            self._reference_seq, t_sim_s, sample.planned, sample.yaw_enu_rad, index,
            SEGMENT_KINDS.index(self.segments[index].kind), self._target_of_segment[index],
            sample.vel_world_m_s, sample.acc_world_m_s2, sample.yaw_rate_enu_rad_s))
        self._reference_seq += 1

    def take_references(self) -> list[PlannedReference]:
        """The planned-reference samples since the last call, oldest first."""
        out, self._references = self._references, []
        return out

    def _first_sample(self) -> ReferenceSample:
        pos, yaw = self.segments[0].start
        return ReferenceSample((float(pos[0]), float(pos[1]), float(pos[2])), float(yaw), 0,
                               self.segments[0].label, False, False)

    # ------------------------------------------------------------------ the machine
    def tick(self, wall_s: float, *, setpoint: bool = True) -> list[bytes]:
        """Advance the mission; return the frames to send to the vehicle.

        ``setpoint=False``: advance on this telemetry (phases, the reference's clock and gates)
        but send no setpoint for it — a newer sample is already queued, and its tick answers
        (the daemon's drain: every sample judged in order, only the newest answered).
        """
        self._answer = setpoint
        out, stop = self._tick_prelude(wall_s)
        if stop:
            return out
        prog = self.progress
        if prog.paused:
            streaming = prog.phase in ("starting_offboard", "following")
            due = wall_s - (self._last_setpoint_wall or 0.0) >= SETPOINT_PERIOD_WALL_S
            if self._last_setpoint is not None and streaming and due:
                out.append(self._setpoint(self._last_setpoint, wall_s))
            return out
        out += self._run_phase(wall_s)
        return out

    def _phase_waiting(self, wall_s: float) -> list[bytes]:
        if not self._at_start():
            return []
        self._event("vehicle linked; arming")
        self.progress.phase = "arming"
        self._last_command_wall = None
        return [self.client.param_set("MIS_TAKEOFF_ALT", self.plan.takeoff_alt_m),
                self.client.param_request_read(TRUST_RADIUS_PARAM)]

    def _settle_trust_radius(self) -> None:
        """Fix the follower's trust radius once, from the vehicle's answer or the default."""
        if self._trust_radius_settled:
            return
        self._trust_radius_settled = True
        vehicle_m = self.client.telemetry.params.get(TRUST_RADIUS_PARAM)
        if vehicle_m is None or not vehicle_m > 0.0:
            self._event(f"no {TRUST_RADIUS_PARAM} from the vehicle; trust radius "
                        f"{self.follower.trust_radius_m:.2f} m (default)")
            return
        self.follower.trust_radius_m = ground_trust_radius_m(vehicle_m)
        self._event(f"vehicle {TRUST_RADIUS_PARAM} {vehicle_m:.2f} m; trust radius "
                    f"{self.follower.trust_radius_m:.2f} m")

    def _phase_arming(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        if tel.armed:
            self._event("armed; taking off")
            self.progress.phase = "taking_off"
            self._last_command_wall = wall_s
            return [self.client.takeoff()]
        ack = self.client.acks.get(MavCmd.COMPONENT_ARM_DISARM)
        if ack is not None and ack != MavResult.ACCEPTED:
            texts = "; ".join(tel.status_texts[-2:])
            self._fail(f"arming refused (MAV_RESULT {ack}){': ' + texts if texts else ''}")
            return []
        return [self.client.arm()] if self._retry_due(wall_s) else []

    def _phase_taking_off(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        if not tel.armed:
            self._fail("the vehicle disarmed during take-off")
            return []
        assert tel.pos_world_m is not None
        # Done when the vehicle has settled at the take-off altitude for TAKEOFF_SETTLE_SIM_S of
        # sim time (judged on the sim-clock position stream, not on the wall-clock heartbeat),
        # so offboard starts from the same steady hover at any --speed.
        settled = abs(tel.pos_world_m[2] - self.plan.takeoff_alt_m) <= TAKEOFF_SETTLED_M and \
            abs(tel.vel_world_m_s[2]) <= TAKEOFF_SETTLED_M_S
        if not settled:
            self._settled_since = None
        elif self._settled_since is None:
            self._settled_since = tel.t_sim_s
        if self._settled_since is not None and \
                tel.t_sim_s - self._settled_since >= TAKEOFF_SETTLE_SIM_S:
            self._event("take-off complete; starting offboard")
            self.progress.phase = "starting_offboard"
            self._offboard_stream_from = tel.t_sim_s
            self._last_command_wall = None
            out = [self._setpoint(self._first_sample(), wall_s)]
            if TRUST_RADIUS_PARAM not in tel.params:
                out.append(self.client.param_request_read(TRUST_RADIUS_PARAM))
            return out
        ack = self.client.acks.get(MavCmd.NAV_TAKEOFF)
        if ack is not None and ack != MavResult.ACCEPTED:
            self._fail(f"take-off refused (MAV_RESULT {ack})")
            return []
        if ack is None and self._retry_due(wall_s):
            return [self.client.takeoff()]
        return []

    def _stream(self, sample: ReferenceSample, wall_s: float) -> list[bytes]:
        if not self._answer:
            return []
        tel = self.client.telemetry
        if tel.t_sim_s != self._telemetry_t_at_send or self._last_setpoint_wall is None or \
                wall_s - self._last_setpoint_wall >= SETPOINT_PERIOD_WALL_S:
            return [self._setpoint(sample, wall_s)]
        return []

    def _phase_starting_offboard(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        out = self._stream(self._first_sample(), wall_s)
        if tel.in_offboard:
            self._event("offboard: following the reference")
            self._settle_trust_radius()
            self.progress.phase = "following"
            return out
        if not tel.armed:
            self._fail("the vehicle disarmed before offboard")
            return out
        assert self._offboard_stream_from is not None
        if tel.t_sim_s - self._offboard_stream_from >= OFFBOARD_PRESTREAM_SIM_S and \
                self._retry_due(wall_s):
            out.append(self.client.set_mode_offboard())
        return out

    def _phase_following(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        prog = self.progress
        if not tel.armed:
            self._fail("the vehicle disarmed in flight")
            return []
        assert tel.pos_world_m is not None
        if not self._clock_started:
            if self._release_sim_s is None or self._t_ref_s < self._release_sim_s:
                prog.label = "holding for the common start"
                out = self._stream(self._first_sample(), wall_s)
                if not tel.in_offboard and self._retry_due(wall_s):
                    out.append(self.client.set_mode_offboard())
                return out
            # The clock starts at the release time itself, not at this sample's: every
            # vehicle's reference shares one t0 whatever its telemetry's phase.
            self._clock_started = True
            self._event(f"reference released at t_sim {self._release_sim_s:.3f} s")
            self.follower.update(self._release_sim_s, tel.pos_world_m, tel.yaw_enu_rad)
        if not tel.in_offboard:
            # Out of offboard (a failsafe's hold, a restarted autopilot): the reference waits
            # where it is, its gates too, and the vehicle resumes it from there instead of
            # flying straight at where it would have got to meanwhile (through the trunks).
            self.follower.hold(self._t_ref_s)
        sample = self.follower.update(self._t_ref_s, tel.pos_world_m, tel.yaw_enu_rad)
        self._record_reference(self._t_ref_s, sample)
        prog.segment = sample.segment_index
        prog.label = sample.label
        prog.targets_inspected = sum(1 for i in self.follower.released if i in self._gated)
        out = self._stream(sample, wall_s)
        if sample.done and self._done_at_s is None:
            self._done_at_s = self._t_ref_s
        if self._done_at_s is not None and tel.t_sim_s >= self._done_at_s:  # preview flown too
            self._event("reference complete")
            if self.plan.land:
                prog.phase = "landing"
                self._last_command_wall = wall_s
                out.append(self.client.land())
            else:
                prog.phase = "completed"
            return out
        if not tel.in_offboard and self._retry_due(wall_s):
            # A failsafe (e.g. setpoint loss at a scheduling hiccup) put the vehicle in hold.
            self._event("vehicle left offboard; re-entering")
            out.append(self.client.set_mode_offboard())
        return out

    def _phase_landing(self, wall_s: float) -> list[bytes]:
        tel = self.client.telemetry
        if not tel.armed:
            aborted = self.progress.failure is None and any(
                e.startswith("abort") for e in self.progress.events)
            self.progress.phase = "aborted" if aborted else "completed"
            self._event("landed and disarmed")
            return []
        if self.client.acks.get(MavCmd.NAV_LAND) is None and self._retry_due(wall_s):
            return [self.client.land()]
        return []
