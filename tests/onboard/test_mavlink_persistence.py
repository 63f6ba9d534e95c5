"""What a GCS set survives a restart of the autopilot: the state directory and its files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from onboard.autopilot import Autopilot, AutopilotConfig
from onboard.controllers.pid import CascadedPidController
from onboard.mavlink import MavlinkEndpoint, signing_key_from_passphrase
from onboard.mavlink.persistence import restore
from protocol.keys import Keys
from protocol.px4 import signing_timestamp
from protocol.session import ZenohConfig, open_session
from protocol.state_dir import (
    StateFileError,
    VehicleStateDir,
    default_state_dir,
    tag_local_frame,
    untag_local_frame,
)

WALL0 = 1.75e9
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


def _endpoint() -> MavlinkEndpoint:
    pid = CascadedPidController()
    return MavlinkEndpoint(Autopilot(pid, config=AutopilotConfig()), pid_controllers=[pid],
                           t_wall_s=WALL0)


def _gcs() -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    return mav


def test_that_the_state_dir_follows_xdg_state_home_and_defaults_to_local_state() -> None:
    assert default_state_dir({"XDG_STATE_HOME": "/x/state", "HOME": "/h"}) == Path(
        "/x/state/canopy")
    assert default_state_dir({"HOME": "/h"}) == Path("/h/.local/state/canopy")
    assert default_state_dir({"XDG_STATE_HOME": "relative", "HOME": "/h"}) == Path(
        "/h/.local/state/canopy")  # the XDG rule: relative values are ignored


def test_that_a_param_set_is_persisted_and_a_new_endpoint_restores_it(tmp_path: Path) -> None:
    folder = VehicleStateDir(tmp_path, "ns", "cf1")
    first = _endpoint()
    restore(first, folder)
    mav = _gcs()
    first.on_frame(bytes(mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 1.75, REAL32).pack(mav)),
                   WALL0)
    first.on_frame(bytes(mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", -3.0, REAL32).pack(mav)),
                   WALL0)  # refused: not persisted
    assert folder.load_params() == {"MIS_TAKEOFF_ALT": 1.75}
    first.set_param("COM_DL_LOSS_T", 0.0)  # start-up configuration: not a GCS's, not persisted
    assert folder.load_params() == {"MIS_TAKEOFF_ALT": 1.75}
    second = _endpoint()
    restore(second, folder)
    assert second.autopilot.config.takeoff_alt_m == 1.75
    assert second.param_values()["COM_OF_LOSS_T"] == 1.0


def test_that_a_broken_or_foreign_state_file_is_refused_by_name_and_never_stops_restore(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    folder = VehicleStateDir(tmp_path, "ns", "cf1")
    folder.path.mkdir(parents=True)
    folder.params_file.write_text('{"v": 1, "params": {"MIS_TAKEOFF_ALT": "high"}}')
    with pytest.raises(StateFileError, match=r"params\.MIS_TAKEOFF_ALT"):
        folder.load_params()
    folder.signing_file.write_text('{"v": 1, "key_hex": "abcd"}')
    with pytest.raises(StateFileError, match="key_hex"):
        folder.load_signing()
    endpoint = _endpoint()
    restore(endpoint, folder)
    assert endpoint.autopilot.config.takeoff_alt_m == AutopilotConfig().takeoff_alt_m
    assert endpoint.signing_key is None
    assert "persisted parameters ignored" in caplog.text and "params.json" in caplog.text
    # Unknown or now refused values are skipped one by one.
    folder.params_file.write_text(
        '{"v": 1, "params": {"NOT_A_PARAM": 1.0, "COM_OF_LOSS_T": -1.0, "MIS_TAKEOFF_ALT": 2.0}}')
    endpoint = _endpoint()
    restore(endpoint, folder)
    assert endpoint.autopilot.config.takeoff_alt_m == 2.0
    assert endpoint.autopilot.config.offboard_loss_timeout_s == 1.0


def test_that_the_local_link_secret_is_made_once_private_and_tags_check(tmp_path: Path) -> None:
    a = VehicleStateDir(tmp_path, "ns", "cf1")
    secret = a.link_secret()
    assert VehicleStateDir(tmp_path, "ns", "cf1").link_secret() == secret  # the same file
    assert a.link_secret_file.stat().st_mode & 0o077 == 0
    assert VehicleStateDir(tmp_path, "ns", "cf2").link_secret() != secret
    frame = b"\xfd\x01\x02frame"
    assert untag_local_frame(secret, tag_local_frame(secret, frame)) == frame
    assert untag_local_frame(bytes(32), tag_local_frame(secret, frame)) is None
    assert untag_local_frame(secret, frame) is None
    a.save_signing(signing_key_from_passphrase("k"), 5)
    assert a.signing_file.stat().st_mode & 0o077 == 0


# ----------------------------------------------------------------------------- a real restart


class _Onboard:
    """``python -m onboard`` (pid controller) on a test-owned Zenoh endpoint."""

    def __init__(self, endpoint: str, namespace: str, state_dir: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "onboard", "--controller", "pid", "--zenoh-endpoint", endpoint,
             "--namespace", namespace, "--state-dir", str(state_dir), "--no-world-geofence"],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"))

    def stop(self) -> str:
        self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=20)
        return out.decode(errors="replace")


def _wait_for(sub: object, predicate: object, timeout_s: float, what: str, *,
              every: object = None, parser: mavlink.MAVLink | None = None,
              ) -> mavlink.MAVLink_message:
    """The first frame on ``sub`` that ``parser`` decodes and ``predicate`` likes."""
    parser = parser if parser is not None else _gcs()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sample = sub.try_recv()  # type: ignore[attr-defined]
        if sample is None:
            if every is not None:
                every()  # type: ignore[operator]
            time.sleep(0.05)
            continue
        try:
            msg = parser.decode(bytearray(sample.payload.to_bytes()))
        except mavlink.MAVError:  # e.g. unsigned, for a parser that holds a key
            continue
        if predicate(msg):  # type: ignore[operator]
            return msg
    raise AssertionError(f"no {what} within {timeout_s} s")


def test_that_a_restarted_onboard_keeps_a_gcs_set_parameter_and_signing_key(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    keys = Keys(namespace=namespace)
    session = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    key = signing_key_from_passphrase("restart test")
    try:
        down = session.declare_subscriber(keys.mavlink_down)
        up = session.declare_publisher(keys.mavlink_up)
        local = session.declare_publisher(keys.mavlink_local)
        mav = _gcs()

        def send(msg: mavlink.MAVLink_message) -> None:
            up.put(bytes(msg.pack(mav)))

        onboard = _Onboard(zenoh_endpoint, namespace, tmp_path)
        try:
            _wait_for(down, lambda m: m.get_type() == "HEARTBEAT", 30, "first heartbeat")
            value = _wait_for(
                down, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT"
                and abs(m.param_value - 1.25) < 1e-6, 10, "PARAM_VALUE 1.25",
                every=lambda: send(mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 1.25, REAL32)))
            assert value.param_value == pytest.approx(1.25)
            secret = VehicleStateDir(tmp_path, namespace, "cf1").link_secret()
            setup = bytes(mav.setup_signing_encode(1, 1, list(key), 0).pack(mav))
            _wait_for(down, lambda m: m.get_type() == "STATUSTEXT" and m.text == "signing on",
                      10, "signing on", every=lambda: local.put(tag_local_frame(secret, setup)))
        finally:
            first_log = onboard.stop()
        assert "param MIS_TAKEOFF_ALT set to 1.25" in first_log, first_log[-2000:]
        while down.try_recv() is not None:  # forget the first process's frames
            pass
        onboard = _Onboard(zenoh_endpoint, namespace, tmp_path)
        try:
            # The new process signs its telemetry with the kept key (a parser holding the key
            # verifies it and raises on anything unsigned) ...
            signer = _gcs()
            signer.signing.secret_key, signer.signing.sign_outgoing = key, True
            signer.signing.link_id, signer.signing.timestamp = 1, signing_timestamp(time.time())
            hb = _wait_for(down, lambda m: m.get_type() == "HEARTBEAT", 30, "a heartbeat",
                           parser=signer)
            assert hb._signed
            # ... ignores an unsigned request and answers a signed one with the kept value.
            reader = _gcs()
            up.put(bytes(reader.param_request_read_encode(1, 1, b"MIS_TAKEOFF_ALT", -1)
                         .pack(reader)))
            read = _wait_for(
                down, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT",
                10, "PARAM_VALUE MIS_TAKEOFF_ALT", parser=signer, every=lambda: up.put(bytes(
                    signer.param_request_read_encode(1, 1, b"MIS_TAKEOFF_ALT", -1).pack(signer))))
            assert read.param_value == pytest.approx(1.25)
        finally:
            second_log = onboard.stop()
        assert "persisted parameter MIS_TAKEOFF_ALT = 1.25 applied" in second_log
        assert "signing on: key from" in second_log
        assert "bad_signature=1 " in second_log  # the unsigned request, refused and counted
    finally:
        session.close()
