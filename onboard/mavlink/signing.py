"""MAVLink 2 signing of the onboard endpoint: the signature check and the signing clock.

A signed MAVLink 2 frame ends in a 13-byte block: ``link_id`` (1), ``timestamp`` (6, units of
10 µs since 2015-01-01T00:00:00Z) and ``signature`` (6), the first 6 bytes of
``SHA-256(secret_key + frame up to and including the timestamp)`` (mavlink.io, "Message
signing"). :func:`signature_ok` checks it in constant time (:func:`hmac.compare_digest`), so
the time a refusal takes says nothing about how many bytes of a forged signature were right.
"""

from __future__ import annotations

import hashlib
import hmac

from pymavlink.dialects.v20 import common as mavlink

from protocol.px4 import signing_timestamp

__all__ = ["SIGNATURE_BLOCK_LEN", "is_signed", "signature_ok", "signing_timestamp"]

SIGNATURE_BLOCK_LEN = 13
"""link id (1) + timestamp (6) + signature (6), bytes."""

_MIN_SIGNED_LEN = 12 + SIGNATURE_BLOCK_LEN  # header 10 + CRC 2 + signature block


def is_signed(frame: bytes) -> bool:
    """True if ``frame`` is a MAVLink 2 frame with the signed flag."""
    return len(frame) >= 3 and frame[0] == mavlink.PROTOCOL_MARKER_V2 \
        and bool(frame[2] & mavlink.MAVLINK_IFLAG_SIGNED)


def signature_ok(key: bytes, frame: bytes) -> bool:
    """True if ``frame`` is signed and its signature is right for ``key`` (constant time).

    Only the signature is checked here; the timestamp (replay) check is pymavlink's, which
    runs after this one.

    Args:
        key: The 32-byte secret key.
        frame: One whole MAVLink 2 frame.
    """
    if not is_signed(frame) or len(frame) < _MIN_SIGNED_LEN:
        return False
    expected = hashlib.sha256(key + frame[:-6]).digest()[:6]
    return hmac.compare_digest(expected, frame[-6:])

