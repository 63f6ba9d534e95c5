"""The sim_bridge process shell: Zenoh I/O, lockstep, pacing and the stall watchdog.

Lockstep (as PX4 SITL does with its simulator): after publishing the state of tick ``k`` the
node steps physics only when the :class:`MotorCommand` answering ``k`` has arrived. Until the
first command arrives the vehicle *free-wheels* (zero rpm, paced at real time, or paused at
tick 0 when ``free_wheel`` is off); the first valid command for the current or an earlier
tick starts the lockstep at the current tick.

- Pacing: tick ``k`` is released no earlier than ``k / (100 Hz × speed)`` of wall time after
  the lockstep started; ``speed=None`` means as fast as the loop goes (``--speed max``).
- Stalls: when no command for the current tick arrives within ``stall_timeout_s`` of wall
  time, a watchdog thread logs a warning, counts the stall in ``VehicleState.stall_count`` and
  re-publishes the current state every ``republish_period_s`` (so a restarted controller picks
  the loop up again). The sim resumes as soon as the command arrives.
- The lockstep link (``link``, :meth:`protocol.session.ZenohConfig.for_lockstep_link`): when
  the node has one, each state goes out on it first, then on the bus, and the motor commands
  are read from the link only (the autopilot puts its copy on the bus for the recorder and
  other watchers; a stranger's put there does not reach the loop). Without one, the lockstep
  runs over the bus.
- Bad input: undecodable commands, and stale, duplicate or future step ids, are dropped,
  counted in ``VehicleState.rejected_commands`` and logged (rate-limited); the loop goes on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
from dataclasses import dataclass

import zenoh

from protocol.airframe import CONTROL_RATE_HZ
from protocol.codec import decode_motor_command, encode
from protocol.errors import ProtocolError
from protocol.keys import Keys
from protocol.messages import MotorCommand, VehicleState
from sim_bridge.physics import LinkStats, VehicleSim

logger = logging.getLogger(__name__)

WAKE = b"\x00canopy-wake"
"""In-band payload the node sends itself (session-local: no other process sees it) on the
motors key to leave a blocking receive."""


@dataclass(frozen=True, slots=True)
class SimNodeConfig:
    """Options of the lockstep loop.

    Attributes:
        speed: Speed factor against the wall clock (1.0 = real time); None = as fast as possible.
        stall_timeout_s: Wall-clock wait for a motor command before a stall is reported, s.
        republish_period_s: Period of state re-publication during a stall or a paused start, s.
        free_wheel: Step with zero rpm at real time until the first command (else wait at tick 0).
        max_steps: Stop after this many ticks (None = run until stopped).
    """

    speed: float | None = 1.0
    stall_timeout_s: float = 1.0
    republish_period_s: float = 0.1
    free_wheel: bool = True
    max_steps: int | None = None

    def __post_init__(self) -> None:
        """Validate the numbers."""
        if self.speed is not None and not self.speed > 0:
            raise ValueError(f"speed must be > 0 or None (max), got {self.speed}")
        if not self.stall_timeout_s > 0:
            raise ValueError(f"stall_timeout_s must be > 0, got {self.stall_timeout_s}")
        if not self.republish_period_s > 0:
            raise ValueError(f"republish_period_s must be > 0, got {self.republish_period_s}")


class _RateLimitedLog:
    """Logs the first occurrences of a kind of event, then a summary at most every period."""

    def __init__(self, period_s: float = 5.0, burst: int = 5) -> None:
        self._period_s = period_s
        self._burst = burst
        self._count = 0
        self._last_s = 0.0

    def __call__(self, level: int, msg: str, *args: object) -> None:
        self._count += 1
        now = time.monotonic()
        if self._count <= self._burst or now - self._last_s >= self._period_s:
            self._last_s = now
            logger.log(level, msg + " (%d so far)", *args, self._count)


def accept_command(payload: bytes, step: int, *, lockstep: bool, lockstep_start_step: int,
                   stats: LinkStats, log_rejected: _RateLimitedLog,
                   vehicle: str | None = None) -> MotorCommand | None:
    """Decode a motor command; return it if it answers ``step`` (or, before the lockstep
    began, any earlier step), else None with the rejection counted in ``stats`` and logged.

    ``vehicle``: the vehicle id to name in the log (a fleet's simulator; None: the lone one).
    """
    whose = "" if vehicle is None else f" from {vehicle}"
    try:
        command = decode_motor_command(payload)
    except ProtocolError as exc:
        stats.rejected_commands += 1
        log_rejected(logging.WARNING, "rejected motor command%s: %s", whose, exc)
        return None
    if command.step_id == step or (not lockstep and command.step_id < step):
        return command
    if command.step_id <= lockstep_start_step:
        # Answers to free-wheel states still in flight when the lockstep began: expected.
        logger.debug("ignored pre-lockstep command%s for step %d", whose, command.step_id)
        return None
    stats.rejected_commands += 1
    kind = "stale or duplicate" if command.step_id < step else "future"
    log_rejected(logging.WARNING, "dropped %s motor command%s for step %d at step %d",
                 kind, whose, command.step_id, step)
    return None


def truth_with_link_counters(truth: VehicleState | None,
                             state: VehicleState) -> VehicleState | None:
    """``truth`` stamped with the link counters of ``state`` (the odometry published with it)."""
    if truth is not None and (truth.stall_count != state.stall_count
                              or truth.rejected_commands != state.rejected_commands):
        return dataclasses.replace(truth, stall_count=state.stall_count,
                                   rejected_commands=state.rejected_commands)
    return truth


class LockstepShell:
    """What the one-vehicle (:class:`SimNode`) and the fleet (``FleetNode``) lockstep shells
    share: stopping, the run with its watchdog thread, the world reply, the end of a wait.

    The subclass declares the attributes below and defines ``_loop`` and ``_watchdog``.
    """

    WATCHDOG_NAME = "sim-watchdog"
    config: SimNodeConfig
    _stop: threading.Event
    _wake_pub: zenoh.Publisher
    _world_map: bytes | None
    _waiting_since: float | None
    _lockstep: bool

    def stop(self) -> None:
        """Ask the loop to finish (thread-safe; wakes a blocking receive)."""
        self._stop.set()
        self._wake_pub.put(WAKE)

    def run(self) -> None:
        """Run until :meth:`stop` or ``max_steps``; the caller closes the session afterwards."""
        watchdog = threading.Thread(target=self._watchdog, name=self.WATCHDOG_NAME, daemon=True)
        watchdog.start()
        try:
            self._loop()
        finally:
            self._stop.set()
            watchdog.join(timeout=2.0)

    def _loop(self) -> None:
        raise NotImplementedError

    def _watchdog(self) -> None:
        raise NotImplementedError

    def _reply_world(self, query: zenoh.Query, key: str) -> None:
        with query:
            if self._world_map is None:
                query.reply_err(b"no forest loaded")
            else:
                query.reply(key, self._world_map)

    def _end_wait(self, step: int) -> None:
        """The wait for ``step``'s command(s) is over: log a resumed lockstep after a stall."""
        assert self._waiting_since is not None
        waited = time.monotonic() - self._waiting_since
        self._waiting_since = None
        if waited >= self.config.stall_timeout_s and self._lockstep:
            logger.info("lockstep resumed at step %d after %.2f s", step, waited)


class SimNode(LockstepShell):
    """Runs one :class:`VehicleSim` in lockstep over Zenoh.

    Args:
        sim: The vehicle (already reset to its start pose).
        session: An open Zenoh session (the caller closes it).
        keys: Key expressions of this vehicle.
        config: Lockstep options.
        world_map: msgpack-ready forest map served on the world queryable (None: no trunks).
        link: The lockstep link's session, listening for the autopilot (the caller closes
            it; None: the lockstep runs over the bus).
    """

    def __init__(self, sim: VehicleSim, session: zenoh.Session, keys: Keys,
                 config: SimNodeConfig | None = None, world_map: bytes | None = None, *,
                 link: zenoh.Session | None = None) -> None:
        self.sim = sim
        self.keys = keys
        self.config = config if config is not None else SimNodeConfig()
        self._session = session
        self._state_pub = session.declare_publisher(
            keys.vehicle_state, congestion_control=zenoh.CongestionControl.BLOCK)
        self._truth_pub = session.declare_publisher(
            keys.vehicle_truth, congestion_control=zenoh.CongestionControl.BLOCK)
        lockstep = link if link is not None else session
        self._link_state_pub = None if link is None else link.declare_publisher(
            keys.vehicle_state, congestion_control=zenoh.CongestionControl.BLOCK)
        self._motor_sub = lockstep.declare_subscriber(keys.vehicle_motors)
        # The wake-up only unblocks this process's own receive: it never leaves the session
        # (on the secure bus only the autopilot may put on vehicle/motors).
        self._wake_pub = lockstep.declare_publisher(
            keys.vehicle_motors, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self._world_map = world_map
        self._world_queryable = session.declare_queryable(keys.world, self._on_world_query)
        self._token = session.liveliness().declare_token(keys.alive("sim_bridge"))
        self._publish_lock = threading.Lock()
        self._stop = threading.Event()
        self.stats = sim.link_stats
        self._log_rejected = _RateLimitedLog()
        self._waiting_since: float | None = None
        self._current: VehicleState = sim.state()
        self._lockstep = False
        self._lockstep_start_step = 0

    # --------------------------------------------------------------- queryable
    def _on_world_query(self, query: zenoh.Query) -> None:
        self._reply_world(query, self.keys.world)

    # --------------------------------------------------------------- publishing
    def _publish(self, state: VehicleState) -> None:
        """Publish the odometry (on the lockstep link first, if any), then the truth it was
        made from (the same tick).

        Every published state comes from ``sim.state()``, which keeps its truth in
        ``sim.last_truth``; only the link counters are re-stamped here (the watchdog thread
        re-publishes without touching PyBullet).
        """
        truth = truth_with_link_counters(self.sim.last_truth, state)
        with self._publish_lock:
            self._current = state
            payload = encode(state)
            if self._link_state_pub is not None:
                self._link_state_pub.put(payload)
            self._state_pub.put(payload)
            if truth is not None and truth.step_id == state.step_id:
                self._truth_pub.put(encode(truth))

    def close(self) -> None:
        """Undeclare everything this node declared (the session stays open)."""
        for entity in (self._token, self._world_queryable, self._motor_sub, self._state_pub,
                       self._truth_pub, self._wake_pub, self._link_state_pub):
            if entity is None:
                continue
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()

    # --------------------------------------------------------------- watchdog
    def _watchdog(self) -> None:
        period = min(self.config.republish_period_s, self.config.stall_timeout_s / 4)
        stalled_at_step: int | None = None
        last_republish = 0.0
        while not self._stop.wait(period):
            since = self._waiting_since
            if since is None:
                if stalled_at_step is not None:
                    stalled_at_step = None
                continue
            now = time.monotonic()
            waited = now - since
            step = self._current.step_id
            if self._lockstep and waited >= self.config.stall_timeout_s and stalled_at_step != step:
                stalled_at_step = step
                self.stats.stall_count += 1
                logger.warning("lockstep stall #%d: no motor command for step %d after %.2f s; "
                               "holding the sim and re-publishing the state",
                               self.stats.stall_count, step, waited)
            if (stalled_at_step == step or not self._lockstep) and (
                    now - last_republish >= self.config.republish_period_s):
                last_republish = now
                if self._waiting_since is not None:  # still waiting: not raced by the main loop
                    # Re-stamp the last published state with the current counters; the sim
                    # itself is only touched by the main loop.
                    self._publish(dataclasses.replace(
                        self._current, stall_count=self.stats.stall_count,
                        rejected_commands=self.stats.rejected_commands))

    # --------------------------------------------------------------- commands
    def _accept(self, payload: bytes, step: int) -> MotorCommand | None:
        """Decode a command; return it if it answers ``step`` (or any step before lockstep)."""
        return accept_command(payload, step, lockstep=self._lockstep,
                              lockstep_start_step=self._lockstep_start_step, stats=self.stats,
                              log_rejected=self._log_rejected)

    def _poll_command(self, step: int) -> MotorCommand | None:
        """Non-blocking: the newest acceptable command waiting, if any."""
        accepted = None
        while (sample := self._motor_sub.try_recv()) is not None:
            payload = sample.payload.to_bytes()
            if payload != WAKE:
                accepted = self._accept(payload, step) or accepted
        return accepted

    def _wait_command(self, step: int) -> MotorCommand | None:
        """Block until the command for ``step`` arrives, or the node is stopped (None)."""
        self._waiting_since = time.monotonic()
        try:
            while not self._stop.is_set():
                payload = self._motor_sub.recv().payload.to_bytes()
                if payload == WAKE:
                    continue
                command = self._accept(payload, step)
                if command is not None:
                    return command
            return None
        finally:
            self._end_wait(step)

    # --------------------------------------------------------------- main loop
    def _loop(self) -> None:
        sim, cfg = self.sim, self.config
        tick_s = 1.0 / CONTROL_RATE_HZ
        self._publish(sim.state())
        # Start: free-wheel at real time (or wait at tick 0) until the first command.
        command: MotorCommand | None = None
        next_wall = time.monotonic()
        logger.info("sim_bridge waiting for the first motor command (%s)",
                    "free-wheeling" if cfg.free_wheel else "paused at step 0")
        while command is None and not self._stop.is_set():
            if cfg.free_wheel:
                command = self._poll_command(sim.step_id)
                if command is not None:
                    break
                next_wall += tick_s
                delay = next_wall - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                self._publish(sim.step((0.0, 0.0, 0.0, 0.0)))
            else:
                command = self._wait_command(sim.step_id)
        if command is None:
            return
        self._lockstep = True
        self._lockstep_start_step = sim.step_id
        logger.info("lockstep started at step %d (speed %s)", sim.step_id,
                    "max" if cfg.speed is None else f"{cfg.speed:g}x")
        start_wall = time.monotonic()
        start_step = sim.step_id
        period = None if cfg.speed is None else tick_s / cfg.speed
        while True:
            state = sim.step(command.motor_rpm)
            if period is not None:
                due = start_wall + (state.step_id - start_step) * period
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.5:  # far behind (e.g. after a stall): re-anchor, don't burst
                    start_wall, start_step = time.monotonic(), state.step_id
            self._publish(state)
            if cfg.max_steps is not None and state.step_id >= cfg.max_steps:
                return
            next_command = self._wait_command(state.step_id)
            if next_command is None:
                return
            command = next_command
