"""Flight events in the MAVLink downlink: what the flight log and the live views call an event.

An event is ``(kind, text)``:

- ``statustext``: a STATUSTEXT of the autopilot, its text (NULs stripped);
- ``mode``: the autopilot's HEARTBEAT (component 1) reports another PX4 custom mode,
  ``px4 main <main> sub <sub>``;
- ``armed``: its HEARTBEAT reports another arming state, ``armed`` or ``disarmed``.

The first HEARTBEAT reports both its mode and arming state. Events carry no time: each
consumer stamps them with the sim time of the vehicle state it saw last.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2

from protocol.px4 import decode_px4_custom_mode, is_armed, parse_selected

Event = tuple[str, str]
"""(kind, text)."""

EVENT_MSG_IDS = frozenset((mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_STATUSTEXT))
"""The messages events come from; the others of the downlink are not parsed."""


class DownlinkEvents:
    """Turns ``mavlink/down`` samples (raw MAVLink 2 frames) into events.

    The parser is robust: bytes that are not a valid frame are skipped, not raised.
    """

    def __init__(self) -> None:
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._mode: int | None = None
        self._armed: bool | None = None

    def feed(self, payload: bytes) -> list[Event]:
        """The events in one downlink sample (most samples have none).

        Raises:
            pymavlink's ``MAVError``: A frame that cannot be decoded even robustly.
        """
        events: list[Event] = []
        for msg in parse_selected(self._parser, payload, EVENT_MSG_IDS):
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                raw = msg.text
                text = raw if isinstance(raw, str) else raw.decode("utf-8", "replace")
                events.append(("statustext", text.rstrip("\0")))
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                armed = is_armed(msg.base_mode)
                if msg.custom_mode != self._mode:
                    self._mode = msg.custom_mode
                    main, sub = decode_px4_custom_mode(msg.custom_mode)
                    events.append(("mode", f"px4 main {main} sub {sub}"))
                if armed != self._armed:
                    self._armed = armed
                    events.append(("armed", "armed" if armed else "disarmed"))
        return events
