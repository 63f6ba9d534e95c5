"""The fleet executor: flies a :class:`~ground_station.fleet.FleetPlan`, one executor per vehicle.

A pure state machine like :class:`~ground_station.executor.MissionExecutor`, which it drives
once per vehicle (vehicle k's plan, a :class:`~ground_station.vehicle_client.VehicleClient`
targeting MAVLink system id k), with one addition: the **common start**. The fleet planner's
reservations assume that every vehicle's reference starts at the same instant (t = 0 of
:mod:`ground_station.fleet`), so each executor holds its reference's first pose, in offboard,
until every vehicle is there (:attr:`~ground_station.executor.MissionExecutor.holding_start`);
then all references are released at one sim time (the latest vehicle's sim time plus
:data:`RELEASE_DELAY_SIM_S`), which each executor's reference clock starts from exactly. The
vehicles step in lockstep in one world, so their sim times are one clock.

A vehicle that fails or is aborted before the end aborts the others (hold, then land): the
plans are deconflicted together and do not hold with one vehicle missing. The fleet's
progress (:attr:`FleetExecutor.progress`) sums the targets and names the vehicle of a
failure; :meth:`FleetExecutor.to_map` adds every vehicle's own progress map.

Vehicles are numbered 1 … N (:mod:`protocol.fleet`); indices here are 0-based (vehicle k is
index k − 1). Times: wall time as an argument, sim time from each vehicle's telemetry, s.
"""

from __future__ import annotations

import logging
from typing import Any

from ground_station.executor import (
    FINAL_PHASES,
    SETPOINT_PREVIEW_S,
    MissionExecutor,
    Progress,
)
from ground_station.fleet import FleetPlan
from ground_station.vehicle_client import VehicleClient
from protocol.fleet import fleet_vehicle_id, system_id
from protocol.messages import PlannedReference

logger = logging.getLogger(__name__)

RELEASE_DELAY_SIM_S = SETPOINT_PREVIEW_S
"""The common start lies this far after the latest vehicle's sim time when all are ready, s
(so that no vehicle's telemetry has passed it yet): the stamped preview, so that each
vehicle's first setpoint after the release is stamped at the release, not after it."""


class FleetExecutor:
    """Flies every vehicle's plan of a fleet plan. Not thread-safe: call from one loop.

    Args:
        fleet: The fleet plan (vehicle k's plan at ``fleet.vehicles[k - 1]``).
        feedforward: Stream the references' velocity and acceleration too.
        telemetry_timeout_s: Wall time without a frame after which a link counts as lost, s.
    """

    def __init__(self, fleet: FleetPlan, *, feedforward: bool = True,
                 telemetry_timeout_s: float = 1.0) -> None:
        self.fleet = fleet
        self.plan = fleet.vehicles[0].plan  # what a single-vehicle caller names the mission by
        self.executors = [
            MissionExecutor(v.plan, VehicleClient(target_system=system_id(v.vehicle)),
                            telemetry_timeout_s=telemetry_timeout_s, feedforward=feedforward,
                            hold_start=True)
            for v in fleet.vehicles]
        self.vehicle_ids = tuple(fleet_vehicle_id(v.vehicle) for v in fleet.vehicles)
        self.release_sim_s: float | None = None
        self._stopping = False

    # ------------------------------------------------------------------ inputs
    def on_frame(self, index: int, frame: bytes, wall_s: float) -> None:
        """One MAVLink frame from vehicle ``index + 1``."""
        self.executors[index].on_frame(frame, wall_s)

    def abort(self, reason: str = "operator abort") -> None:
        """Hold, then land every vehicle; the mission ends ``aborted``."""
        self._stopping = True
        for executor in self.executors:
            executor.abort(reason)

    # ------------------------------------------------------------------ the machine
    def tick(self, wall_s: float) -> list[tuple[int, bytes]]:
        """Advance every vehicle; the frames to send, each with its vehicle's index."""
        out: list[tuple[int, bytes]] = []
        for i, executor in enumerate(self.executors):
            out += [(i, frame) for frame in executor.tick(wall_s)]
        self._coordinate()
        return out

    def tick_vehicle(self, index: int, wall_s: float, *, setpoint: bool = True) -> list[bytes]:
        """Advance vehicle ``index + 1`` only (on its new frame); the frames to send it
        (``setpoint``: :meth:`MissionExecutor.tick`'s)."""
        frames = self.executors[index].tick(wall_s, setpoint=setpoint)
        self._coordinate()
        return frames

    def _coordinate(self) -> None:
        """The common start, and one vehicle's failure or abort stopping the others."""
        if not self._stopping:
            ended = [(vid, e) for vid, e in zip(self.vehicle_ids, self.executors, strict=True)
                     if e.progress.phase in ("failed", "aborted", "aborting")]
            if ended:
                vid, e = ended[0]
                self._stopping = True
                why = e.progress.failure or e.progress.phase
                logger.warning("fleet: %s ended (%s): stopping the others", vid, why)
                for other in self.executors:
                    if other is not e:
                        other.abort(f"{vid} ended: {why}")
                return
        if self.release_sim_s is None and not self._stopping and \
                all(e.holding_start for e in self.executors):
            t = max(e.client.telemetry.t_sim_s for e in self.executors) + RELEASE_DELAY_SIM_S
            self.release_sim_s = t
            logger.info("fleet: every vehicle holds its start; references released at t_sim "
                        "%.3f s", t)
            for executor in self.executors:
                executor.release_at(t)

    def take_references(self) -> list[tuple[int, PlannedReference]]:
        """Every vehicle's planned-reference samples since the last call, with its index."""
        return [(i, r) for i, e in enumerate(self.executors) for r in e.take_references()]

    # ------------------------------------------------------------------ progress
    @property
    def progress(self) -> Progress:
        """The fleet's progress: ``completed`` when every vehicle completed, ``failed`` /
        ``aborted`` once every vehicle has ended and one failed / was aborted (the failure
        names the vehicle), otherwise the phase of the least advanced vehicle."""
        progs = [e.progress for e in self.executors]
        phases = [p.phase for p in progs]
        if all(p in FINAL_PHASES for p in phases):
            phase = "completed" if all(p == "completed" for p in phases) else \
                "failed" if "failed" in phases else "aborted"
        else:
            order = ("waiting", "arming", "taking_off", "starting_offboard", "following",
                     "aborting", "landing")
            phase = min((p for p in phases if p not in FINAL_PHASES), key=order.index)
        failure = next((f"{vid}: {p.failure}" for vid, p in zip(self.vehicle_ids, progs,
                                                                 strict=True) if p.failure),
                       None)
        events = [f"{vid}: {text}" for vid, p in zip(self.vehicle_ids, progs, strict=True)
                  for text in p.events[-5:]]
        label = "; ".join(f"{vid} {p.label}" for vid, p in zip(self.vehicle_ids, progs,
                                                               strict=True) if p.label)
        return Progress(phase=phase, label=label,
                        segment=sum(p.segment for p in progs),
                        segments_total=sum(p.segments_total for p in progs),
                        targets_inspected=sum(p.targets_inspected for p in progs),
                        targets_total=sum(p.targets_total for p in progs),
                        t_sim_s=max(p.t_sim_s for p in progs),
                        paused=any(p.paused for p in progs), failure=failure, events=events)

    def to_map(self) -> dict[str, Any]:
        """The fleet's progress map, with ``vehicles`` (each vehicle's, plus ``vehicle``) and
        ``release_sim_s`` (the common start's sim time, s; None before)."""
        status = self.progress.to_map()
        status["vehicles"] = [{"vehicle": vid, **e.progress.to_map()}
                              for vid, e in zip(self.vehicle_ids, self.executors, strict=True)]
        status["release_sim_s"] = self.release_sim_s
        return status
