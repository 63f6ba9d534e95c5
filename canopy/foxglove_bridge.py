"""``python -m canopy.foxglove_bridge``: the running stack, live, on a Foxglove WebSocket server.

Started by ``canopy up --foxglove [PORT]`` (port 8765 by default), it serves on
``ws://127.0.0.1:PORT`` (loopback only) the channels of the MCAP export
(:mod:`canopy.export_mcap`), with the same schemas and messages
(:mod:`canopy.foxglove.messages`), so the shipped layout works live too: open Foxglove, *Open
connection* → *Foxglove WebSocket* → ``ws://127.0.0.1:8765``, and watch the flight among the
trunks in the 3D panel.

=====================  ==========================  ============================================
topic                  schema                      from
=====================  ==========================  ============================================
``/tf``                ``foxglove.FrameTransform``  ``vehicle/truth``: ``world`` → body
``/<vid>/pose``        ``foxglove.PoseInFrame``    ``vehicle/truth`` (the simulator's ground truth)
``/<vid>/odom``        ``foxglove.PoseInFrame``    ``vehicle/state`` (the odometry flown on)
``/<vid>/reference``   ``foxglove.PoseInFrame``    ``gs/reference`` (planned, orientation ψ*)
``/forest``            ``foxglove.SceneUpdate``    the simulator's ``world`` queryable: the trunks
``/events``            ``foxglove.Log``            ``mavlink/down``: STATUSTEXT, mode, arming
=====================  ==========================  ============================================

As in the export, the pose and ``/tf`` are the truth and the odometry is the estimate; the ROS 2
view (:mod:`canopy.ros2_bridge`) shows the estimate only. Unlike the export, the live scene
has the trunks but not the planned targets and legs (the ground station publishes no plan on
the bus). Every log time and ``timestamp`` is sim time in ns. The pose, odometry, reference
and ``/tf`` of each vehicle are decimated to at most 50 Hz of wall time
(:data:`canopy.views.MAX_RATE_HZ`), by taking the newest sample; ``/events`` is not decimated
(a flight has a few dozen events and each matters), its stamp is the sim time of the newest
state taken; ``/forest`` is sent once the simulator answers, and again to each client that
subscribes to it.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

import foxglove
import zenoh
from foxglove.websocket import ChannelView, Client, ServerListener
from pymavlink.dialects.v20 import common as mavlink2

from canopy.events import DownlinkEvents
from canopy.foxglove.messages import (
    frame_transform,
    log_message,
    pose_in_frame,
    scene_update,
    trunk_entities,
)
from canopy.foxglove.schemas import (
    FOXGLOVE_SCHEMAS,
    FRAME_TRANSFORM,
    LOG,
    POSE_IN_FRAME,
    SCENE_UPDATE,
    schema_bytes,
)
from canopy.views import (
    MAX_RATE_HZ,
    LatestSample,
    MalformedSamples,
    Topics,
    pause,
    sim_time_ns,
    vehicle_frame,
)
from protocol.codec import (
    decode_planned_reference,
    decode_sim_stamp,
    decode_vehicle_state,
    unpack_map,
)
from protocol.errors import ProtocolError
from protocol.forest import forest_from_map
from protocol.frames import quat_xyzw_from_yaw_rad_scalar
from protocol.keys import Keys
from protocol.process import (
    add_common_arguments,
    add_view_vehicles_argument,
    die_with_supervisor,
    install_stop_handlers,
    keys_from_args,
    setup_logging,
    view_vehicle_ids,
    zenoh_config_from_args,
)
from protocol.session import open_session

logger = logging.getLogger(__name__)

HOST = "127.0.0.1"
DEFAULT_PORT = 8765
PROCESS_NAME = "foxglove_bridge"
"""The name of this process's liveliness token (``<ns>/<vid>/alive/foxglove_bridge``)."""

WORLD_RETRY_S = 1.0
"""How often the world is asked for again until the simulator answers, s (wall)."""


def _channel(context: foxglove.Context, topic: str, schema_name: str) -> foxglove.Channel:
    schema = foxglove.Schema(name=schema_name, encoding="jsonschema",
                             data=schema_bytes(FOXGLOVE_SCHEMAS[schema_name]))
    return foxglove.Channel(topic, schema=schema, message_encoding="json", context=context)


@dataclass(slots=True)
class _Vehicle:
    vehicle_id: str
    keys: Keys
    truth: LatestSample
    state: LatestSample
    reference: LatestSample
    downlink: zenoh.Subscriber
    events: DownlinkEvents
    pose: foxglove.Channel
    odom: foxglove.Channel
    ref: foxglove.Channel
    t_ns: int = 0
    """Sim time of the newest state taken, ns (the stamp of its events)."""


class _Listener(ServerListener):
    """Asks the bridge to send the scene again when a client subscribes to ``/forest``."""

    def __init__(self, scene_wanted: threading.Event, forest_topic: str) -> None:
        self._scene_wanted = scene_wanted
        self._forest_topic = forest_topic

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        if channel.topic == self._forest_topic:
            logger.debug("client %d subscribed to %s", client.id, channel.topic)
            self._scene_wanted.set()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        logger.debug("client %d left %s", client.id, channel.topic)


class FoxgloveBridge:
    """Serves the live channels of ``vehicle_ids`` (see the module docstring).

    Args:
        session: A Zenoh session on the stack.
        namespace: The stack's key namespace.
        vehicle_ids: The vehicles to show.
        port: TCP port of the WebSocket server on 127.0.0.1 (0: any free one).
        max_rate_hz: The most messages per topic and vehicle per second of wall time.
        clock: Wall clock, s (monotonic); injectable for tests.

    Raises:
        RuntimeError: The server cannot listen on ``127.0.0.1:port``.
    """

    def __init__(self, session: zenoh.Session, namespace: str, vehicle_ids: Sequence[str],
                 *, port: int = DEFAULT_PORT, max_rate_hz: float = MAX_RATE_HZ,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._session = session
        self._clock = clock
        self.malformed = MalformedSamples(logger, "sample")
        self.sent: dict[str, int] = {}
        self.context = foxglove.Context()
        shared = Topics.for_vehicle()  # /tf, /forest and /events: one for every vehicle
        self._tf = _channel(self.context, shared.tf, FRAME_TRANSFORM)
        self._forest = _channel(self.context, shared.forest, SCENE_UPDATE)
        self._events = _channel(self.context, shared.events, LOG)
        self._scene: dict[str, object] | None = None
        self._scene_wanted = threading.Event()
        self._world_asked_at = -float("inf")
        self._world_reply: list[bytes | None] = []
        self._vehicles: list[_Vehicle] = []
        for vid in vehicle_ids:
            keys, topics = Keys(namespace, vid), Topics.for_vehicle(vid)
            self._vehicles.append(_Vehicle(
                vid, keys,
                truth=LatestSample(session, keys.vehicle_truth, max_rate_hz, clock),
                state=LatestSample(session, keys.vehicle_state, max_rate_hz, clock),
                reference=LatestSample(session, keys.gs_reference, max_rate_hz, clock),
                downlink=session.declare_subscriber(keys.mavlink_down,
                                                    zenoh.handlers.FifoChannel(4096)),
                events=DownlinkEvents(),
                pose=_channel(self.context, topics.pose, POSE_IN_FRAME),
                odom=_channel(self.context, topics.odom, POSE_IN_FRAME),
                ref=_channel(self.context, topics.reference, POSE_IN_FRAME)))
        self.server = foxglove.start_server(
            name="canopy", host=HOST, port=port, context=self.context,
            server_listener=_Listener(self._scene_wanted, shared.forest))
        self.port = int(self.server.port)
        logger.info("Foxglove WebSocket server on ws://%s:%d", HOST, self.port)

    def _log(self, channel: foxglove.Channel, message: dict[str, object], t_ns: int) -> None:
        channel.log(message, log_time=t_ns)
        topic = channel.topic()
        self.sent[topic] = self.sent.get(topic, 0) + 1

    # ------------------------------------------------------------------ the scene
    def _ask_for_world(self) -> None:
        """Ask the first vehicle's simulator for its forest until it answers (non-blocking)."""
        if self._scene is not None or not self._vehicles:
            return
        now = self._clock()
        if self._world_reply:
            self._take_world(self._world_reply[0])
            return
        if now - self._world_asked_at < WORLD_RETRY_S:
            return
        self._world_asked_at = now
        reply = self._world_reply

        def on_reply(r: zenoh.Reply) -> None:
            if not reply:
                reply.append(r.ok.payload.to_bytes() if r.ok is not None else None)

        self._session.get(self._vehicles[0].keys.world, on_reply, timeout=WORLD_RETRY_S)

    def _take_world(self, payload: bytes | None) -> None:
        trunks = []
        if payload is None:
            logger.info("the simulator has no forest: the scene has no trunks")
        else:
            try:
                trunks = list(forest_from_map(unpack_map(payload, "forest map")).trunks)
            except ProtocolError as exc:
                self.malformed.record(self._vehicles[0].keys.world, exc)
        self._scene = scene_update(trunk_entities(trunks, 0))
        self._scene_wanted.set()

    def _send_scene(self) -> None:
        if self._scene is not None and self._scene_wanted.is_set():
            self._scene_wanted.clear()
            self._log(self._forest, self._scene, 0)

    # ------------------------------------------------------------------ the streams
    def poll(self) -> None:
        """Send what is due: the scene, decimated poses and references, every event."""
        self._ask_for_world()
        self._send_scene()
        for v in self._vehicles:
            self._poll_vehicle(v)

    def _poll_vehicle(self, v: _Vehicle) -> None:
        if (payload := v.truth.take()) is not None:
            try:
                s = decode_vehicle_state(payload)
                t_ns = sim_time_ns(s.t_sim_s)
            except (ProtocolError, ValueError) as exc:
                self.malformed.record(v.truth.key, exc)
            else:
                v.t_ns = max(v.t_ns, t_ns)
                self._log(v.pose, pose_in_frame(t_ns, s.pos_world_m, s.quat_world_xyzw), t_ns)
                self._log(self._tf, frame_transform(t_ns, vehicle_frame(v.vehicle_id),
                                                    s.pos_world_m, s.quat_world_xyzw), t_ns)
        if (payload := v.state.take()) is not None:
            try:
                s = decode_vehicle_state(payload)
                t_ns = sim_time_ns(s.t_sim_s)
            except (ProtocolError, ValueError) as exc:
                self.malformed.record(v.state.key, exc)
            else:
                v.t_ns = max(v.t_ns, t_ns)
                self._log(v.odom, pose_in_frame(t_ns, s.pos_world_m, s.quat_world_xyzw), t_ns)
        if (payload := v.reference.take()) is not None:
            try:
                r = decode_planned_reference(payload)
                t_ns = sim_time_ns(r.t_sim_s)
            except (ProtocolError, ValueError) as exc:
                self.malformed.record(v.reference.key, exc)
            else:
                self._log(v.ref, pose_in_frame(
                    t_ns, r.pos_world_m, quat_xyzw_from_yaw_rad_scalar(r.yaw_enu_rad)), t_ns)
        while (sample := v.downlink.try_recv()) is not None:
            try:
                events = v.events.feed(sample.payload.to_bytes())
            except mavlink2.MAVError as exc:
                self.malformed.record(str(sample.key_expr), exc)
                continue
            # The event's time: its tick's, from the sample's attachment (else the newest
            # pose's); logged at the newest pose's time, so the channel's log time never
            # goes back.
            t_event_ns = v.t_ns
            if (attachment := sample.attachment) is not None:
                try:
                    t_event_ns = sim_time_ns(decode_sim_stamp(attachment.to_bytes()))
                except ProtocolError as exc:
                    self.malformed.record(str(sample.key_expr), exc)
            for kind, text in events:
                self._log(self._events, log_message(t_event_ns, kind, text), v.t_ns)

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set."""
        streams = [s for v in self._vehicles for s in (v.truth, v.state, v.reference)]
        while not stop.is_set():
            self.poll()
            pause(streams, stop, self._clock)

    def close(self) -> None:
        """Stop the server and undeclare the subscribers."""
        self.server.stop()
        for v in self._vehicles:
            for stream in (v.truth, v.state, v.reference):
                stream.close()
            try:
                v.downlink.undeclare()
            except zenoh.ZError:
                logger.debug("undeclare failed for %s", v.keys.mavlink_down, exc_info=True)


def _port(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is 0..65535, got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    """``python -m canopy.foxglove_bridge``: serve the live channels until SIGTERM/SIGINT."""
    parser = argparse.ArgumentParser(prog="python -m canopy.foxglove_bridge",
                                     description=__doc__.split("\n\n")[0] if __doc__ else None)
    add_common_arguments(parser)
    parser.add_argument("--port", type=_port, default=DEFAULT_PORT,
                        help=f"WebSocket port on {HOST} (default {DEFAULT_PORT})")
    parser.add_argument("--max-rate", type=float, default=MAX_RATE_HZ, metavar="HZ",
                        help=f"messages per topic, vehicle and second of wall time (default "
                             f"{MAX_RATE_HZ:g})")
    add_view_vehicles_argument(parser)
    args = parser.parse_args(argv)
    if not args.max_rate > 0:
        parser.error("--max-rate must be > 0")
    try:
        vehicle_ids = view_vehicle_ids(args)
    except ValueError as exc:
        parser.error(f"--vehicles {args.vehicles}: {exc}")
    setup_logging(args.log_level, PROCESS_NAME)
    die_with_supervisor()
    keys = keys_from_args(args)
    stop = threading.Event()
    install_stop_handlers(stop.set)
    session = open_session(zenoh_config_from_args(args, "foxglove_bridge"))
    try:
        try:
            bridge = FoxgloveBridge(session, args.namespace, vehicle_ids, port=args.port,
                                    max_rate_hz=args.max_rate)
        except RuntimeError as exc:
            logger.error("cannot serve Foxglove on %s:%d: %s", HOST, args.port, exc)
            return 1
        token = session.liveliness().declare_token(keys.alive(PROCESS_NAME))
        try:
            bridge.run(stop)
        finally:
            token.undeclare()
            bridge.close()
        logger.info("Foxglove server stopped: %s messages sent, %d malformed skipped",
                    bridge.sent, bridge.malformed.count)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
