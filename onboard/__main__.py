"""``python -m onboard``: the autopilot process (MAVLink system 1 on the vehicle side)."""

from __future__ import annotations

import argparse
import logging
import sys

from onboard.node import OnboardNode, hover_controller
from protocol.process import (
    add_common_arguments,
    die_with_supervisor,
    install_stop_handlers,
    keys_from_args,
    setup_logging,
    zenoh_config_from_args,
)
from protocol.session import open_session

logger = logging.getLogger("onboard")

CONTROLLERS = {"hover": hover_controller}


def build_parser() -> argparse.ArgumentParser:
    """The command line of the onboard process."""
    parser = argparse.ArgumentParser(prog="python -m onboard", description=__doc__)
    add_common_arguments(parser)
    parser.add_argument(
        "--controller",
        choices=sorted(CONTROLLERS),
        default="hover",
        help="onboard controller (default hover)",
    )
    parser.add_argument(
        "--answer-delay",
        type=float,
        default=0.0,
        help="artificial delay before each motor command, s (testing)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the onboard process until SIGTERM/SIGINT."""
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level, "onboard")
    die_with_supervisor()
    keys = keys_from_args(args)
    session = open_session(zenoh_config_from_args(args))
    try:
        node = OnboardNode(
            session, keys, CONTROLLERS[args.controller], answer_delay_s=args.answer_delay
        )
        install_stop_handlers(node.stop)
        logger.info("onboard up: vehicle %s, controller %s", keys.vehicle_id, args.controller)
        node.run()
        node.close()
        logger.info(
            "onboard stopped: %d states answered, %d rejected", node.answered, node.rejected_states
        )
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
