"""The contract between canopy's processes.

Everything that crosses a process boundary is defined here and only here: message
dataclasses (:mod:`protocol.messages`), their msgpack codec (:mod:`protocol.codec`),
the Zenoh key-expression table (:mod:`protocol.keys`), session configuration
(:mod:`protocol.session`), the forest map format (:mod:`protocol.forest`), the flight
conditions (:mod:`protocol.conditions`), the airframe (:mod:`protocol.airframe`), the
ENU/NED frame conversions and rotations (:mod:`protocol.frames`), the MAVLink/PX4 profile
(:mod:`protocol.px4`) and the offboard setpoint radii (:mod:`protocol.setpoints`). It also
holds the small shared helpers every package may use, such as the git revision stamped into
run reports and training metadata (:mod:`protocol.provenance`).

Dependency rule: this package imports nothing else of the project.
"""

from protocol.errors import ProtocolError

__all__ = ["ProtocolError"]
