"""The lockstep shell of a fleet: N vehicles of one world over Zenoh (``--vehicles N``, N ≥ 2).

The lone vehicle keeps :class:`sim_bridge.node.SimNode`; this is its fleet twin, with the same
options (:class:`~sim_bridge.node.SimNodeConfig`) and the same per-vehicle keys, tokens and
queryable as N single-vehicle simulators would have.

- Lockstep across all N: after publishing every vehicle's state of tick ``k`` the node steps
  the world only when the :class:`MotorCommand` answering ``k`` has arrived from *every*
  vehicle (each on its own ``<ns>/<vid>/vehicle/motors``; one wildcard subscription
  ``<ns>/*/vehicle/motors`` receives them all, the key tells whose).
- Start: the world free-wheels (every rotor stopped, paced at real time; or waits at tick 0
  with ``free_wheel`` off) until every vehicle has sent a first valid command; the lockstep
  starts at that tick.
- Stalls: when a tick waits ``stall_timeout_s`` of wall time, each vehicle whose command is
  missing is named in a warning and gets a stall counted in *its* ``VehicleState.stall_count``
  (the others' counters stay, so the state streams say which one held the fleet up); every
  state is re-published each ``republish_period_s`` until the missing commands arrive.
- Bad input is dropped and counted per vehicle (``VehicleState.rejected_commands``), as in
  the single-vehicle node.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from protocol.airframe import CONTROL_RATE_HZ
from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import MotorCommand, VehicleState
from sim_bridge.node import (
    WAKE,
    LockstepShell,
    SimNodeConfig,
    _RateLimitedLog,
    accept_command,
    truth_with_link_counters,
)
from sim_bridge.physics import FleetSim

logger = logging.getLogger(__name__)


class FleetNode(LockstepShell):
    """Runs a :class:`FleetSim` in lockstep over Zenoh, one key set per vehicle.

    Args:
        fleet: The vehicles (already reset to their start poses), named by vehicle id.
        session: An open Zenoh session (the caller closes it).
        keys: Key expressions of each vehicle, in the fleet's order (one namespace).
        config: Lockstep options.
        world_map: msgpack-ready forest map served on every vehicle's world queryable.
    """

    WATCHDOG_NAME = "fleet-watchdog"

    def __init__(self, fleet: FleetSim, session: zenoh.Session, keys: Sequence[Keys],
                 config: SimNodeConfig | None = None, world_map: bytes | None = None) -> None:
        if [k.vehicle_id for k in keys] != fleet.names:
            raise ValueError(f"keys for {[k.vehicle_id for k in keys]} given for the fleet "
                             f"{fleet.names}")
        if len({k.namespace for k in keys}) != 1:
            raise ValueError("every vehicle of a fleet must be in one namespace")
        self.fleet = fleet
        self.keys = list(keys)
        self.config = config if config is not None else SimNodeConfig()
        self._session = session
        block = zenoh.CongestionControl.BLOCK
        self._state_pubs = [session.declare_publisher(k.vehicle_state, congestion_control=block)
                            for k in keys]
        self._truth_pubs = [session.declare_publisher(k.vehicle_truth, congestion_control=block)
                            for k in keys]
        self._index_of_key = {k.vehicle_motors: i for i, k in enumerate(keys)}
        namespace = keys[0].namespace
        self._motor_sub = session.declare_subscriber(f"{namespace}/*/vehicle/motors")
        self._wake_pub = session.declare_publisher(keys[0].vehicle_motors,
                                                   allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self._world_map = world_map
        self._queryables = [session.declare_queryable(k.world, self._world_handler(k.world))
                            for k in keys]
        self._tokens = [session.liveliness().declare_token(k.alive("sim_bridge")) for k in keys]
        self._publish_lock = threading.Lock()
        self._stop = threading.Event()
        self._log_rejected = _RateLimitedLog()
        self._waiting_since: float | None = None
        self._current: list[VehicleState] = [v.state() for v in fleet.vehicles]
        self._pending: list[MotorCommand | None] = [None] * len(keys)
        self._lockstep = False
        self._lockstep_start_step = 0

    @property
    def step_id(self) -> int:
        """The world's tick (every vehicle's step id)."""
        return self.fleet.vehicles[0].step_id

    def missing(self) -> list[str]:
        """The vehicle ids whose command for the current tick has not arrived."""
        return [k.vehicle_id for k, c in zip(self.keys, self._pending, strict=True) if c is None]

    # --------------------------------------------------------------- queryable
    def _world_handler(self, key: str) -> Callable[[zenoh.Query], None]:
        return lambda query: self._on_world_query(query, key)

    def _on_world_query(self, query: zenoh.Query, key: str) -> None:
        self._reply_world(query, key)

    # --------------------------------------------------------------- publishing
    def _publish(self, states: Sequence[VehicleState]) -> None:
        """Publish each vehicle's odometry, then the truth it was made from (same tick)."""
        with self._publish_lock:
            for i, state in enumerate(states):
                truth = truth_with_link_counters(self.fleet.vehicles[i].last_truth, state)
                self._current[i] = state
                self._state_pubs[i].put(encode(state))
                if truth is not None and truth.step_id == state.step_id:
                    self._truth_pubs[i].put(encode(truth))

    def close(self) -> None:
        """Undeclare everything this node declared (the session stays open)."""
        entities: list[Any] = [*self._tokens, *self._queryables, self._motor_sub,
                               *self._state_pubs, *self._truth_pubs, self._wake_pub]
        for entity in entities:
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
                stalled_at_step = None
                continue
            now = time.monotonic()
            waited = now - since
            step = self._current[0].step_id
            if self._lockstep and waited >= self.config.stall_timeout_s and stalled_at_step != step:
                stalled_at_step = step
                missing = [i for i, c in enumerate(self._pending) if c is None]
                for i in missing:
                    self.fleet.vehicles[i].link_stats.stall_count += 1
                logger.warning(
                    "lockstep stall at step %d: no motor command from %s after %.2f s; holding "
                    "all %d vehicles and re-publishing their states", step,
                    ", ".join(f"{self.keys[i].vehicle_id} (stall "
                              f"#{self.fleet.vehicles[i].link_stats.stall_count})"
                              for i in missing) or "none (arriving now)",
                    waited, len(self.keys))
            if (stalled_at_step == step or not self._lockstep) and (
                    now - last_republish >= self.config.republish_period_s):
                last_republish = now
                if self._waiting_since is not None:
                    self._publish([dataclasses.replace(
                        state, stall_count=v.link_stats.stall_count,
                        rejected_commands=v.link_stats.rejected_commands)
                        for state, v in zip(self._current, self.fleet.vehicles, strict=True)])

    # --------------------------------------------------------------- commands
    def _take(self, sample: zenoh.Sample, step: int) -> None:
        """File one received sample: the command of its vehicle for ``step``, if it is one."""
        payload = sample.payload.to_bytes()
        if payload == WAKE:
            return
        index = self._index_of_key.get(str(sample.key_expr))
        if index is None:
            return  # a vehicle this simulator does not run
        command = accept_command(payload, step, lockstep=self._lockstep,
                                 lockstep_start_step=self._lockstep_start_step,
                                 stats=self.fleet.vehicles[index].link_stats,
                                 log_rejected=self._log_rejected,
                                 vehicle=self.keys[index].vehicle_id)
        if command is not None:
            self._pending[index] = command

    def _poll_commands(self, step: int) -> None:
        """Non-blocking: file every command waiting."""
        while (sample := self._motor_sub.try_recv()) is not None:
            self._take(sample, step)

    def _wait_commands(self, step: int) -> bool:
        """Block until every vehicle's command for ``step`` arrived (True), or stop (False)."""
        self._waiting_since = time.monotonic()
        try:
            while None in self._pending:
                if self._stop.is_set():
                    return False
                self._take(self._motor_sub.recv(), step)
            return not self._stop.is_set()
        finally:
            self._end_wait(step)

    # --------------------------------------------------------------- main loop

    def _loop(self) -> None:
        fleet, cfg = self.fleet, self.config
        n = len(self.keys)
        tick_s = 1.0 / CONTROL_RATE_HZ
        stopped = ((0.0, 0.0, 0.0, 0.0),) * n
        self._publish([v.state() for v in fleet.vehicles])
        next_wall = time.monotonic()
        logger.info("sim_bridge waiting for the first motor command of each of %d vehicles "
                    "(%s)", n, "free-wheeling" if cfg.free_wheel else "paused at step 0")
        while None in self._pending:
            if self._stop.is_set():
                return
            if cfg.free_wheel:
                self._poll_commands(self.step_id)
                if None not in self._pending:
                    break
                next_wall += tick_s
                delay = next_wall - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                self._publish(fleet.step(stopped))
            elif not self._wait_commands(self.step_id):
                return
        self._lockstep = True
        self._lockstep_start_step = self.step_id
        logger.info("lockstep of %d vehicles started at step %d (speed %s)", n, self.step_id,
                    "max" if cfg.speed is None else f"{cfg.speed:g}x")
        start_wall = time.monotonic()
        start_step = self.step_id
        period = None if cfg.speed is None else tick_s / cfg.speed
        while True:
            commands = [c.motor_rpm for c in self._pending if c is not None]
            self._pending = [None] * n
            states = fleet.step(commands)
            step = states[0].step_id
            if period is not None:
                due = start_wall + (step - start_step) * period
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.5:  # far behind (e.g. after a stall): re-anchor, don't burst
                    start_wall, start_step = time.monotonic(), step
            self._publish(states)
            if cfg.max_steps is not None and step >= cfg.max_steps:
                return
            if not self._wait_commands(step):
                return
