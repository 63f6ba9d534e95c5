"""``python -m canopy.ros2_bridge``: the stack's ROS 2 view, published over Zenoh as rmw_zenoh does.

Started by ``canopy up --ros2 [--ros-domain N]`` (a process beside the stack's), it makes each
vehicle visible to a ROS 2 Jazzy system on ``rmw_zenoh_cpp`` whose sessions connect to the
stack's Zenoh router (which takes the place of ``rmw_zenohd``): ``ros2 topic list`` shows the
topics, ``ros2 topic echo`` and RViz receive them. The bridge is a Zenoh *client* of that router
(see :func:`main`). Mapping, keys, liveliness tokens and attachments:
:mod:`canopy.ros2.rmw_zenoh`; messages and type hashes: :mod:`canopy.ros2.messages`.

One ROS node, ``/canopy_ros2_bridge``, in ROS domain ``N`` (0 by default), with per vehicle
``<vid>``:

=================  ===============================  ==========================================
topic              type                             content
=================  ===============================  ==========================================
``/<vid>/pose``    ``geometry_msgs/msg/PoseStamped``  the pose the vehicle estimates (its
                                                    ``vehicle/state`` odometry), frame ``world``
``/<vid>/odom``    ``nav_msgs/msg/Odometry``        the same state: pose in ``world``, twist in
                                                    ``<vid>/base_link`` (body FLU), zero
                                                    covariances (none is estimated)
``/tf``            ``tf2_msgs/msg/TFMessage``       ``world`` → ``<vid>/base_link`` from the
                                                    same state
=================  ===============================  ==========================================

What a ROS user sees is what the vehicle estimates (the odometry its autopilot flies on, with
the flight conditions' noise), not the simulator's ground truth; the truth stays in the
flight log and the Foxglove views. Stamps are sim time (the state's ``t_sim_s``), the clock of
every stack message; no ``/clock`` is published, so ROS nodes run on wall time and tf lookups
should ask for the latest transform. Each vehicle's state is sampled at most 50 Hz of wall time
(:data:`canopy.views.MAX_RATE_HZ`): every other tick at ``--speed 1``, fewer at higher speed
factors; the three topics of a vehicle carry the same states. QoS: reliable, volatile, keep
last 10 (``/tf``: 100).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import zenoh

from canopy.ros2.messages import (
    ODOMETRY_TYPE,
    POSE_STAMPED_TYPE,
    TF_MESSAGE_TYPE,
    Transform,
    odometry,
    pose_stamped,
    tf_message,
)
from canopy.ros2.rmw_zenoh import SENSOR_QOS, TF_QOS, RosNode, RosPublisher
from canopy.views import (
    MAX_RATE_HZ,
    WORLD_FRAME,
    LatestSample,
    MalformedSamples,
    Topics,
    pause,
    sim_time_ns,
    vehicle_frame,
)
from protocol.codec import decode_vehicle_state
from protocol.errors import ProtocolError
from protocol.frames import rotate_vector_inverse_xyzw_scalar
from protocol.keys import Keys
from protocol.messages import VehicleState
from protocol.process import (
    add_common_arguments,
    add_view_vehicles_argument,
    die_with_supervisor,
    install_stop_handlers,
    keys_from_args,
    setup_logging,
    view_vehicle_ids,
)
from protocol.session import ZenohConfig, open_session

logger = logging.getLogger(__name__)

NODE_NAME = "canopy_ros2_bridge"
PROCESS_NAME = "ros2_bridge"
"""The name of this process's liveliness token (``<ns>/<vid>/alive/ros2_bridge``)."""


def state_messages(state: VehicleState, vehicle_id: str) -> tuple[bytes, bytes, bytes]:
    """The CDR ``PoseStamped``, ``Odometry`` and ``TFMessage`` of one vehicle state.

    Args:
        state: The vehicle's state (world ENU, body FLU, SI units).
        vehicle_id: The vehicle, for its body frame ``<vid>/base_link``.

    Raises:
        ValueError: The state's sim time is negative or not finite.
    """
    t_ns = sim_time_ns(state.t_sim_s)
    body = vehicle_frame(vehicle_id)
    pos, quat = state.pos_world_m, state.quat_world_xyzw
    velocity_body = rotate_vector_inverse_xyzw_scalar(quat, state.vel_world_m_s)
    return (pose_stamped(t_ns, WORLD_FRAME, pos, quat),
            odometry(t_ns, WORLD_FRAME, body, pos=pos, quat_xyzw=quat,
                     linear_m_s=velocity_body, angular_rad_s=state.omega_body_rad_s),
            tf_message([Transform(t_ns, WORLD_FRAME, body, pos, quat)]))


@dataclass(slots=True)
class _Vehicle:
    vehicle_id: str
    states: LatestSample
    pose: RosPublisher
    odom: RosPublisher
    tf: RosPublisher
    published: int = field(default=0)


class Ros2Bridge:
    """Publishes the ROS view of the vehicles ``vehicle_ids`` (see the module docstring).

    Args:
        session: A Zenoh session on the stack.
        namespace: The stack's key namespace.
        vehicle_ids: The vehicles to show.
        domain_id: The ROS domain id (>= 0).
        max_rate_hz: The most states per vehicle published per second of wall time.
        clock: Wall clock, s (monotonic); injectable for tests.
    """

    def __init__(self, session: zenoh.Session, namespace: str, vehicle_ids: Sequence[str],
                 *, domain_id: int = 0, max_rate_hz: float = MAX_RATE_HZ,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.node = RosNode(session, domain_id, NODE_NAME)
        self.malformed = MalformedSamples(logger, "vehicle state")
        self._clock = clock
        self._vehicles: list[_Vehicle] = []
        tf = self.node.create_publisher("/tf", TF_MESSAGE_TYPE, TF_QOS)
        for vid in vehicle_ids:
            topics = Topics.for_vehicle(vid)
            self._vehicles.append(_Vehicle(
                vid, LatestSample(session, Keys(namespace, vid).vehicle_state, max_rate_hz,
                                  clock),
                self.node.create_publisher(topics.pose, POSE_STAMPED_TYPE, SENSOR_QOS),
                self.node.create_publisher(topics.odom, ODOMETRY_TYPE, SENSOR_QOS), tf))

    @property
    def published(self) -> dict[str, int]:
        """States published so far, per vehicle."""
        return {v.vehicle_id: v.published for v in self._vehicles}

    def poll(self) -> int:
        """Publish each vehicle's newest state if its slot is open; return how many."""
        count = 0
        for vehicle in self._vehicles:
            payload = vehicle.states.take()
            if payload is None:
                continue
            try:
                pose, odom, tf = state_messages(decode_vehicle_state(payload),
                                                vehicle.vehicle_id)
            except (ProtocolError, ValueError) as exc:
                self.malformed.record(vehicle.states.key, exc)
                continue
            vehicle.pose.publish(pose)
            vehicle.odom.publish(odom)
            vehicle.tf.publish(tf)
            vehicle.published += 1
            count += 1
        return count

    def run(self, stop: threading.Event) -> None:
        """Publish until ``stop`` is set."""
        streams = [v.states for v in self._vehicles]
        while not stop.is_set():
            self.poll()
            pause(streams, stop, self._clock)

    def close(self) -> None:
        """Withdraw the node and its publishers, undeclare the subscribers."""
        for vehicle in self._vehicles:
            vehicle.states.close()
        self.node.close()


def _domain(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"a ROS domain id is >= 0, got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    """``python -m canopy.ros2_bridge``: publish the ROS view until SIGTERM/SIGINT."""
    parser = argparse.ArgumentParser(prog="python -m canopy.ros2_bridge",
                                     description=__doc__.split("\n\n")[0] if __doc__ else None)
    add_common_arguments(parser)
    parser.add_argument("--ros-domain", type=_domain, default=0, metavar="N",
                        help="ROS domain id (default 0)")
    parser.add_argument("--max-rate", type=float, default=MAX_RATE_HZ, metavar="HZ",
                        help=f"states per vehicle and second of wall time (default "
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
    # A client of the router, not a peer like the other processes: the router then holds the
    # node's liveliness tokens and answers for them to every ROS node, also to one that has no
    # direct link to this process (with zenoh 1.10.2, a peer that reached the stack through the
    # router alone did not see another peer's tokens). --listen is therefore unused.
    session = open_session(ZenohConfig.for_client(args.zenoh_endpoint))
    try:
        bridge = Ros2Bridge(session, args.namespace, vehicle_ids,
                            domain_id=args.ros_domain, max_rate_hz=args.max_rate)
        token = session.liveliness().declare_token(keys.alive(PROCESS_NAME))
        logger.info("ROS 2 view of %s in domain %d (node /%s)", ", ".join(vehicle_ids),
                    args.ros_domain, NODE_NAME)
        try:
            bridge.run(stop)
        finally:
            token.undeclare()
            bridge.close()
        logger.info("ROS 2 view stopped: %s states published, %d malformed skipped",
                    bridge.published, bridge.malformed.count)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
