"""The ground-station process shell.

It joins the bus, declares its liveliness token, runs the MAVLink UDP gateway for stock
tools (:mod:`ground_station.gateway`) and watches the vehicle's state stream (latest value
only), logging a one-line status every few seconds. The mission daemon plugs in here.
"""

from __future__ import annotations

import contextlib
import logging
import threading

import zenoh

from ground_station.gateway import GatewayConfig, MavlinkUdpGateway
from protocol.codec import decode_vehicle_state
from protocol.errors import ProtocolError
from protocol.keys import Keys
from protocol.messages import VehicleState

logger = logging.getLogger(__name__)


class GroundStationNode:
    """Watches the vehicle state (latest value) and logs status."""

    def __init__(self, session: zenoh.Session, keys: Keys, status_period_s: float = 5.0,
                 gateway: GatewayConfig | None = None) -> None:
        self.keys = keys
        self.gateway = MavlinkUdpGateway(session, keys, gateway) if gateway is not None else None
        self.status_period_s = status_period_s
        self._state_sub = session.declare_subscriber(keys.vehicle_state,
                                                     zenoh.handlers.RingChannel(1))
        self._token = session.liveliness().declare_token(keys.alive("ground_station"))
        self._stop = threading.Event()
        self.last_state: VehicleState | None = None
        self.rejected_states = 0

    def stop(self) -> None:
        """Ask the loop to finish (thread-safe)."""
        self._stop.set()

    def close(self) -> None:
        """Undeclare everything this node declared."""
        if self.gateway is not None:
            self.gateway.close()
        for entity in (self._token, self._state_sub):
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()

    def run(self) -> None:
        """Log the vehicle status every ``status_period_s`` until :meth:`stop`."""
        while not self._stop.wait(self.status_period_s):
            sample = self._state_sub.try_recv()
            if sample is not None:
                try:
                    self.last_state = decode_vehicle_state(sample.payload.to_bytes())
                except ProtocolError as exc:
                    self.rejected_states += 1
                    logger.warning("rejected vehicle state: %s", exc)
            state = self.last_state
            if state is None:
                logger.info("no vehicle state yet")
            else:
                x, y, z = state.pos_world_m
                logger.info("vehicle t=%.2f s step %d pos=(%.2f, %.2f, %.2f) m stalls %d",
                            state.t_sim_s, state.step_id, x, y, z, state.stall_count)
