"""The autopilot's modes in the PX4 encoding of :mod:`protocol.px4`.

============ ========================= ===========================================
mode         PX4 (main, sub)           note
============ ========================= ===========================================
STANDBY      AUTO.LOITER (4, 3)        disarmed (base_mode says so)
IDLE         AUTO.LOITER (4, 3)        armed on the ground
TAKEOFF      AUTO.TAKEOFF (4, 2)
LOITER       AUTO.LOITER (4, 3)        HOLD
OFFBOARD     OFFBOARD (6, 0)
LAND         AUTO.LAND (4, 6)
RTL          AUTO.RTL (4, 5)
MISSION      AUTO.MISSION (4, 4)
============ ========================= ===========================================
"""

from __future__ import annotations

from onboard.autopilot import Mode
from protocol import px4

PX4_OF_MODE: dict[Mode, px4.Px4Mode] = {
    Mode.STANDBY: px4.PX4_AUTO_LOITER,
    Mode.IDLE: px4.PX4_AUTO_LOITER,
    Mode.TAKEOFF: px4.PX4_AUTO_TAKEOFF,
    Mode.LOITER: px4.PX4_AUTO_LOITER,
    Mode.OFFBOARD: px4.PX4_OFFBOARD,
    Mode.LAND: px4.PX4_AUTO_LAND,
    Mode.RTL: px4.PX4_AUTO_RTL,
    Mode.MISSION: px4.PX4_AUTO_MISSION,
}
"""The PX4 mode reported for each autopilot mode."""

MODE_OF_PX4: dict[px4.Px4Mode, Mode] = {
    px4.PX4_AUTO_TAKEOFF: Mode.TAKEOFF,
    px4.PX4_AUTO_LOITER: Mode.LOITER,
    px4.PX4_OFFBOARD: Mode.OFFBOARD,
    px4.PX4_AUTO_LAND: Mode.LAND,
    px4.PX4_AUTO_RTL: Mode.RTL,
    px4.PX4_AUTO_MISSION: Mode.MISSION,
}
"""The autopilot mode a requested (offered) PX4 mode switches to."""


def px4_custom_mode(mode: Mode) -> int:
    """HEARTBEAT ``custom_mode`` of a mode in the PX4 encoding."""
    return px4.encode_px4_custom_mode(PX4_OF_MODE[mode])


def decode_px4_custom_mode(custom_mode: int) -> Mode | None:
    """The mode a PX4 32-bit ``custom_mode`` (SET_MODE) asks for, None if not offered."""
    wanted = px4.supported_px4_mode(px4.decode_px4_custom_mode(custom_mode))
    return None if wanted is None else MODE_OF_PX4[wanted]


def decode_do_set_mode(
    base_mode: float, custom_main: float, custom_sub: float, *, profile: str = "px4"
) -> Mode | None:
    """The mode ``MAV_CMD_DO_SET_MODE`` params 1–3 ask for (see ``protocol.px4``)."""
    wanted = px4.decode_do_set_mode(base_mode, custom_main, custom_sub, profile=profile)
    return None if wanted is None else MODE_OF_PX4[wanted]


def heartbeat_fields(mode: Mode, armed: bool, crashed: bool,
                     booting: bool = False) -> tuple[int, int, int]:
    """(base_mode, custom_mode, system_status) of the HEARTBEAT, PX4 encoding (``booting``:
    no vehicle state seen yet, system_status BOOT)."""
    return (
        px4.heartbeat_base_mode(armed),
        px4_custom_mode(mode),
        px4.heartbeat_system_status(armed, crashed, booting),
    )
