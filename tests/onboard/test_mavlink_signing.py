"""MAVLink 2 signing on the onboard endpoint: the constant-time check, SETUP_SIGNING from the
local link only, and what the endpoint hands to its persistence."""

from __future__ import annotations

import hmac

import pytest
from pymavlink.dialects.v20 import common as mavlink

from onboard.autopilot import Autopilot, AutopilotConfig
from onboard.controllers.pid import CascadedPidController
from onboard.mavlink import MavlinkEndpoint, signing, signing_key_from_passphrase
from protocol.messages import VehicleState
from protocol.px4 import signing_timestamp
from protocol.state_dir import tag_local_frame

WALL0 = 1.75e9
KEY = signing_key_from_passphrase("canopy signing test")
SECRET = bytes(range(32))


class Gcs:
    """Encodes frames as a ground station (255/190), optionally signed."""

    def __init__(self, key: bytes | None = None, link_id: int = 1) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = signing_timestamp(WALL0)

    def frame(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def arm(self) -> bytes:
        return self.frame(self.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))

    def setup_signing(self, key: bytes, stamp: int = 0, target: int = 1) -> bytes:
        return self.frame(self.mav.setup_signing_encode(target, 1, list(key), stamp))

    def decode(self, frames: list[bytes]) -> list[mavlink.MAVLink_message]:
        return [self.mav.decode(bytearray(f)) for f in frames]


class FakePersistence:
    def __init__(self, fail: bool = False) -> None:
        self.params: dict[str, float] = {}
        self.signing: list[tuple[bytes | None, int]] = []
        self.fail = fail

    def save_param(self, name: str, value: float) -> None:
        if self.fail:
            raise OSError(28, "No space left on device")
        self.params[name] = value

    def save_signing(self, key: bytes | None, initial_timestamp: int) -> None:
        if self.fail:
            raise OSError(28, "No space left on device")
        self.signing.append((key, initial_timestamp))


def _endpoint(persistence: FakePersistence | None = None) -> MavlinkEndpoint:
    pid = CascadedPidController()
    endpoint = MavlinkEndpoint(Autopilot(pid, config=AutopilotConfig()), pid_controllers=[pid],
                               t_wall_s=WALL0, persistence=persistence)
    endpoint.local_link_secret = SECRET
    state = VehicleState(step_id=0, t_sim_s=0.0, pos_world_m=(0.0, 0.0, 0.0125),
                         vel_world_m_s=(0.0, 0.0, 0.0), quat_world_xyzw=(0.0, 0.0, 0.0, 1.0),
                         omega_body_rad_s=(0.0, 0.0, 0.0), motor_rpm=(0.0,) * 4,
                         in_contact=True)
    endpoint.on_tick(state, endpoint.autopilot.update(state, 0.0), WALL0)
    return endpoint


def _acks(gcs: Gcs, frames: list[bytes]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in gcs.decode(frames) if m.get_type() == "COMMAND_ACK"]


def _texts(frames: list[bytes]) -> list[str]:
    return [m.text for m in Gcs().decode(frames) if m.get_type() == "STATUSTEXT"]


# ----------------------------------------------------------------------------- the check


def test_that_the_signature_check_takes_the_right_key_refuses_others_and_is_constant_time(
        monkeypatch: pytest.MonkeyPatch) -> None:
    right = Gcs(KEY).arm()
    wrong = Gcs(signing_key_from_passphrase("another passphrase")).arm()
    assert signing.signature_ok(KEY, right)
    assert not signing.signature_ok(KEY, wrong)
    assert not signing.signature_ok(KEY, Gcs().arm())  # unsigned
    assert not signing.signature_ok(KEY, right[:-1])  # the signature cut short
    tampered = bytearray(right)
    tampered[12] ^= 0x01  # one payload bit: the signature no longer matches
    assert not signing.signature_ok(KEY, bytes(tampered))
    # The comparison is hmac.compare_digest's, on the 6 signature bytes.
    calls: list[tuple[bytes, bytes]] = []
    original = hmac.compare_digest

    def spy(a: bytes, b: bytes) -> bool:
        calls.append((bytes(a), bytes(b)))
        return original(a, b)

    monkeypatch.setattr(signing.hmac, "compare_digest", spy)
    assert signing.signature_ok(KEY, right) and not signing.signature_ok(KEY, wrong)
    assert [len(a) for a, _ in calls] == [6, 6] and calls[0][1] == right[-6:]
    # ... and the endpoint's refusal of a wrongly signed frame goes through it.
    calls.clear()
    endpoint = _endpoint()
    endpoint.set_signing_key(KEY, signing_timestamp(WALL0))
    assert endpoint.on_frame(wrong, WALL0) == []
    assert calls and endpoint.stats.bad_signature == 1


# ----------------------------------------------------------------------------- SETUP_SIGNING


def test_that_setup_signing_from_anywhere_but_the_local_link_is_refused_and_counted() -> None:
    persistence = FakePersistence()
    endpoint = _endpoint(persistence)
    gcs = Gcs()
    out = endpoint.on_frame(gcs.setup_signing(KEY), WALL0)  # as if on mavlink/up
    assert endpoint.signing_key is None and persistence.signing == []
    assert endpoint.stats.setup_signing_refused == 1
    assert any("SETUP_SIGNING refused" in t for t in _texts(out))
    # On the local link with a wrong tag, or a tag of another secret: refused too.
    frame = gcs.setup_signing(KEY)
    forged = tag_local_frame(b"\x00" * 32, frame)
    assert endpoint.on_local_frame(forged, WALL0 + 2) == []
    assert endpoint.on_local_frame(frame, WALL0 + 2) == []  # no tag at all
    assert endpoint.stats.setup_signing_refused == 1 and endpoint.stats.local_link_refused == 2
    assert endpoint.signing_key is None
    # Commands still work unsigned.
    assert _acks(gcs, endpoint.on_frame(gcs.arm(), WALL0 + 3)) == [(400, 0)]


def test_that_setup_signing_over_the_local_link_turns_signing_on_and_is_persisted() -> None:
    persistence = FakePersistence()
    endpoint = _endpoint(persistence)
    gcs = Gcs()
    stamp = signing_timestamp(WALL0)
    out = endpoint.on_local_frame(tag_local_frame(SECRET, gcs.setup_signing(KEY, stamp)), WALL0)
    assert endpoint.signing_key == KEY
    assert persistence.signing == [(KEY, stamp)]
    assert "signing on" in _texts(out)
    # Unsigned and wrongly keyed commands are now refused and counted; telemetry flows signed.
    wrong = Gcs(signing_key_from_passphrase("wrong"))
    assert endpoint.on_frame(gcs.arm(), WALL0 + 1) == []
    assert endpoint.on_frame(wrong.arm(), WALL0 + 1) == []
    assert endpoint.stats.bad_signature == 2 and not endpoint.autopilot.armed
    telemetry = endpoint.poll(WALL0 + 5)
    assert telemetry and all(signing.is_signed(f) for f in telemetry)
    right = Gcs(KEY)
    assert _acks(right, endpoint.on_frame(right.arm(), WALL0 + 6)) == [(400, 0)]
    # An unsigned SETUP_SIGNING, even on the local link, cannot replace the key ...
    other = signing_key_from_passphrase("other")
    assert endpoint.on_local_frame(tag_local_frame(SECRET, gcs.setup_signing(other)),
                                   WALL0 + 7) == []
    assert endpoint.signing_key == KEY and endpoint.stats.bad_signature == 3
    # ... one signed with the current key can; all zeros turns signing off.
    endpoint.on_local_frame(tag_local_frame(SECRET, right.setup_signing(bytes(32))), WALL0 + 8)
    assert endpoint.signing_key is None and persistence.signing[-1] == (None, 0)
    assert _acks(gcs, endpoint.on_frame(gcs.arm(), WALL0 + 9)) == [(400, 0)]


def test_that_a_failed_save_is_counted_and_the_change_still_applies() -> None:
    persistence = FakePersistence(fail=True)
    endpoint = _endpoint(persistence)
    gcs = Gcs()
    endpoint.on_local_frame(tag_local_frame(SECRET, gcs.setup_signing(KEY)), WALL0)
    assert endpoint.signing_key == KEY
    right = Gcs(KEY)
    out = endpoint.on_frame(right.frame(right.mav.param_set_encode(
        1, 1, b"COM_OF_LOSS_T", 2.5, mavlink.MAV_PARAM_TYPE_REAL32)), WALL0 + 1)
    values = [m for m in right.decode(out) if m.get_type() == "PARAM_VALUE"]
    assert values[0].param_value == 2.5
    assert endpoint.autopilot.config.offboard_loss_timeout_s == 2.5
    assert endpoint.stats.persist_errors == 2
