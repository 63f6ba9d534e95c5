"""``python -m onboard``: the autopilot process (MAVLink system 1, or ``--system-id``; component 1).

Runs the autopilot state machine with the selected controller in lockstep with the sim and
serves MAVLink on ``mavlink/up`` / ``mavlink/down``. ``--param NAME=VALUE`` sets any MAVLink
parameter at start-up (e.g. ``COM_DL_LOSS_T=0`` to turn the GCS-loss failsafe off, or longer
timeouts when the sim runs faster than real time: they count sim time).

What a GCS set (PARAM_SET, SETUP_SIGNING) is kept in the vehicle's folder of the state
directory (``--state-dir``, default ``$XDG_STATE_HOME/canopy``) and applied again at the
next start; ``--param`` and ``--signing-key-file`` win over what is kept there.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from collections.abc import Callable
from pathlib import Path

from onboard.autopilot import Autopilot
from onboard.controllers.base import Controller
from onboard.controllers.pid import CascadedPidController
from onboard.mavlink import EndpointConfig, MavlinkEndpoint, signing_key_from_passphrase
from onboard.mavlink.persistence import restore
from onboard.node import OnboardNode
from protocol.process import (
    add_common_arguments,
    add_lockstep_argument,
    add_state_dir_argument,
    die_with_supervisor,
    exit_process,
    install_stop_handlers,
    keys_from_args,
    lockstep_link_config,
    setup_logging,
    vehicle_state_dir_from_args,
    zenoh_config_from_args,
)
from protocol.session import open_session

logger = logging.getLogger("onboard")


def _rl(policy: str | None = None) -> tuple[Controller, Controller | None]:
    """An RL policy (default: the shipped one), the classical controller as backup."""
    from onboard.policy import DEFAULT_POLICY, Policy, RlController, policy_path

    return (RlController(Policy.load(policy_path(policy or DEFAULT_POLICY))),
            CascadedPidController())


def _pid(policy: str | None = None) -> tuple[Controller, Controller | None]:
    """The classical cascaded controller alone (it is its own fallback: faults → LAND)."""
    return CascadedPidController(), None


CONTROLLERS: dict[str, Callable[[str | None], tuple[Controller, Controller | None]]] = {
    "rl": _rl, "pid": _pid}
"""``--controller`` name → factory of (primary, fallback) controllers, given ``--policy``."""


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip().upper(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: value {value!r} is not a number") from None


def build_parser() -> argparse.ArgumentParser:
    """The command line of the onboard process."""
    parser = argparse.ArgumentParser(prog="python -m onboard", description=__doc__)
    add_common_arguments(parser)
    add_lockstep_argument(parser, "simulator (the autopilot connects)")
    parser.add_argument(
        "--controller",
        choices=sorted(CONTROLLERS),
        default="rl",
        help="onboard controller: rl (the shipped policy, the classical controller as "
        "runtime-assurance backup; default) or pid (the classical cascaded controller)",
    )
    parser.add_argument(
        "--policy",
        default=None,
        metavar="NAME|FILE",
        help="the RL policy: a shipped one by name (paper_track, paper_hover) or a .pt file "
        "(default paper_track)",
    )
    parser.add_argument(
        "--answer-delay",
        type=float,
        default=0.0,
        help="artificial delay before each motor command, s (testing)",
    )
    parser.add_argument(
        "--origin",
        type=float,
        nargs=3,
        default=None,
        metavar=("LAT_DEG", "LON_DEG", "ALT_M"),
        help="geodetic origin of the world frame (default 47.397742 8.545594 488.0)",
    )
    parser.add_argument(
        "--signing-key-file",
        type=Path,
        default=None,
        help="file holding a MAVLink 2 signing passphrase (key = SHA-256 of it, as MAVProxy); "
        "unsigned or wrongly signed input is then dropped",
    )
    parser.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a MAVLink parameter at start-up (repeatable)",
    )
    parser.add_argument(
        "--system-id",
        type=int,
        default=1,
        help="our MAVLink system id, 1..255 (default 1; vehicle k of a fleet: k)",
    )
    add_state_dir_argument(parser)
    parser.add_argument(
        "--no-world-geofence",
        action="store_true",
        help="keep the default geofence instead of the sim world's bounds",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the onboard process until SIGTERM/SIGINT."""
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.log_level, "onboard")
    die_with_supervisor()
    link_config = lockstep_link_config(args, listen=False)
    keys = keys_from_args(args)
    if not 1 <= args.system_id <= 255:
        parser.error(f"--system-id must be in 1..255, got {args.system_id}")
    config_kw: dict[str, object] = {"system_id": args.system_id}
    if args.origin is not None:
        lat, lon, alt = args.origin
        config_kw.update(origin_lat_deg=lat, origin_lon_deg=lon, origin_alt_m=alt)
    if args.signing_key_file is not None:
        try:
            passphrase = args.signing_key_file.read_text().strip()
        except OSError as exc:
            parser.error(f"cannot read --signing-key-file: {exc}")
        config_kw["signing_key"] = signing_key_from_passphrase(passphrase)
    try:
        primary, fallback = CONTROLLERS[args.controller](args.policy)
    except (FileNotFoundError, ValueError) as exc:
        logger.error("cannot load the policy: %s", exc)
        return 2
    autopilot = Autopilot(primary, fallback)
    pids = [c for c in (primary, fallback) if isinstance(c, CascadedPidController)]
    endpoint = MavlinkEndpoint(
        autopilot, EndpointConfig(**config_kw), pid_controllers=pids, t_wall_s=time.time()  # type: ignore[arg-type]
    )
    state = vehicle_state_dir_from_args(args)
    restore(endpoint, state, restore_signing="signing_key" not in config_kw)
    for name, value in args.param:
        try:
            endpoint.set_param(name, value)
        except (KeyError, ValueError) as exc:
            parser.error(f"--param {name}={value}: {exc}")
    session = open_session(zenoh_config_from_args(args, "onboard"))
    link = None
    try:
        link = None if link_config is None else open_session(link_config)
        node = OnboardNode(
            session,
            keys,
            autopilot,
            endpoint,
            answer_delay_s=args.answer_delay,
            geofence_from_world=not args.no_world_geofence,
            link=link,
        )
        install_stop_handlers(node.stop)
        logger.info(
            "onboard up: vehicle %s (MAVLink system %d), controller %s, signing %s, state %s, "
            "lockstep %s",
            keys.vehicle_id, args.system_id, args.controller,
            "on" if endpoint.signing_key else "off", state.path,
            "over the bus" if link_config is None else f"on the link {link_config.connect[0]}",
        )
        node.run()
        node.close()
        st = endpoint.stats
        logger.info(
            "onboard stopped: %d states answered, %d rejected; MAVLink %d frames in "
            "(%d dropped), %d out; %s",
            node.answered, node.rejected_states, st.received, st.dropped, node.frames_sent,
            " ".join(f"{k}={v}" for k, v in dataclasses.asdict(st).items()),
        )
    finally:
        if link is not None:
            link.close()
        session.close()
    return 0


if __name__ == "__main__":
    exit_process(main())
