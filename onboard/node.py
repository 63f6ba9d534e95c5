"""The onboard process shell: the autopilot and its MAVLink endpoint on the Zenoh bus.

Lockstep half, on the loop thread: the node blocks on a Zenoh FIFO channel of
``vehicle/state`` (no callback thread, no hand-off between threads, as ``sim_bridge``
receives its commands); every :class:`VehicleState` goes through :meth:`Autopilot.update`
and the :class:`MotorCommand` answering that state's ``step_id`` is published on
``vehicle/motors`` at once. Only after the answer is out does the node serve MAVLink for that
tick: the frames that came in meanwhile, then the telemetry streams that are due (encoded only
then), so the sim is already stepping physics while the node does the MAVLink work.

The lockstep link (``link``, :meth:`protocol.session.ZenohConfig.for_lockstep_link`): when the
node has one, the states are read from it only (a stranger's put on the bus does not reach the
autopilot), and each answer goes out on it first, then on the bus (for the recorder and other
watchers); the wake-ups go into the link's state channel. Without one, both run over the bus.

MAVLink half: each sample on ``mavlink/up`` is one raw frame, given verbatim to
:class:`~onboard.mavlink.MavlinkEndpoint`; every frame it returns is published on
``mavlink/down``, one frame per sample, bytes unchanged. Frames arrive through a callback that
only queues them and, if none is pending yet, puts a wake-up (:data:`WAKE`, session-local:
no other process sees it) into the state channel, so a command is handled at once even when no
state is arriving. While no state arrives (sim not started or stalled) a timer wakes the loop
every ``poll_period_s`` so the HEARTBEAT keeps flowing. Only the loop thread touches the
autopilot and the endpoint (no locks).

Garbage on the state key (undecodable, wrong version, non-finite numbers) is counted, logged
(rate-limited) and dropped; garbage on ``mavlink/up`` is counted by the endpoint; the node keeps
going either way.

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
from protocol.codec import decode_vehicle_state, encode, encode_sim_stamp, unpack_map
from protocol.errors import ProtocolError
from protocol.keys import Keys
from protocol.messages import MotorCommand, VehicleState

logger = logging.getLogger(__name__)

_MAVLINK = 1
_WORLD = 2
_LOCAL = 3  # a SETUP_SIGNING from the UDP gateway's loopback link (HMAC-tagged)

WAKE = b"\x00canopy-onboard-wake"
"""Session-local payload on the state key that wakes the loop (side work or stop)."""

STATE_CHANNEL_CAPACITY = 64
"""Capacity of the state FIFO channel, samples (one state is in flight in lockstep)."""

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
        link: The lockstep link's session, connected to the simulator's (the caller closes
            it; None: the lockstep runs over the bus).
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
        link: zenoh.Session | None = None,
    ) -> None:
        self.keys = keys
        self.autopilot = autopilot
        self.endpoint = (
            endpoint if endpoint is not None else MavlinkEndpoint(autopilot, t_wall_s=time.time())
        )
        self.answer_delay_s = answer_delay_s
        self.poll_period_s = poll_period_s
        self._session = session
        self._side: queue.SimpleQueue[tuple[int, bytes | None]] = queue.SimpleQueue()
        self._wake_pending = False
        lockstep = link if link is not None else session
        self._state_sub = lockstep.declare_subscriber(
            keys.vehicle_state, zenoh.handlers.FifoChannel(STATE_CHANNEL_CAPACITY))
        self._wake_pub = lockstep.declare_publisher(
            keys.vehicle_state, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self._link_motor_pub = None if link is None else link.declare_publisher(
            keys.vehicle_motors, congestion_control=zenoh.CongestionControl.BLOCK)
        self._mavlink_sub = session.declare_subscriber(keys.mavlink_up, self._on_mavlink)
        self._local_sub = session.declare_subscriber(keys.mavlink_local, self._on_local)
        self._motor_pub = session.declare_publisher(
            keys.vehicle_motors, congestion_control=zenoh.CongestionControl.BLOCK
        )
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
        with contextlib.suppress(zenoh.ZError):
            self._wake_pub.put(WAKE)

    def close(self) -> None:
        """Undeclare everything this node declared."""
        for entity in (
            self._token, self._state_sub, self._mavlink_sub, self._local_sub, self._motor_pub,
            self._mavlink_pub, self._wake_pub, self._link_motor_pub,
        ):
            if entity is None:
                continue
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()

    def _reject(self, exc: ProtocolError) -> None:
        self.rejected_states += 1
        now = time.monotonic()
        if self.rejected_states <= 5 or now - self._last_reject_log_s > 5.0:
            self._last_reject_log_s = now
            logger.warning("rejected vehicle state: %s (%d so far)", exc, self.rejected_states)

    # ------------------------------------------------------------------ side work
    def _wake(self) -> None:
        """Wake the loop for side work, unless a wake-up is already pending (thread-safe).

        The loop clears the flag before it drains the side queue, and a producer queues its
        item before it looks at the flag, so no item is left behind a skipped wake-up.
        """
        if not self._wake_pending:
            self._wake_pending = True
            with contextlib.suppress(zenoh.ZError):  # the session is closing
                self._wake_pub.put(WAKE)

    def _on_mavlink(self, sample: zenoh.Sample) -> None:
        self._side.put((_MAVLINK, sample.payload.to_bytes()))
        self._wake()

    def _on_local(self, sample: zenoh.Sample) -> None:
        self._side.put((_LOCAL, sample.payload.to_bytes()))
        self._wake()

    def _idle_timer(self) -> None:
        """Wake the loop every ``poll_period_s`` while no state arrives (HEARTBEAT, polls)."""
        seen = -1
        while not self._stop.wait(self.poll_period_s):
            if self.answered == seen:
                self._wake()
            seen = self.answered

    def _serve_side(self) -> None:
        """Handle the queued MAVLink frames and world replies (loop thread only)."""
        self._wake_pending = False
        side = self._side
        endpoint = self.endpoint
        while not side.empty():
            kind, payload = side.get_nowait()
            if kind == _MAVLINK:
                self._publish(endpoint.on_frame(payload, time.time()))  # type: ignore[arg-type]
            elif kind == _LOCAL:
                self._publish(endpoint.on_local_frame(payload, time.time()))  # type: ignore[arg-type]
            else:
                self._apply_world(payload)

    def _publish(self, frames: list[bytes]) -> None:
        """Send frames on ``mavlink/down``, each stamped (attachment) with the sim time of the
        autopilot's last tick; before the first state, unstamped."""
        put = self._mavlink_pub.put
        state = self.last_state
        stamp = None if state is None else encode_sim_stamp(state.t_sim_s)
        for frame in frames:
            put(frame, attachment=stamp)
        self.frames_sent += len(frames)

    # ------------------------------------------------------------------ world geofence
    def _query_world(self) -> None:
        self._world_pending = False

        def on_reply(reply: zenoh.Reply) -> None:
            ok = reply.ok
            self._side.put((_WORLD, ok.payload.to_bytes() if ok is not None else None))
            self._wake()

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
        timer = threading.Thread(target=self._idle_timer, name="onboard-idle", daemon=True)
        timer.start()
        try:
            self._loop()
        finally:
            self._stop.set()
            timer.join(timeout=2.0)

    def _loop(self) -> None:
        recv = self._state_sub.recv
        side = self._side
        endpoint = self.endpoint
        autopilot = self.autopilot
        motor_put = self._motor_pub.put
        link_put = None if self._link_motor_pub is None else self._link_motor_pub.put
        wall = time.time
        wake = WAKE
        while True:
            payload = recv().payload.to_bytes()
            if payload == wake:
                if self._stop.is_set():
                    return
                self._serve_side()
                self._publish(endpoint.poll(wall()))
                continue
            try:
                state = decode_vehicle_state(payload)
            except ProtocolError as exc:
                self._reject(exc)
                continue
            self.last_state = state
            tick = autopilot.update(state, state.t_sim_s)
            if self.answer_delay_s > 0:
                time.sleep(self.answer_delay_s)
            answer = encode(_motor_command(state, tick, autopilot.using_fallback))
            if link_put is not None:
                link_put(answer)
            motor_put(answer)
            self.answered += 1
            # The answer is out: the sim steps while the MAVLink work of this tick is done.
            if not side.empty():
                self._serve_side()
            out = endpoint.on_tick(state, tick, wall())
            if out:
                self._publish(out)
            if self._world_pending:
                self._query_world()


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
