"""The onboard MAVLink 2 endpoint, one module per job.

- :mod:`~onboard.mavlink.endpoint` — :class:`MavlinkEndpoint`, the glue: decoding, signing,
  stream pacing, message dispatch;
- :mod:`~onboard.mavlink.telemetry` — stream ids and rates, pure state → message fields;
- :mod:`~onboard.mavlink.commands` — the COMMAND_LONG/INT dispatch table;
- :mod:`~onboard.mavlink.params` — the one parameter table (PARAM read and write);
- :mod:`~onboard.mavlink.setpoints` — offboard setpoint → world ENU;
- :mod:`~onboard.mavlink.services` — parameters, TIMESYNC, FTP, the mission handlers;
- :mod:`~onboard.mavlink.mission` — the mission protocol's pure core and item → world steps;
- :mod:`~onboard.mavlink.modes` — autopilot modes in the PX4 encoding;
- :mod:`~onboard.mavlink.config` — settings and counters.

The wire profile itself (mode numbers, masks, command ids, the crash signal) is
:mod:`protocol.px4`.
"""

from onboard.mavlink.config import EndpointConfig, EndpointStats, signing_key_from_passphrase
from onboard.mavlink.endpoint import MavlinkEndpoint
from onboard.mavlink.telemetry import CAPABILITIES, DEFAULT_STREAM_INTERVALS_S

__all__ = [
    "CAPABILITIES",
    "DEFAULT_STREAM_INTERVALS_S",
    "EndpointConfig",
    "EndpointStats",
    "MavlinkEndpoint",
    "signing_key_from_passphrase",
]
