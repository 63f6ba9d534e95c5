"""``python -m ground_station``: the operator-side process."""

from __future__ import annotations

import argparse
import logging
import sys

from ground_station.gateway import GatewayConfig, GatewayPortError
from ground_station.node import GroundStationNode
from protocol.process import (
    EXIT_CONFIG,
    add_common_arguments,
    add_state_dir_argument,
    die_with_supervisor,
    install_stop_handlers,
    keys_from_args,
    setup_logging,
    vehicle_state_dir_from_args,
    zenoh_config_from_args,
)
from protocol.session import open_session
from protocol.state_dir import StateFileError

logger = logging.getLogger("ground_station")


def main(argv: list[str] | None = None) -> int:
    """Run the ground-station process until SIGTERM/SIGINT."""
    parser = argparse.ArgumentParser(prog="python -m ground_station", description=__doc__)
    add_common_arguments(parser)
    parser.add_argument("--gcs-port", type=int, default=14550,
                        help="UDP port of the GCS profile (udpout, rate-limited; default 14550)")
    parser.add_argument("--api-port", type=int, default=14540,
                        help="UDP port of the API profile (udpout, full rate; default 14540)")
    parser.add_argument("--gcs-local-port", type=int, default=None,
                        help="the GCS link's own UDP port (default: an ephemeral one; PX4 "
                             "SITL uses 18570)")
    parser.add_argument("--api-local-port", type=int, default=None,
                        help="the API link's own UDP port (default: an ephemeral one; PX4 "
                             "SITL uses 14580)")
    parser.add_argument("--no-gateway", action="store_true", help="run no MAVLink UDP gateway")
    add_state_dir_argument(parser)
    parser.add_argument("--leg-budget", type=float, default=1.0,
                        help="cap on the planning of each mission leg, s (default 1.0)")
    parser.add_argument("--plan-seed", type=int, default=1, help="planner seed")
    parser.add_argument("--no-feedforward", dest="feedforward", action="store_false",
                        help="stream position + yaw only (mask 2552) instead of the reference "
                             "with its velocity and acceleration (mask 2048, the default)")
    args = parser.parse_args(argv)
    setup_logging(args.log_level, "ground_station")
    die_with_supervisor()
    keys = keys_from_args(args)
    session = open_session(zenoh_config_from_args(args, "ground_station"))
    try:
        state = vehicle_state_dir_from_args(args)
        secret = None
        if not args.no_gateway:
            try:
                secret = state.link_secret()
            except (OSError, StateFileError) as exc:
                logger.error("no local-link secret (%s): SETUP_SIGNING will be refused", exc)
        gateway = None if args.no_gateway else GatewayConfig(
            gcs_port=args.gcs_port, api_port=args.api_port,
            gcs_local_port=args.gcs_local_port, api_local_port=args.api_local_port,
            local_link_secret=secret)
        try:
            node = GroundStationNode(session, keys, gateway=gateway,
                                     plan_options={"leg_budget_s": args.leg_budget,
                                                   "seed": args.plan_seed},
                                     feedforward=args.feedforward, state=state)
        except GatewayPortError as exc:
            logger.error("cannot start: %s", exc.strerror)
            return EXIT_CONFIG
        install_stop_handlers(node.stop)
        logger.info("ground_station up: vehicle %s", keys.vehicle_id)
        node.run()
        node.close()
        if node.gateway is not None:
            logger.info("ground_station stopped; gateway %s daemon_frames_up=%d", " ".join(
                f"{k}={v}" for k, v in node.gateway.stats().items()), node.daemon.frames_up)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
