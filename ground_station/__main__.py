"""``python -m ground_station``: the operator-side process."""

from __future__ import annotations

import argparse
import logging

import zenoh

from ground_station.gateway import GatewayConfig, GatewayPortError, MavlinkUdpGateway
from ground_station.node import GroundStationNode
from protocol.fleet import API_PORT_BASE, GCS_PORT, api_port, fleet_vehicle_ids
from protocol.keys import Keys
from protocol.process import (
    EXIT_CONFIG,
    add_common_arguments,
    add_state_dir_argument,
    die_with_supervisor,
    exit_process,
    install_stop_handlers,
    keys_from_args,
    setup_logging,
    vehicle_state_dir_from_args,
    zenoh_config_from_args,
)
from protocol.session import open_session
from protocol.state_dir import StateFileError, VehicleStateDir, default_state_dir

logger = logging.getLogger("ground_station")


def main(argv: list[str] | None = None) -> int:
    """Run the ground-station process until SIGTERM/SIGINT."""
    parser = argparse.ArgumentParser(prog="python -m ground_station", description=__doc__)
    add_common_arguments(parser)
    parser.add_argument("--gcs-port", type=int, default=GCS_PORT,
                        help=f"UDP port of the GCS profile (udpout, rate-limited; default "
                             f"{GCS_PORT}); shared by a fleet's vehicles, told apart by system id")
    parser.add_argument("--api-port", type=int, default=API_PORT_BASE,
                        help=f"UDP port of the API profile (udpout, full rate; default "
                             f"{API_PORT_BASE}); vehicle k of a fleet: this + k - 1")
    parser.add_argument("--vehicles", type=int, default=1, metavar="N",
                        help="a fleet cf1 … cfN: relay every vehicle's MAVLink (API link of "
                             "vehicle k on --api-port + k - 1, every GCS link to --gcs-port); "
                             "the mission daemon flies a fleet mission of N vehicles with all, "
                             "others with --vehicle-id (default 1)")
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
    try:
        fleet_ids = fleet_vehicle_ids(args.vehicles)
        if not args.no_gateway:
            api_port(args.vehicles, args.api_port)  # the fleet's last port exists
    except ValueError as exc:
        parser.error(f"--vehicles {args.vehicles}: {exc}")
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
                                     feedforward=args.feedforward, state=state,
                                     gcs_fleet=tuple(Keys(args.namespace, vid)
                                                     for vid in fleet_ids
                                                     if vid != keys.vehicle_id
                                                     and args.vehicles > 1),
                                     fleet=_fleet_keys(args.namespace, fleet_ids,
                                                       keys.vehicle_id))
        except GatewayPortError as exc:
            logger.error("cannot start: %s", exc.strerror)
            return EXIT_CONFIG
        fleet_gateways: list[MavlinkUdpGateway] = []
        if not args.no_gateway and args.vehicles > 1:
            try:
                fleet_gateways = _fleet_gateways(session, args, fleet_ids, keys.vehicle_id)
            except GatewayPortError as exc:
                node.close()
                logger.error("cannot start: %s", exc.strerror)
                return EXIT_CONFIG
        install_stop_handlers(node.stop)
        logger.info("ground_station up: vehicle %s", keys.vehicle_id)
        node.run()
        node.close()
        for extra in fleet_gateways:
            extra.close()
        if node.gateway is not None:
            logger.info("ground_station stopped; gateway %s daemon_frames_up=%d", " ".join(
                f"{k}={v}" for k, v in node.gateway.stats().items()), node.daemon.frames_up)
    finally:
        session.close()
    return 0


def _fleet_keys(namespace: str, fleet_ids: tuple[str, ...], own: str) -> tuple[Keys, ...]:
    """Every vehicle's keys for the mission daemon, cf1 … cfN (empty for one vehicle, or when
    the daemon's own vehicle is not cf1: it then flies no fleet missions)."""
    if len(fleet_ids) < 2:
        return ()
    if own != fleet_ids[0]:
        logger.warning("--vehicle-id %s is not %s: fleet missions will be refused", own,
                       fleet_ids[0])
        return ()
    return tuple(Keys(namespace, vid) for vid in fleet_ids)


def _fleet_gateways(session: zenoh.Session, args: argparse.Namespace,
                    fleet_ids: tuple[str, ...], own: str) -> list[MavlinkUdpGateway]:
    """A UDP gateway for every vehicle of the fleet but ``own`` (the node's): vehicle k's API
    link on ``--api-port + k - 1`` (its GCS traffic goes through the node's gateway's shared
    GCS link, see :mod:`ground_station.gateway`)."""
    gateways: list[MavlinkUdpGateway] = []
    try:
        for k, vid in enumerate(fleet_ids, start=1):
            if vid == own:
                continue
            state = VehicleStateDir(args.state_dir if args.state_dir is not None
                                    else default_state_dir(), args.namespace, vid)
            try:
                secret: bytes | None = state.link_secret()
            except (OSError, StateFileError) as exc:
                logger.error("%s: no local-link secret (%s): SETUP_SIGNING will be refused",
                             vid, exc)
                secret = None
            # The GCS link is vehicle 1's, shared (gcs_fleet): API link only here.
            gateways.append(MavlinkUdpGateway(session, Keys(args.namespace, vid), GatewayConfig(
                gcs_port=None, api_port=api_port(k, args.api_port),
                local_link_secret=secret)))
    except GatewayPortError:
        for gateway in gateways:
            gateway.close()
        raise
    return gateways


if __name__ == "__main__":
    exit_process(main())
