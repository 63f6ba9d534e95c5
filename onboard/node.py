"""The onboard process shell: the autopilot and its MAVLink endpoint on the Zenoh bus.

Lockstep half: every :class:`VehicleState` on ``vehicle/state`` goes through
:meth:`Autopilot.update`, and the :class:`MotorCommand` answering that state's ``step_id`` is
published on ``vehicle/motors`` at once; only then does the node hand the tick to the MAVLink
endpoint, which encodes telemetry only when a stream is due (wall-clock rates), so the hot
loop costs one autopilot step plus a few attribute stores.

MAVLink half: each sample on ``mavlink/up`` is one raw frame, given verbatim to
:class:`~onboard.mavlink.MavlinkEndpoint`; every frame it returns is published on
``mavlink/down``, one frame per sample, bytes unchanged. While no state arrives (sim not
started or stalled) the endpoint is polled every ``poll_period_s`` so the HEARTBEAT keeps
flowing.

Both subscriptions feed one in-process queue, so the autopilot and the endpoint run on a
single thread in arrival order (no locks). Garbage on the state key (undecodable, wrong
version, non-finite numbers) is counted, logged (rate-limited) and dropped; garbage on
``mavlink/up`` is counted by the endpoint; the node keeps going either way.

On the first valid state the node asks the sim's ``world`` queryable for the forest bounds
and, if a forest is loaded and the geofence was not configured otherwise (``--param GF_*``),
makes them the geofence (the default box stays when no forest is loaded).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import queue
import threading
import time

import zenoh

from onboard.autopilot import Autopilot, Tick
from onboard.failsafe import Geofence
from onboard.mavlink import MavlinkEndpoint
from protocol.codec import decode_vehicle_state, encode, unpack_map
from protocol.errors import ProtocolError
from protocol.keys import Keys
from protocol.messages import MotorCommand, VehicleState

logger = logging.getLogger(__name__)

_STATE = 0
_MAVLINK = 1
_WORLD = 2
_STOP = 3
_LOCAL = 4

WORLD_QUERY_TIMEOUT_S = 5.0


def geofence_from_world_map(payload: bytes) -> Geofence:
    """The geofence box of a ``world`` queryable reply (its ``bounds_m``).

    Args:
        payload: msgpack forest map (``{"bounds_m": {"x": [lo, hi], "y": ..., "z": ...}, ...}``).

    Returns:
        The box, world ENU, m.

    Raises:
        ProtocolError: The payload has no usable bounds.
    """
    body = unpack_map(payload, "world map")
    try:
        b = body["bounds_m"]
        lo = (float(b["x"][0]), float(b["y"][0]), float(b["z"][0]))
        hi = (float(b["x"][1]), float(b["y"][1]), float(b["z"][1]))
        return Geofence(lo, hi)
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise ProtocolError(f"world map: bad bounds_m ({exc})") from None


class OnboardNode:
    """Runs the autopilot in lockstep with the sim and serves MAVLink.

    Args:
        session: An open Zenoh session (the caller closes it).
        keys: Key expressions of this vehicle.
        autopilot: The autopilot state machine (with its controllers).
        endpoint: The MAVLink endpoint driving ``autopilot`` (None: a default one).
        answer_delay_s: Artificial delay before each answer, s (tests: a slow controller).
        poll_period_s: Wall time between endpoint polls while no state arrives, s.
        geofence_from_world: Query the sim's world bounds for the geofence.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        autopilot: Autopilot,
        endpoint: MavlinkEndpoint | None = None,
        *,
        answer_delay_s: float = 0.0,
        poll_period_s: float = 0.05,
        geofence_from_world: bool = True,
    ) -> None:
        self.keys = keys
        self.autopilot = autopilot
        self.endpoint = (
            endpoint if endpoint is not None else MavlinkEndpoint(autopilot, t_wall_s=time.time())
        )
        self.answer_delay_s = answer_delay_s
        self.poll_period_s = poll_period_s
        self._session = session
        self._queue: queue.SimpleQueue[tuple[int, bytes | None]] = queue.SimpleQueue()
        put = self._queue.put
        self._state_sub = session.declare_subscriber(
            keys.vehicle_state, lambda s: put((_STATE, s.payload.to_bytes()))
        )
        self._mavlink_sub = session.declare_subscriber(
            keys.mavlink_up, lambda s: put((_MAVLINK, s.payload.to_bytes()))
        )
        self._motor_pub = session.declare_publisher(
            keys.vehicle_motors, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._local_sub = session.declare_subscriber(
            keys.mavlink_local, lambda s: put((_LOCAL, s.payload.to_bytes())))
        self._mavlink_pub = session.declare_publisher(keys.mavlink_down)
        self._token = session.liveliness().declare_token(keys.alive("onboard"))
        self._stop = threading.Event()
        self._world_pending = geofence_from_world
        self.answered = 0
        self.rejected_states = 0
        self.frames_sent = 0
        self.last_state: VehicleState | None = None
        self._last_reject_log_s = 0.0

    def stop(self) -> None:
        """Ask the loop to finish (thread-safe)."""
        self._stop.set()
        self._queue.put((_STOP, None))

    def close(self) -> None:
        """Undeclare everything this node declared."""
        for entity in (
            self._token, self._state_sub, self._mavlink_sub, self._motor_pub, self._mavlink_pub,
            self._local_sub,
        ):
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()

    def _reject(self, exc: ProtocolError) -> None:
        self.rejected_states += 1
        now = time.monotonic()
        if self.rejected_states <= 5 or now - self._last_reject_log_s > 5.0:
            self._last_reject_log_s = now
            logger.warning("rejected vehicle state: %s (%d so far)", exc, self.rejected_states)

    def _publish(self, frames: list[bytes]) -> None:
        put = self._mavlink_pub.put
        for frame in frames:
            put(frame)
        self.frames_sent += len(frames)

    # ------------------------------------------------------------------ world geofence
    def _query_world(self) -> None:
        self._world_pending = False
        put = self._queue.put

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                put((_WORLD, reply.ok.payload.to_bytes()))
            else:
                put((_WORLD, None))

        try:
            self._session.get(self.keys.world, on_reply, timeout=WORLD_QUERY_TIMEOUT_S)
        except zenoh.ZError as exc:  # pragma: no cover - session closing
            logger.warning("world query failed: %s; default geofence kept", exc)

    def _apply_world(self, payload: bytes | None) -> None:
        if payload is None:
            logger.info("no forest loaded: default geofence %s", self.autopilot.config.geofence)
            return
        try:
            fence = geofence_from_world_map(payload)
        except ProtocolError as exc:
            logger.warning("%s; default geofence kept", exc)
            return
        if self.autopilot.config.geofence != Geofence():
            logger.info("geofence was configured (GF_* params): world bounds not applied")
            return
        self.autopilot.config = dataclasses.replace(self.autopilot.config, geofence=fence)
        logger.info("geofence set from the world bounds: %s .. %s m (ENU)",
                    fence.min_world_m, fence.max_world_m)

    # ------------------------------------------------------------------ loop
    def run(self) -> None:
        """Answer states and serve MAVLink until :meth:`stop`."""
        get = self._queue.get
        endpoint = self.endpoint
        autopilot = self.autopilot
        motor_put = self._motor_pub.put
        wall = time.time
        while not self._stop.is_set():
            try:
                kind, payload = get(timeout=self.poll_period_s)
            except queue.Empty:
                self._publish(endpoint.poll(wall()))
                continue
            if kind == _STATE:
                try:
                    state = decode_vehicle_state(payload)  # type: ignore[arg-type]
                except ProtocolError as exc:
                    self._reject(exc)
                    continue
                self.last_state = state
                tick = autopilot.update(state, state.t_sim_s)
                if self.answer_delay_s > 0:
                    time.sleep(self.answer_delay_s)
                motor_put(encode(_motor_command(state, tick, autopilot.using_fallback)))
                self.answered += 1
                out = endpoint.on_tick(state, tick, wall())
                if out:
                    self._publish(out)
                if self._world_pending:
                    self._query_world()
            elif kind == _MAVLINK:
                now = wall()
                self._publish(endpoint.on_frame(payload, now))  # type: ignore[arg-type]
                self._publish(endpoint.poll(now))
            elif kind == _WORLD:
                self._apply_world(payload)
            elif kind == _LOCAL:  # a SETUP_SIGNING from the gateway's loopback link
                self._publish(endpoint.on_local_frame(payload, wall()))  # type: ignore[arg-type]
            else:
                break


def _motor_command(state: VehicleState, tick: Tick, fallback: bool) -> MotorCommand:
    """The answer to ``state``, with the reference flown and who flew it (for the log)."""
    ref = tick.reference
    if ref is None:
        return MotorCommand(state.step_id, state.t_sim_s, tick.motor_rpm,
                            fallback=fallback and bool(tick.controller))
    return MotorCommand(state.step_id, state.t_sim_s, tick.motor_rpm,
                        (float(ref.pos_world_m[0]), float(ref.pos_world_m[1]),
                         float(ref.pos_world_m[2])),
                        float(ref.yaw_enu_rad), True, fallback and bool(tick.controller))
