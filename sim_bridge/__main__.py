"""``python -m sim_bridge``: the vehicle process (PyBullet Crazyflie in lockstep over Zenoh)."""

from __future__ import annotations

import argparse
import logging
import math
import sys

from protocol.airframe import CRAZYFLIE_21
from protocol.codec import pack_map
from protocol.conditions import (
    DEFAULT_CONDITIONS,
    PRESETS,
    ConditionsFileError,
    load_conditions,
)
from protocol.process import (
    add_common_arguments,
    die_with_supervisor,
    install_stop_handlers,
    keys_from_args,
    setup_logging,
    zenoh_config_from_args,
)
from protocol.session import open_session
from sim_bridge.node import SimNode, SimNodeConfig
from sim_bridge.physics import SimConfig, VehicleSim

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
    parser.add_argument("--speed", type=parse_speed, default=1.0,
                        help="speed factor against the wall clock, or 'max' (default 1.0)")
    parser.add_argument("--forest", default=None, help="forest TOML file (default: no trunks)")
    parser.add_argument("--spawn", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=("X_M", "Y_M", "YAW_DEG"),
                        help="start on the ground at (x, y) ENU with this yaw (deg)")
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
    sim = VehicleSim(params=conditions.airframe.apply(CRAZYFLIE_21), forest=forest,
                     config=SimConfig(noise=conditions.noise, wind=conditions.wind,
                                      seed=args.seed))
    logger.info("flight conditions %s: %s", conditions.name, conditions.description)
    x_m, y_m, yaw_deg = args.spawn
    sim.reset((x_m, y_m, sim.rest_height_m), math.radians(yaw_deg))
    config = SimNodeConfig(speed=args.speed, stall_timeout_s=args.stall_timeout,
                           free_wheel=not args.no_free_wheel, max_steps=args.max_steps)
    keys = keys_from_args(args)
    session = open_session(zenoh_config_from_args(args, "sim_bridge"))
    try:
        node = SimNode(sim, session, keys, config, world_map=world_map)
        install_stop_handlers(node.stop)
        logger.info("sim_bridge up: vehicle %s, %d trunks, speed %s", keys.vehicle_id,
                    len(forest.trunks) if forest else 0,
                    "max" if args.speed is None else f"{args.speed:g}x")
        node.run()
        node.close()
    finally:
        session.close()
        sim.close()
    logger.info("sim_bridge stopped at step %d", sim.step_id)
    return 0


if __name__ == "__main__":
    sys.exit(main())
