"""The ground-station process shell.

It joins the bus, declares its liveliness token and runs, each in its own thread: the
MAVLink UDP gateway for stock tools (:mod:`ground_station.gateway`) and the mission daemon
(:mod:`ground_station.daemon`: mission queryable, planning worker, MAVLink flight loop). The
main loop logs a one-line vehicle status every few seconds. The daemon signs a mission's
frames with the vehicle's key when the state directory holds one.

The status line's vehicle state is fetched when the line is due: a ``vehicle/state``
subscription declared for that moment and undeclared at once, so the ground station does not
take every state of the lockstep loop (thousands per second at ``--speed max``) for a line
written every few seconds.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from typing import Any

import zenoh

from ground_station.daemon import MissionDaemon
from ground_station.gateway import GatewayConfig, MavlinkUdpGateway
from protocol.codec import decode_vehicle_state
from protocol.errors import ProtocolError
from protocol.keys import Keys
from protocol.messages import VehicleState
from protocol.state_dir import StateFileError, VehicleStateDir

logger = logging.getLogger(__name__)

STATE_WAIT_S = 0.5
"""Longest wait for a vehicle state when a status line is due, s of wall time."""


class GroundStationNode:
    """Gateway + mission daemon + status log."""

    def __init__(self, session: zenoh.Session, keys: Keys, *, status_period_s: float = 5.0,
                 gateway: GatewayConfig | None = None,
                 plan_options: dict[str, Any] | None = None,
                 feedforward: bool = True,
                 state: VehicleStateDir | None = None,
                 gcs_fleet: tuple[Keys, ...] = (),
                 fleet: tuple[Keys, ...] = ()) -> None:
        """``gcs_fleet``: a fleet's other vehicles, sharing the gateway's GCS link;
        ``fleet``: every vehicle's keys, ``keys`` first (the daemon flies fleet missions of
        that size; empty: one vehicle)."""
        self.keys = keys
        self.status_period_s = status_period_s
        self.state = state
        self.gateway = (MavlinkUdpGateway(session, keys, gateway, gcs_fleet=gcs_fleet)
                        if gateway is not None else None)
        self.daemon = MissionDaemon(session, keys, plan_options, feedforward,
                                    signing_key=self._signing_key, state=state, fleet=fleet)
        self._daemon_thread = threading.Thread(target=self.daemon.run, name="mission-daemon",
                                               daemon=True)
        self._daemon_thread.start()
        self._session = session
        self._token = session.liveliness().declare_token(keys.alive("ground_station"))
        self._stop = threading.Event()
        self.last_state: VehicleState | None = None
        self.rejected_states = 0

    def _signing_key(self) -> bytes | None:
        """The vehicle's persisted signing key (None: none, or the file is unreadable)."""
        if self.state is None:
            return None
        try:
            signing = self.state.load_signing()
        except (OSError, StateFileError) as exc:
            logger.error("the vehicle's signing key could not be read: %s", exc)
            return None
        return None if signing is None else signing[0]

    def stop(self) -> None:
        """Ask the loop to finish (thread-safe)."""
        self._stop.set()

    def close(self) -> None:
        """Stop the threads and undeclare everything this node declared."""
        self.daemon.stop()
        self._daemon_thread.join(timeout=5.0)
        self.daemon.close()
        if self.gateway is not None:
            self.gateway.close()
        for entity in (self._token,):
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()

    def _fetch_state(self, wait_s: float) -> None:
        """Take one state off the bus (waiting up to ``wait_s``) into :attr:`last_state`."""
        sub = self._session.declare_subscriber(self.keys.vehicle_state,
                                               zenoh.handlers.RingChannel(1))
        try:
            deadline = time.monotonic() + wait_s
            while (sample := sub.try_recv()) is None:
                if time.monotonic() >= deadline or self._stop.wait(0.01):
                    return
        finally:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        try:
            self.last_state = decode_vehicle_state(sample.payload.to_bytes())
        except ProtocolError as exc:
            self.rejected_states += 1
            logger.warning("rejected vehicle state: %s", exc)

    def run(self) -> None:
        """Log the vehicle and mission status every ``status_period_s`` until :meth:`stop`."""
        while not self._stop.wait(self.status_period_s):
            self._fetch_state(STATE_WAIT_S)
            state = self.last_state
            mission = self.daemon.status()
            if state is None:
                logger.info("no vehicle state yet; mission %s", mission["phase"])
            else:
                x, y, z = state.pos_world_m
                logger.info("vehicle t=%.2f s pos=(%.2f, %.2f, %.2f) m; mission %s %s",
                            state.t_sim_s, x, y, z, mission["phase"], mission.get("label", ""))
