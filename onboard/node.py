"""The onboard process shell: answers every vehicle state with a motor command over Zenoh.

This is the lockstep half of the autopilot: it receives :class:`VehicleState` on
``vehicle/state``, asks its controller for four rotor speeds and publishes the
:class:`MotorCommand` answering that state's ``step_id`` on ``vehicle/motors``. Garbage on the
state key (undecodable, wrong version, non-finite numbers) is counted, logged (rate-limited)
and dropped; the node keeps going and answers the next valid state.

The controller is any callable ``(state) -> four rpm``; ``hover`` (the placeholder until the
autopilot lands) commands the hover rpm of :mod:`sim_bridge.params` on every motor.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable

import zenoh

from protocol.codec import decode_vehicle_state, encode
from protocol.errors import ProtocolError
from protocol.keys import Keys
from protocol.messages import MotorCommand, VehicleState
from sim_bridge.params import CRAZYFLIE_21

logger = logging.getLogger(__name__)

WAKE = b"\x00canopy-wake"
"""In-band payload the node sends itself on the state key to leave a blocking receive."""

RpmController = Callable[[VehicleState], tuple[float, float, float, float]]


def hover_controller(_state: VehicleState) -> tuple[float, float, float, float]:
    """Placeholder controller: the hover rpm on every motor (the vehicle rests or hangs)."""
    rpm = CRAZYFLIE_21.hover_rpm
    return (rpm, rpm, rpm, rpm)


class OnboardNode:
    """Answers each state with the controller's command.

    Args:
        session: An open Zenoh session (the caller closes it).
        keys: Key expressions of this vehicle.
        controller: ``state -> rpm``.
        answer_delay_s: Artificial delay before each answer, s (tests: a slow controller).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        controller: RpmController,
        answer_delay_s: float = 0.0,
    ) -> None:
        self.keys = keys
        self.controller = controller
        self.answer_delay_s = answer_delay_s
        self._state_sub = session.declare_subscriber(keys.vehicle_state)
        self._motor_pub = session.declare_publisher(
            keys.vehicle_motors, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._wake_pub = session.declare_publisher(keys.vehicle_state)
        self._token = session.liveliness().declare_token(keys.alive("onboard"))
        self._stop = threading.Event()
        self.answered = 0
        self.rejected_states = 0
        self.last_state: VehicleState | None = None
        self._last_reject_log_s = 0.0

    def stop(self) -> None:
        """Ask the loop to finish (thread-safe)."""
        self._stop.set()
        self._wake_pub.put(WAKE)

    def close(self) -> None:
        """Undeclare everything this node declared."""
        for entity in (self._token, self._state_sub, self._motor_pub, self._wake_pub):
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()

    def _reject(self, exc: ProtocolError) -> None:
        self.rejected_states += 1
        now = time.monotonic()
        if self.rejected_states <= 5 or now - self._last_reject_log_s > 5.0:
            self._last_reject_log_s = now
            logger.warning("rejected vehicle state: %s (%d so far)", exc, self.rejected_states)

    def run(self) -> None:
        """Answer states until :meth:`stop`."""
        while not self._stop.is_set():
            payload = self._state_sub.recv().payload.to_bytes()
            if payload == WAKE:
                continue
            try:
                state = decode_vehicle_state(payload)
            except ProtocolError as exc:
                self._reject(exc)
                continue
            self.last_state = state
            rpm = self.controller(state)
            if self.answer_delay_s > 0:
                time.sleep(self.answer_delay_s)
            self._motor_pub.put(
                encode(MotorCommand(step_id=state.step_id, t_sim_s=state.t_sim_s, motor_rpm=rpm))
            )
            self.answered += 1
