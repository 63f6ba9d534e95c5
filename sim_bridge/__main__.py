"""``python -m sim_bridge``: the vehicle process (PyBullet Crazyflie in lockstep over Zenoh)."""

from __future__ import annotations

import argparse
import logging
import math
from typing import TYPE_CHECKING

from protocol.airframe import CRAZYFLIE_21
from protocol.codec import pack_map
from protocol.conditions import (
    DEFAULT_CONDITIONS,
    PRESETS,
    ConditionsFileError,
    load_conditions,
)
from protocol.fleet import check_starts, default_row, fleet_vehicle_ids
from protocol.keys import DEFAULT_VEHICLE_ID, Keys
from protocol.process import (
    add_common_arguments,
    add_lockstep_argument,
    die_with_supervisor,
    exit_process,
    install_stop_handlers,
    keys_from_args,
    lockstep_link_config,
    setup_logging,
    zenoh_config_from_args,
)
from protocol.session import open_session
from sim_bridge.fleet_node import FleetNode
from sim_bridge.node import SimNode, SimNodeConfig
from sim_bridge.physics import FleetSim, SimConfig, VehicleSim

if TYPE_CHECKING:
    from protocol.airframe import VehicleParams
    from protocol.forest import Forest

logger = logging.getLogger("sim_bridge")


def parse_speed(text: str) -> float | None:
    """``max`` -> None (as fast as possible), else a positive float."""
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speed must be a positive number or 'max', "
                                         f"got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"--speed must be > 0 or 'max', got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command line of the vehicle process."""
    parser = argparse.ArgumentParser(prog="python -m sim_bridge", description=__doc__)
    add_common_arguments(parser)
    add_lockstep_argument(parser, "autopilot (the simulator listens)")
    parser.add_argument("--speed", type=parse_speed, default=1.0,
                        help="speed factor against the wall clock, or 'max' (default 1.0)")
    parser.add_argument("--forest", default=None, help="forest TOML file (default: no trunks)")
    parser.add_argument("--spawn", type=float, nargs=3, action="append", default=None,
                        metavar=("X_M", "Y_M", "YAW_DEG"),
                        help="start on the ground at (x, y) ENU with this yaw (deg); with "
                             "--vehicles N: once per vehicle, in order, or once for the first "
                             "of a row (protocol/fleet.py; default 0 0 0)")
    parser.add_argument("--vehicles", type=int, default=1, metavar="N",
                        help="simulate N vehicles cf1 … cfN in one world, in lockstep "
                             "(default 1: the one --vehicle-id)")
    parser.add_argument("--stall-timeout", type=float, default=1.0,
                        help="wall-clock seconds without a motor command before a stall is "
                             "reported (default 1.0)")
    parser.add_argument("--no-free-wheel", action="store_true",
                        help="wait at step 0 for the first command instead of free-wheeling")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after N ticks")
    parser.add_argument("--seed", type=int, default=0, help="seed of noise and gusts")
    parser.add_argument("--conditions", default=DEFAULT_CONDITIONS, metavar="NAME|FILE.toml",
                        help=f"flight conditions: {', '.join(PRESETS)} or a TOML file "
                             f"(default {DEFAULT_CONDITIONS}); see protocol/conditions.py")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the vehicle process until SIGTERM/SIGINT."""
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level, "sim_bridge")
    die_with_supervisor()
    link_config = lockstep_link_config(args, listen=True)
    forest = None
    world_map = None
    if args.forest:
        from protocol.forest import ForestFileError, forest_to_map, load_forest

        try:
            forest = load_forest(args.forest)
        except (ForestFileError, OSError) as exc:
            logger.error("cannot load forest: %s", exc)
            return 2
        world_map = pack_map(forest_to_map(forest))
    try:
        conditions = load_conditions(args.conditions)
    except ConditionsFileError as exc:
        logger.error("%s", exc)
        return 2
    sim_config = SimConfig(noise=conditions.noise, wind=conditions.wind, seed=args.seed)
    logger.info("flight conditions %s: %s", conditions.name, conditions.description)
    config = SimNodeConfig(speed=args.speed, stall_timeout_s=args.stall_timeout,
                           free_wheel=not args.no_free_wheel, max_steps=args.max_steps)
    if args.vehicles != 1:
        return _run_fleet(args, conditions.airframe.apply(CRAZYFLIE_21), forest,
                          world_map=world_map, sim_config=sim_config, config=config)
    if args.spawn is not None and len(args.spawn) > 1:
        logger.error("--spawn given %d times for one vehicle", len(args.spawn))
        return 2
    sim = VehicleSim(params=conditions.airframe.apply(CRAZYFLIE_21), forest=forest,
                     config=sim_config)
    x_m, y_m, yaw_deg = args.spawn[0] if args.spawn else (0.0, 0.0, 0.0)
    sim.reset((x_m, y_m, sim.rest_height_m), math.radians(yaw_deg))
    keys = keys_from_args(args)
    session = open_session(zenoh_config_from_args(args, "sim_bridge"))
    link = None
    try:
        link = None if link_config is None else open_session(link_config)
        node = SimNode(sim, session, keys, config, world_map=world_map, link=link)
        install_stop_handlers(node.stop)
        logger.info("sim_bridge up: vehicle %s, %d trunks, speed %s, lockstep %s",
                    keys.vehicle_id, len(forest.trunks) if forest else 0,
                    "max" if args.speed is None else f"{args.speed:g}x",
                    "over the bus" if link_config is None
                    else f"on the link {link_config.listen[0]}")
        node.run()
        node.close()
    finally:
        if link is not None:
            link.close()
        session.close()
        sim.close()
    logger.info("sim_bridge stopped at step %d", sim.step_id)
    return 0


def _run_fleet(args: argparse.Namespace, params: VehicleParams, forest: Forest | None, *,
               world_map: bytes | None, sim_config: SimConfig, config: SimNodeConfig) -> int:
    """``--vehicles N``: N vehicles ``cf1`` … ``cfN`` in one world (:class:`FleetNode`)."""
    try:
        ids = fleet_vehicle_ids(args.vehicles)
        spawns = args.spawn or [(0.0, 0.0, 0.0)]
        starts = (default_row(args.vehicles, tuple(spawns[0])) if len(spawns) == 1
                  else check_starts(spawns, args.vehicles))
    except ValueError as exc:
        logger.error("%s", exc)
        return 2
    if args.vehicle_id not in (DEFAULT_VEHICLE_ID, ids[0]):
        logger.error("--vehicle-id %s with --vehicles %d: a fleet's vehicles are %s … %s",
                     args.vehicle_id, args.vehicles, ids[0], ids[-1])
        return 2
    fleet = FleetSim(ids, params, forest, sim_config)
    fleet.reset([(x, y, math.radians(yaw)) for x, y, yaw in starts])
    all_keys = [Keys(namespace=args.namespace, vehicle_id=vid) for vid in ids]
    session = open_session(zenoh_config_from_args(args, "sim_bridge"))
    try:
        node = FleetNode(fleet, session, all_keys, config, world_map=world_map)
        install_stop_handlers(node.stop)
        logger.info("sim_bridge up: %d vehicles %s at %s, %d trunks, speed %s", len(ids),
                    ", ".join(ids), ", ".join(f"({x:g}, {y:g}, {yaw:g}°)" for x, y, yaw in starts),
                    len(forest.trunks) if forest else 0,
                    "max" if args.speed is None else f"{args.speed:g}x")
        node.run()
        node.close()
    finally:
        session.close()
        fleet.close()
    logger.info("sim_bridge stopped at step %d", node.step_id)
    return 0


if __name__ == "__main__":
    exit_process(main())
