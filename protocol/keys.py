"""The Zenoh key-expression table: every key the stack uses, built in one place.

No process writes a key string by hand; each asks :class:`Keys` for it. The namespace
(default ``canopy``) and the vehicle id (default ``cf1``) are the two parameters, so a
test can isolate itself with a unique namespace.

Keys (``<ns>`` namespace, ``<vid>`` vehicle id):

- ``<ns>/<vid>/vehicle/state``: sim_bridge -> onboard, recorder; msgpack VehicleState, 100 Hz:
  the odometry the autopilot flies on (with the flight conditions' noise).
- ``<ns>/<vid>/vehicle/truth``: sim_bridge -> recorder, metrics; msgpack VehicleState, 100 Hz:
  the ground truth of the same tick.
- ``<ns>/<vid>/gs/reference``: ground_station -> recorder; msgpack map, the planned reference
  before any shaping, each time the ground station samples it.
- ``<ns>/<vid>/vehicle/motors``: onboard -> sim_bridge; msgpack MotorCommand, one per state.
- ``<ns>/<vid>/mavlink/up``: ground side -> onboard; one raw MAVLink 2 frame per sample.
- ``<ns>/<vid>/mavlink/down``: onboard -> ground side; one raw MAVLink 2 frame per sample.
- ``<ns>/<vid>/mavlink/local``: the UDP gateway -> onboard; a ``SETUP_SIGNING`` frame a tool
  sent on the gateway's loopback link, tagged with the host's local-link secret
  (:mod:`protocol.state_dir`); the only place onboard takes ``SETUP_SIGNING`` from.
- ``<ns>/<vid>/world``: sim_bridge queryable; msgpack forest map, on request.
- ``<ns>/gs/mission``: ground_station queryable; msgpack request map, on request.
- ``<ns>/<vid>/alive/<process>``: liveliness tokens.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_NAMESPACE = "canopy"
DEFAULT_VEHICLE_ID = "cf1"
PROCESS_NAMES = ("sim_bridge", "onboard", "ground_station")

_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


def _check_chunk(what: str, value: str) -> str:
    if not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} must be letters, digits, '_' or '-' (one key chunk)")
    return value


@dataclass(frozen=True, slots=True)
class Keys:
    """Key expressions for one vehicle in one namespace."""

    namespace: str = DEFAULT_NAMESPACE
    vehicle_id: str = DEFAULT_VEHICLE_ID

    def __post_init__(self) -> None:
        """Validate both parts as single key chunks (no '/', '*', '$', '?' or '#')."""
        _check_chunk("namespace", self.namespace)
        _check_chunk("vehicle id", self.vehicle_id)

    @property
    def _vehicle(self) -> str:
        return f"{self.namespace}/{self.vehicle_id}"

    @property
    def vehicle_state(self) -> str:
        """sim_bridge -> onboard: msgpack VehicleState each tick."""
        return f"{self._vehicle}/vehicle/state"

    @property
    def vehicle_truth(self) -> str:
        """sim_bridge -> recorder: msgpack VehicleState, the ground truth of each tick."""
        return f"{self._vehicle}/vehicle/truth"

    @property
    def gs_reference(self) -> str:
        """ground_station -> recorder: the planned reference (msgpack map) as sampled."""
        return f"{self._vehicle}/gs/reference"

    @property
    def vehicle_motors(self) -> str:
        """onboard -> sim_bridge: msgpack MotorCommand answering each state."""
        return f"{self._vehicle}/vehicle/motors"

    @property
    def mavlink_up(self) -> str:
        """Ground side -> onboard: one raw MAVLink 2 frame per sample."""
        return f"{self._vehicle}/mavlink/up"

    @property
    def mavlink_down(self) -> str:
        """Onboard -> ground side: one raw MAVLink 2 frame per sample; its attachment, once the
        autopilot has a state, the sim time of the tick that sent it
        (:func:`protocol.codec.encode_sim_stamp`)."""
        return f"{self._vehicle}/mavlink/down"

    @property
    def mavlink_local(self) -> str:
        """UDP gateway -> onboard: a tagged SETUP_SIGNING from the gateway's loopback link."""
        return f"{self._vehicle}/mavlink/local"

    @property
    def world(self) -> str:
        """sim_bridge queryable: the forest map (msgpack)."""
        return f"{self._vehicle}/world"

    @property
    def mission(self) -> str:
        """ground_station queryable: mission submit / status / abort."""
        return f"{self.namespace}/gs/mission"

    @property
    def vehicle_all(self) -> str:
        """Key expression matching every data key of this vehicle (recorders, tools)."""
        return f"{self._vehicle}/**"

    def alive(self, process: str) -> str:
        """Liveliness token of one process (``sim_bridge``, ``onboard``, ``ground_station``)."""
        return f"{self._vehicle}/alive/{_check_chunk('process', process)}"

    @property
    def alive_all(self) -> str:
        """Key expression matching every process's liveliness token of this vehicle."""
        return f"{self._vehicle}/alive/*"

    @staticmethod
    def process_of_alive_key(key: str) -> str:
        """The process name at the end of a liveliness key."""
        return key.rsplit("/", 1)[-1]
