"""The mission daemon: the ground station's mission queryable, planning worker and flight loop.

- ``<ns>/gs/mission`` queryable (format in :mod:`protocol.mission_api`): ``submit`` validates
  the mission file at once (a bad file is refused with the validator's message, nothing is
  flown), then plans it in a worker process (OMPL holds the GIL; a ``spawn`` worker, since
  Zenoh must not be forked); ``status`` reports progress; ``abort`` holds, then lands.
- Once planned, a :class:`~ground_station.executor.MissionExecutor` flies it through MAVLink
  over ``mavlink/up`` / ``mavlink/down``, exactly as a stock offboard client would; when the
  vehicle's signing key is in the state directory (set by a SETUP_SIGNING), it signs with it.
  A submit with ``"via": "mission"`` has a
  :class:`~ground_station.mission_upload.MissionUploadExecutor` upload it as a MAVLink mission
  instead (a mission with orbits or scans is refused at submit), and ``plan.json`` then holds
  the uploaded items (``mission_items``).
- A fleet mission (``vehicles`` = N > 1) is flown only by a ground station of a fleet of N
  (``fleet``: every vehicle's keys, ``--vehicles N``); anywhere else it is refused at submit,
  never flown by one vehicle. It is planned with :func:`ground_station.fleet.plan_fleet` and
  flown by a :class:`~ground_station.fleet_executor.FleetExecutor` over each vehicle's own
  ``mavlink/up`` / ``mavlink/down`` and ``gs/reference`` (unsigned: per-vehicle signing is not
  wired yet); ``plan_out`` then receives the fleet's summary (``fleet.json``'s form) and
  ``cf<k>/plan.json`` beside it, and the status carries ``vehicles`` (each one's progress).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import multiprocessing
import os
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

import zenoh

from ground_station.executor import (
    FINAL_PHASES,
    GCS_HEARTBEAT_PERIOD_S,
    GCS_HEARTBEAT_PERIOD_SIM_S,
    MissionExecutor,
)
from ground_station.fleet import FleetOptions, FleetPlan, fleet_to_json, plan_fleet
from ground_station.fleet_executor import FleetExecutor
from ground_station.mission import Mission, MissionFileError, load_mission
from ground_station.mission_upload import (
    MissionUploadExecutor,
    items_to_json,
    mission_refusal,
)
from ground_station.plan import MissionPlan, plan_mission, plan_to_json
from ground_station.vehicle_client import VehicleClient
from protocol.codec import encode
from protocol.errors import ProtocolError
from protocol.keys import Keys
from protocol.mission_api import decode_request, encode_reply
from protocol.process import die_with_parent
from protocol.state_dir import StateFileError, VehicleStateDir

logger = logging.getLogger(__name__)

LOOP_PERIOD_S = 0.002
"""Longest wait of the loop for work, s (wall): telemetry wakes it at once (:class:`_Inbox`);
mission requests and the planner are looked at least this often."""
LINK_FRESH_S = 1.5
"""A vehicle heartbeat heard within this wall time, s, lets a new mission start from what the
idle client knows of the vehicle (the vehicle's heartbeat comes at 1 Hz of wall time)."""
FIRST_LOOK_AIRBORNE_M = 0.2
"""A vehicle found armed above this height when the ground station starts is in a flight that
began before it, m."""


class _Inbox:
    """A subscriber's samples, queued by its callback on Zenoh's receive thread.

    Each arrival sets ``wake``, so the loop waits for telemetry instead of polling for it: a
    fixed poll period is wall time between a telemetry sample and the setpoint that answers
    it, and at ``--speed max`` (~12x real time) each second of it is ~12 s of sim time over
    which the vehicle extrapolates its last setpoint. Unbounded: a busy loop never makes Zenoh
    drop or hold back telemetry.
    """

    def __init__(self, wake: threading.Event) -> None:
        self._items: deque[zenoh.Sample] = deque()
        self._wake = wake

    def __call__(self, sample: zenoh.Sample) -> None:
        self._items.append(sample)
        self._wake.set()

    def try_recv(self) -> zenoh.Sample | None:
        """The oldest sample not yet taken, or None."""
        return self._items.popleft() if self._items else None

    def take_all(self) -> list[zenoh.Sample]:
        """The samples queued now, oldest first; those that arrive meanwhile stay queued (a
        drain that took them too would never end while the stream outpaces the loop)."""
        return [self._items.popleft() for _ in range(len(self._items))]


def _plan_worker(mission: Mission, options: dict[str, Any]) -> tuple[str, Any]:
    """Runs in the planning process; errors come back as text (exceptions may not pickle).

    A fleet mission is planned with :func:`~ground_station.fleet.plan_fleet` (``options``'
    ``leg_budget_s`` and ``seed``)."""
    try:
        if mission.is_fleet:
            fleet_options = {k: v for k, v in options.items() if k in ("leg_budget_s", "seed")}
            return "ok", plan_fleet(mission, FleetOptions(**fleet_options))
        return "ok", plan_mission(mission, **options)
    except Exception as exc:
        return "error", f"{type(exc).__name__}: {exc}"


def fleet_summary(fleet: FleetPlan) -> dict[str, Any]:
    """The fleet part of the status: makespan, baseline, separation, each vehicle's share."""
    return {"makespan_s": round(fleet.makespan_s, 3),
            "baseline_makespan_s": None if fleet.baseline_makespan_s is None
            else round(fleet.baseline_makespan_s, 3),
            "min_separation_m": round(fleet.min_separation_m, 4),
            "planning_s": round(fleet.planning_s, 3),
            "vehicles": [{"vehicle": f"cf{v.vehicle}", "targets": list(v.targets),
                          "duration_s": round(v.duration_s, 3), "wait_s": round(v.wait_s, 3)}
                         for v in fleet.vehicles]}


def plan_summary(plan: MissionPlan) -> dict[str, Any]:
    """What ``canopy mission send`` prints: TSP order, leg lengths, planning times."""
    return {
        "mission": plan.mission, "tsp": plan.tsp, "planning_s": round(plan.planning_s, 3),
        "targets_total": plan.targets_total,
        "legs": [{"label": leg.label, "length_m": round(leg.length_m, 3),
                  "planning_s": round(leg.planning_s, 3), "planner": leg.planner}
                 for leg in plan.legs],
    }


class MissionDaemon:
    """Serves mission requests and flies missions. Call :meth:`run` in a thread; then close().

    Args:
        session: An open Zenoh session.
        keys: Key expressions of the vehicle.
        plan_options: Keyword arguments of :func:`~ground_station.plan.plan_mission`.
        feedforward: Stream the reference's velocity and acceleration too.
        signing_key: Called when a mission starts flying: the vehicle's signing key, or None
            (the executor's frames are then unsigned).
        state: The vehicle's state folder: the daemon keeps a record of its mission's phase
            there (``mission.json``), so that a restarted ground station knows that a mission
            it was flying is lost and says so (None: no record).
        fleet: A fleet's vehicles' keys, vehicle 1 (``keys``) first (empty: one vehicle);
            fleet missions of exactly that many vehicles are flown, others refused.
    """

    def __init__(self, session: zenoh.Session, keys: Keys,
                 plan_options: dict[str, Any] | None = None,
                 feedforward: bool = True,
                 *, signing_key: Callable[[], bytes | None] | None = None,
                 state: VehicleStateDir | None = None,
                 fleet: tuple[Keys, ...] = ()) -> None:
        if fleet and fleet[0] != keys:
            raise ValueError(f"a fleet's first vehicle must be the daemon's own "
                             f"({keys.vehicle_id})")
        self.keys = keys
        self.fleet_keys = fleet
        self._state_dir = state
        self._signing_key = signing_key
        self.feedforward = feedforward
        self.plan_options = dict(plan_options or {})
        self._queries = session.declare_queryable(keys.mission)
        self._wake = threading.Event()  # set by every telemetry sample (and by stop)
        # The fleet's links, vehicle 1's first: each vehicle's telemetry into its inbox.
        self._fleet_inbox = [_Inbox(self._wake) for _ in (fleet or (keys,))]
        self._fleet_down_subs = [session.declare_subscriber(k.mavlink_down, inbox)
                                 for k, inbox in zip(fleet or (keys,), self._fleet_inbox,
                                                     strict=True)]
        self._up = session.declare_publisher(keys.mavlink_up)
        self._reference = session.declare_publisher(keys.gs_reference)
        self._fleet_up = [self._up] + [session.declare_publisher(k.mavlink_up)
                                       for k in fleet[1:]]
        self._fleet_reference = [self._reference] + [session.declare_publisher(k.gs_reference)
                                                     for k in fleet[1:]]
        self.fleet_plan: FleetPlan | None = None
        self.fleet_executor: FleetExecutor | None = None
        self._stop = threading.Event()
        self._pool: ProcessPoolExecutor | None = None  # spawned for the first mission
        self._idle_client = VehicleClient()  # idle: the GCS heartbeat, the first look
        self._idle_heartbeat_wall = -math.inf
        self._idle_heartbeat_sim = -math.inf  # the vehicle's sim time at the last idle heartbeat
        self._idle_key: bytes | None = None  # the signing key of the idle heartbeats
        self._first_look_done = False  # was the vehicle already flying when this process began?
        self._planning: Future[tuple[str, Any]] | None = None
        self.mission: Mission | None = None
        self.plan: MissionPlan | None = None
        self.executor: MissionExecutor | MissionUploadExecutor | None = None
        self.via = "offboard"
        self.phase = "idle"
        self.mission_id: str | None = None
        self.failure: str | None = None
        self.rejected_requests = 0
        self.frames_up = 0  # frames this daemon put on mavlink/up (missions, idle heartbeats)
        self._plan_out: Path | None = None
        self._lost_mission: str | None = None  # the name of a mission a restart lost
        self._recorded_phase: str | None = None
        self._recover_record()

    # ------------------------------------------------------------------ status
    def status(self) -> dict[str, Any]:
        """The status map of :mod:`protocol.mission_api`."""
        if self.fleet_executor is not None:
            status = self.fleet_executor.to_map()
        elif self.executor is not None:
            status = self.executor.progress.to_map()
        else:
            status = {"phase": self.phase, "label": "", "targets_inspected": 0,
                      "targets_total": 0, "t_sim_s": 0.0, "paused": False,
                      "failure": self.failure, "events": []}
        status["mission"] = self.mission.name if self.mission is not None else \
            self._lost_mission
        status["mission_id"] = self.mission_id
        status["via"] = self.via
        if self.plan is not None:
            status["plan"] = plan_summary(self.plan)
        if self.fleet_plan is not None:
            status["fleet"] = fleet_summary(self.fleet_plan)
        return status

    def _flying(self) -> MissionExecutor | MissionUploadExecutor | FleetExecutor | None:
        """The executor of the current mission (a fleet's, or one vehicle's; None)."""
        return self.fleet_executor if self.fleet_executor is not None else self.executor

    def _busy(self) -> bool:
        if self._planning is not None:
            return True
        flying = self._flying()
        return flying is not None and flying.progress.phase not in FINAL_PHASES

    # ------------------------------------------------------------------ requests
    def _handle(self, query: zenoh.Query) -> None:
        with query:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                request = decode_request(payload)
            except ProtocolError as exc:
                self.rejected_requests += 1
                logger.warning("rejected mission request: %s", exc)
                query.reply(self.keys.mission, encode_reply(False, self.status(), str(exc)))
                return
            op = request["op"]
            ok, error = True, None
            if op == "submit":
                plan_out = request.get("plan_out")
                speed = request.get("cruise_speed_m_s")
                ok, error = self._submit(request["path"],
                                         plan_out if isinstance(plan_out, str) else None,
                                         cruise_speed_m_s=None if speed is None else float(speed),
                                         via=str(request.get("via", "offboard")))
            elif op == "abort":
                flying = self._flying()
                if flying is not None and flying.progress.phase not in FINAL_PHASES:
                    flying.abort()
                elif self._planning is not None:
                    self._planning.cancel()
                    self._planning = None
                    self.phase, self.failure = "aborted", "aborted while planning"
                else:
                    ok, error = False, "no mission is running"
            query.reply(self.keys.mission, encode_reply(ok, self.status(), error))

    # ------------------------------------------------------------------ mission record
    def _recover_record(self) -> None:
        """At start-up: a recorded mission that had not ended was lost with the process that
        flew it; report it as aborted (same id, so a waiting client hears of it) and record
        that, so a second restart does not report it again."""
        if self._state_dir is None:
            return
        try:
            record = self._state_dir.load_mission_record()
        except (OSError, StateFileError) as exc:
            logger.error("the mission record could not be read: %s", exc)
            return
        if record is None or record["phase"] in (*FINAL_PHASES, "idle"):
            return
        self._lost_mission, self.mission_id = record["mission"], record["mission_id"]
        self.via = str(record.get("via", "offboard"))
        self.phase = "aborted"
        self.failure = (f"the ground station restarted during mission {record['mission']!r} "
                        f"(phase {record['phase']}): the mission was lost; the vehicle's "
                        "failsafes hold, then land it")
        logger.warning("%s", self.failure)
        self._record("aborted")

    def _record(self, phase: str) -> None:
        """Keep the current mission's phase in the state folder (when it changed)."""
        name = self.mission.name if self.mission is not None else self._lost_mission
        if self._state_dir is None or name is None or self.mission_id is None or \
                phase == self._recorded_phase:
            return
        self._recorded_phase = phase
        try:
            self._state_dir.save_mission_record(mission=name, mission_id=self.mission_id,
                                                phase=phase, via=self.via)
        except OSError as exc:
            logger.error("the mission record could not be written: %s", exc)

    def _submit(self, path: str, plan_out: str | None = None, *,
                cruise_speed_m_s: float | None = None,
                via: str = "offboard") -> tuple[bool, str | None]:
        if self._busy():
            return False, "a mission is already running; abort it first"
        try:
            mission = load_mission(Path(path), cruise_speed_m_s=cruise_speed_m_s)
        except MissionFileError as exc:
            return False, str(exc)
        refusal = mission_refusal(mission) if via == "mission" else None
        if refusal is None:
            refusal = self._fleet_refusal(mission, via)
        if refusal is not None:
            return False, f"{path}: {refusal}"
        self.mission, self.plan, self.executor, self.failure = mission, None, None, None
        self.fleet_plan, self.fleet_executor = None, None
        self.mission_id = uuid.uuid4().hex[:12]
        self.via = via
        self._plan_out = Path(plan_out) if plan_out else None
        self.phase = "planning"
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=1,
                                             mp_context=multiprocessing.get_context("spawn"),
                                             initializer=die_with_parent,
                                             initargs=(os.getpid(),))
        self._planning = self._pool.submit(_plan_worker, mission, self.plan_options)
        logger.info("mission %r (id %s) accepted; planning %d task(s)", mission.name,
                    self.mission_id, len(mission.tasks))
        self._lost_mission = None
        self._record("planning")
        return True, None

    def _fleet_refusal(self, mission: Mission, via: str) -> str | None:
        """Why a fleet mission cannot be flown here (None: it can, or it is not a fleet's)."""
        if not mission.is_fleet:
            return None
        n, here = mission.vehicles, max(1, len(self.fleet_keys))
        if here != n:
            return (f"a fleet mission of {n} vehicles, and this ground station flies "
                    f"{'one vehicle' if here == 1 else f'a fleet of {here}'}: fly it with "
                    f"`canopy fly`, or start the stack with `canopy up --vehicles {n}` and "
                    "its start poses")
        if via != "offboard":
            return "a fleet mission is flown offboard only (not via an uploaded mission)"
        return None

    def _collect_plan(self) -> None:
        assert self._planning is not None
        if not self._planning.done():
            return
        future, self._planning = self._planning, None
        kind, value = future.result()
        if kind == "error":
            self.phase, self.failure = "failed", f"planning failed: {value}"
            logger.error("mission %s: %s", self.mission.name if self.mission else "?",
                         self.failure)
            return
        if isinstance(value, FleetPlan):
            self._start_fleet(value)
            return
        self.plan = value
        client = VehicleClient()
        self._carry_link(client, time.monotonic())
        key = self._signing_key() if self._signing_key is not None else None
        if key is not None:
            client.use_signing(key, time.time())
            logger.info("the mission's MAVLink frames are signed (the vehicle's key)")
        executor: MissionExecutor | MissionUploadExecutor = \
            MissionUploadExecutor(value, client) if self.via == "mission" else \
            MissionExecutor(value, client, feedforward=self.feedforward)
        if self._plan_out is not None:
            document = plan_to_json(value)
            if isinstance(executor, MissionUploadExecutor):
                document.update(via="mission", mission_items=items_to_json(executor.items))
            try:
                self._plan_out.parent.mkdir(parents=True, exist_ok=True)
                self._plan_out.write_text(json.dumps(document, indent=1))
            except OSError as exc:
                logger.error("cannot write the plan to %s: %s", self._plan_out, exc)
        self.executor = executor
        logger.info("mission %r planned in %.2f s: %d legs", value.mission, value.planning_s,
                    len(value.legs))

    def _carry_link(self, client: VehicleClient, wall_s: float) -> None:
        """Start a mission's client from what the idle client heard of the vehicle (its
        heartbeat, mode, position, parameters) when its last heartbeat is fresh
        (:data:`LINK_FRESH_S`): the mission then need not wait up to a second for the next
        1 Hz heartbeat before it arms."""
        tel = self._idle_client.telemetry
        if tel.last_heartbeat_wall_s is None or wall_s - tel.last_heartbeat_wall_s > LINK_FRESH_S:
            return
        client.telemetry = dataclasses.replace(tel, status_texts=list(tel.status_texts),
                                               params=dict(tel.params))

    def _start_fleet(self, fleet: FleetPlan) -> None:
        """Fly a planned fleet: write its plans, then one executor per vehicle."""
        self.fleet_plan = fleet
        if self._plan_out is not None:
            try:
                self._plan_out.parent.mkdir(parents=True, exist_ok=True)
                self._plan_out.write_text(json.dumps(fleet_to_json(fleet), indent=1))
                for v in fleet.vehicles:
                    folder = self._plan_out.parent / f"cf{v.vehicle}"
                    folder.mkdir(parents=True, exist_ok=True)
                    (folder / "plan.json").write_text(json.dumps(plan_to_json(v.plan),
                                                                 indent=1))
            except OSError as exc:
                logger.error("cannot write the fleet's plans next to %s: %s", self._plan_out,
                             exc)
        self.fleet_executor = FleetExecutor(fleet, feedforward=self.feedforward)
        logger.info("fleet mission %r planned in %.2f s: %d vehicles, makespan %.1f s, "
                    "min separation %.3f m", fleet.mission, fleet.planning_s,
                    len(fleet.vehicles), fleet.makespan_s, fleet.min_separation_m)

    def _fly_fleet(self, fleet: FleetExecutor, now: float) -> bool:
        """One pass of the fleet's flight loop; True if a frame came in."""
        busy = False
        for i, down in enumerate(self._fleet_inbox):
            samples = down.take_all()
            for k, sample in enumerate(samples):  # each judged, the newest answered (see run)
                busy = True
                fleet.on_frame(i, sample.payload.to_bytes(), now)
                for frame in fleet.tick_vehicle(i, now, setpoint=k == len(samples) - 1):
                    self._send_up(frame, i)
        for i, frame in fleet.tick(now):
            self._send_up(frame, i)
        for i, reference in fleet.take_references():
            self._fleet_reference[i].put(encode(reference))
        return busy

    # ------------------------------------------------------------------ loop
    def stop(self) -> None:
        """Make :meth:`run` return."""
        self._stop.set()
        self._wake.set()

    def run(self) -> None:
        """Serve requests and fly until :meth:`stop`."""
        while not self._stop.is_set():
            self._wake.clear()  # before draining: a sample after the drain wakes the wait
            now = time.monotonic()
            busy = False
            while (query := self._queries.try_recv()) is not None:
                self._handle(query)
            if self.fleet_executor is not None:
                busy = self._fly_fleet(self.fleet_executor, now)
                self._record(self.fleet_executor.progress.phase)
                if not busy:
                    self._wake.wait(LOOP_PERIOD_S)
                continue
            executor = self.executor
            samples = self._fleet_inbox[0].take_all()
            for k, sample in enumerate(samples):
                busy = True
                if executor is None and not self._first_look_done:
                    self._first_look(sample.payload.to_bytes(), now)
                elif executor is None:  # the vehicle's sim time paces the idle heartbeat
                    self._idle_client.feed(sample.payload.to_bytes(), now)
                if executor is not None:
                    # Every frame queued at the drain's start is judged in order (phases,
                    # gates and the reference's clock move on sample by sample, as fast or
                    # slow as the machine is); only the newest is answered with a setpoint.
                    # Answering each sample of a backlog in turn sent setpoints for times the
                    # vehicle had already flown past, and a ground station slower than the
                    # stream fell behind without bound. Frames arriving during the drain
                    # wait for the next pass (draining those too starved the vehicle).
                    executor.on_frame(sample.payload.to_bytes(), now)
                    for frame in executor.tick(now, setpoint=k == len(samples) - 1):
                        self._send_up(frame)
            for down in self._fleet_inbox[1:]:  # the others' telemetry, unused without a fleet
                down.take_all()
            if self._planning is not None:
                self._collect_plan()
            if executor is not None:
                for frame in executor.tick(now):
                    self._send_up(frame)
                for reference in executor.take_references():
                    self._reference.put(encode(reference))
            self._record(executor.progress.phase if executor is not None else self.phase)
            t_sim = self._idle_client.telemetry.t_sim_s
            if (executor is None or executor.progress.phase in FINAL_PHASES) and (
                    now - self._idle_heartbeat_wall >= GCS_HEARTBEAT_PERIOD_S
                    or t_sim - self._idle_heartbeat_sim >= GCS_HEARTBEAT_PERIOD_SIM_S
                    or t_sim < self._idle_heartbeat_sim):
                # A GCS says it is there even without a mission (a restarted ground station
                # too): the vehicle's GCS-loss failsafe judges the link, not the mission. The
                # failsafe counts sim time, so at --speed max (many sim seconds per wall second)
                # the heartbeat is paced by the vehicle's sim time too, as the executor's is.
                self._idle_heartbeat_wall = now
                self._idle_heartbeat_sim = t_sim
                key = self._signing_key() if self._signing_key is not None else None
                if key != self._idle_key:  # a vehicle that signs hears only signed heartbeats
                    self._idle_key = key
                    self._idle_client.use_signing(key, time.time())
                self._send_up(self._idle_client.heartbeat())
            if not busy:
                self._wake.wait(LOOP_PERIOD_S)

    def _first_look(self, frame: bytes, wall_s: float) -> None:
        """The vehicle's first telemetry after this process started: if it is already armed
        in the air, a ground station (this one, before a restart) was flying a mission that is
        now lost — say so in the status (``aborted``, with the reason) and land the vehicle.
        A vehicle that arms later, while this process is idle, is someone else's (MAVSDK,
        QGroundControl) and is left alone."""
        client = self._idle_client
        client.feed(frame, wall_s)
        tel = client.telemetry
        if tel.last_heartbeat_wall_s is None or tel.pos_world_m is None:
            return  # not yet a heartbeat with arming state and a position
        self._first_look_done = True
        if tel.armed and tel.pos_world_m[2] > FIRST_LOOK_AIRBORNE_M:
            self.phase = "aborted"
            self.failure = ("the ground station restarted during a flight: its mission was "
                            "lost; the vehicle was told to land")
            logger.warning("vehicle armed in the air at start-up (z %.2f m): %s",
                           tel.pos_world_m[2], self.failure)
            self._send_up(client.land())

    def _send_up(self, frame: bytes, vehicle_index: int = 0) -> None:
        """One frame to the vehicle (a fleet's: ``vehicle_index`` + 1) on ``mavlink/up``
        (counted: :attr:`frames_up`)."""
        self.frames_up += 1
        self._fleet_up[vehicle_index].put(frame)

    def close(self) -> None:
        """Undeclare everything and stop the planning worker."""
        self._stop.set()
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        entities: list[zenoh.Queryable[Any] | zenoh.Subscriber[Any] | zenoh.Publisher] = [
            self._queries, *self._fleet_down_subs, *self._fleet_up, *self._fleet_reference]
        for entity in entities:
            try:
                entity.undeclare()
            except zenoh.ZError:
                logger.debug("undeclare failed", exc_info=True)
