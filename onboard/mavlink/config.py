"""Settings and counters of the onboard MAVLink endpoint."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

from onboard.mavlink.telemetry import DEFAULT_STREAM_INTERVALS_S
from protocol.geodetic import PX4_SITL_ORIGIN

Frames = list[bytes]


@dataclass(frozen=True, slots=True)
class EndpointConfig:
    """Settings of the MAVLink endpoint.

    Attributes:
        system_id: Our MAVLink system id.
        component_id: Our component id (1: the autopilot, the only one GCSs accept).
        origin_lat_deg: Geodetic latitude of the world origin, deg.
        origin_lon_deg: Geodetic longitude of the world origin, deg.
        origin_alt_m: Altitude AMSL of the world origin (ENU z = 0, the ground), m.
        signing_key: 32-byte MAVLink 2 signing key (None: no signing).
        unsigned_allowed_ids: Message ids accepted unsigned while signing is on.
        stream_intervals_s: Default wall-clock interval per streamed message id, s.
        statustext_min_interval_s: Least wall time between two of the endpoint's own
            rejection STATUSTEXTs (autopilot events are never dropped), s.
    """

    system_id: int = 1
    component_id: int = 1
    origin_lat_deg: float = PX4_SITL_ORIGIN.lat_deg
    origin_lon_deg: float = PX4_SITL_ORIGIN.lon_deg
    origin_alt_m: float = PX4_SITL_ORIGIN.alt_m
    signing_key: bytes | None = None
    unsigned_allowed_ids: frozenset[int] = frozenset()
    stream_intervals_s: Mapping[int, float] = field(
        default_factory=lambda: dict(DEFAULT_STREAM_INTERVALS_S)
    )
    statustext_min_interval_s: float = 1.0

    def __post_init__(self) -> None:
        """Validate ids, origin and key."""
        if not (1 <= self.system_id <= 255 and 1 <= self.component_id <= 255):
            raise ValueError("EndpointConfig: system_id and component_id must be in 1..255")
        if not (-90.0 <= self.origin_lat_deg <= 90.0 and -180.0 <= self.origin_lon_deg <= 180.0):
            raise ValueError("EndpointConfig: origin latitude/longitude out of range")
        if not math.isfinite(self.origin_alt_m):
            raise ValueError("EndpointConfig.origin_alt_m must be finite")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("EndpointConfig.signing_key must be 32 bytes")
        unknown = set(self.stream_intervals_s) - set(DEFAULT_STREAM_INTERVALS_S)
        if unknown:
            raise ValueError(f"EndpointConfig.stream_intervals_s: not streamable: {unknown}")


@dataclass(slots=True)
class EndpointStats:
    """Counters of the endpoint (the SYS_STATUS drop counters come from these).

    Attributes:
        received: Frames fed to ``MavlinkEndpoint.on_frame``.
        handled: Frames decoded and acted on (or deliberately ignored).
        undecodable: Not a frame, wrong length, bad CRC (SYS_STATUS ``errors_count1``).
        unknown: Valid frame of a message id outside the dialect (``errors_count2``).
        bad_signature: Unsigned or wrongly signed while signing is required (``errors_count3``).
        invalid: Decoded but a required number is non-finite or out of range
            (``errors_count4``).
        not_for_us: Addressed to another system/component (not a drop).
        rejected_setpoints: Setpoints with an unsupported mask/frame or refused by the autopilot.
        rejected_params: PARAM_SETs refused (unknown id, wrong type, out of range); each is
            answered with the unchanged PARAM_VALUE (an unknown id with a STATUSTEXT only).
        setup_signing_refused: SETUP_SIGNINGs that did not come over the gateway's loopback
            link (:data:`protocol.keys.Keys.mavlink_local` with a valid tag).
        local_link_refused: Payloads on the local link with a wrong tag (or no secret),
            refused unread (so ``received == handled + dropped + local_link_refused``).
        persist_errors: Parameter or signing-key writes to the state directory that failed
            (the change still applies to the running autopilot).
        sent: Frames returned for sending.
    """

    received: int = 0
    handled: int = 0
    undecodable: int = 0
    unknown: int = 0
    bad_signature: int = 0
    invalid: int = 0
    not_for_us: int = 0
    rejected_setpoints: int = 0
    rejected_params: int = 0
    setup_signing_refused: int = 0
    local_link_refused: int = 0
    persist_errors: int = 0
    sent: int = 0

    @property
    def dropped(self) -> int:
        """Frames dropped as bad input (undecodable + unknown + bad signature + invalid)."""
        return self.undecodable + self.unknown + self.bad_signature + self.invalid


class Persistence(Protocol):
    """Where the endpoint keeps what a GCS set, across restarts (the state directory).

    Both methods raise OSError when the write fails; the endpoint counts and logs it.
    """

    def save_param(self, name: str, value: float) -> None:
        """Persist one parameter a GCS set (PARAM_SET accepted)."""

    def save_signing(self, key: bytes | None, initial_timestamp: int) -> None:
        """Persist the signing key a SETUP_SIGNING set (None: signing turned off)."""


def signing_key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key MAVProxy derives from a passphrase: SHA-256 of it."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()
