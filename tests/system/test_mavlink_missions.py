"""The MAVLink mission protocol against the whole stack over UDP: pymavlink edge cases, a stock
MAVSDK mission flown in AUTO.MISSION, MAVProxy ``wp load`` / ``wp list``.

The stack and the pymavlink client are those of ``test_mavlink_tools.py``; every wait is
bounded (the vehicle's re-request timing is its own, on the wall clock).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_mavlink_tools import Client, _mavproxy, _stack, mavlink

pytestmark = pytest.mark.system
HERE = Path(__file__).parent
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
LAT0, LON0 = 47.397742, 8.545594  # the vehicle's fixed origin (EndpointConfig)


def _item(client: Client, seq: int, north_m: float, east_m: float, alt_m: float, *,
          command: int = mavlink.MAV_CMD_NAV_WAYPOINT, p1: float = 0.0) -> None:
    lat = round((LAT0 + math.degrees(north_m / 6378137.0)) * 1e7)
    lon = round((LON0 + math.degrees(east_m / (6378137.0 * math.cos(math.radians(LAT0)))))
                * 1e7)
    client.conn.mav.mission_item_int_send(1, 1, seq, REL, command, 0, 1, p1, 0.0, 0.0,
                                          math.nan, lat, lon, alt_m, 0)


def _next(client: Client, kinds: set[str], timeout_s: float = 5.0):
    """The next message of one of ``kinds`` (others are pumped into ``latest``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = client.conn.recv_match(blocking=True, timeout=0.1)
        if msg is None:
            continue
        client.latest[msg.get_type()] = msg
        if msg.get_type() in kinds:
            return msg
    raise AssertionError(f"timed out after {timeout_s} s waiting for {kinds}")


def _download(client: Client) -> list:
    client.conn.mav.mission_request_list_send(1, 1, 0)
    count = _next(client, {"MISSION_COUNT"}).count
    items = []
    for seq in range(count):
        client.conn.mav.mission_request_int_send(1, 1, seq, 0)
        items.append(_next(client, {"MISSION_ITEM_INT"}))
    client.conn.mav.mission_ack_send(1, 1, 0, 0)
    return items


def test_that_the_mission_protocol_handles_drops_timeouts_disorder_unknown_items_and_clear(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=1.0) as (_sup, api_port, _gcs):
        client = Client(api_port)
        try:
            client.wait(lambda: client.heartbeat() is not None, 15, "a heartbeat")
            client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148)
            av = _next(client, {"AUTOPILOT_VERSION"})
            assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            # Upload 3 items; item 1 is "dropped": the vehicle asks for it again by itself.
            client.conn.mav.mission_count_send(1, 1, 3, 0)
            assert _next(client, {"MISSION_REQUEST_INT"}).seq == 0
            _item(client, 0, 0.0, 0.0, 1.0, command=mavlink.MAV_CMD_NAV_TAKEOFF)
            assert _next(client, {"MISSION_REQUEST_INT"}).seq == 1
            t_drop = time.monotonic()
            assert _next(client, {"MISSION_REQUEST_INT"}).seq == 1  # retransmitted request
            resent_after_s = time.monotonic() - t_drop
            # An out-of-sequence item is dropped and the expected one asked for.
            _item(client, 2, 1.0, 0.0, 1.0)
            assert _next(client, {"MISSION_REQUEST_INT"}).seq == 1
            _item(client, 1, 1.0, 1.0, 1.0)
            assert _next(client, {"MISSION_REQUEST_INT"}).seq == 2
            _item(client, 2, 0.0, 1.0, 1.0, command=mavlink.MAV_CMD_NAV_LOITER_TIME, p1=2.0)
            ack = _next(client, {"MISSION_ACK"})
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED
            current = _next(client, {"MISSION_CURRENT"})
            assert (current.total, current.mission_state) == (3, 2)  # NOT_STARTED
            got = _download(client)
            assert [(m.seq, m.command, m.frame) for m in got] == [
                (0, 22, REL), (1, 16, REL), (2, 19, REL)]
            assert got[2].param1 == 2.0 and got[0].current == 1
            # An unknown command is refused at upload, and the old mission kept.
            client.conn.mav.mission_count_send(1, 1, 1, 0)
            assert _next(client, {"MISSION_REQUEST_INT"}).seq == 0
            _item(client, 0, 0.0, 0.0, 1.0, command=31000)  # MAV_CMD_WAYPOINT_USER_1
            assert _next(client, {"MISSION_ACK"}).type == mavlink.MAV_MISSION_UNSUPPORTED
            assert len(_download(client)) == 3
            # Silence after item 0: 5 re-requests, then the upload is given up.
            client.conn.mav.mission_count_send(1, 1, 2, 0)
            assert _next(client, {"MISSION_REQUEST_INT"}).seq == 0
            _item(client, 0, 0.0, 0.0, 1.0)
            requests = 0
            while True:
                msg = _next(client, {"MISSION_REQUEST_INT", "MISSION_ACK"})
                if msg.get_type() == "MISSION_ACK":
                    break
                assert msg.seq == 1
                requests += 1
            assert msg.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
            assert requests == 6  # the request and its 5 retransmissions
            assert len(_download(client)) == 3
            # Clear.
            client.conn.mav.mission_clear_all_send(1, 1, 0)
            assert _next(client, {"MISSION_ACK"}).type == mavlink.MAV_MISSION_ACCEPTED
            assert _download(client) == []
            # Fence and rally: none.
            client.conn.mav.mission_request_list_send(1, 1, 1)
            assert _next(client, {"MISSION_COUNT"}).count == 0
            print(f"item re-requested {resent_after_s * 1000:.0f} ms after the drop")
        finally:
            client.close()


def test_that_a_stock_mavsdk_script_flies_a_mission_and_returns_to_launch(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    pytest.importorskip("mavsdk")
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=2.0) as (sup, api_port, _gcs):
        proc = subprocess.run(
            [sys.executable, str(HERE / "_mavsdk_mission_scenario.py"), str(api_port)],
            capture_output=True, text=True, timeout=240, stdin=subprocess.DEVNULL, check=False)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        assert lines, f"no result from the MAVSDK scenario: {proc.stdout[-2000:]}"
        result = json.loads(lines[-1])
        print(f"MAVSDK mission scenario: {result}")
        assert result["ok"], result
        assert result["progress"][-1] == [5, 5]
        assert result["finished"] is True
        assert result["downloaded"] == result["uploaded"]
        assert result["landed_disarmed"] is True
        assert sup.children["onboard"].restarts == 0
        onboard_log = (tmp_path / "onboard.log").read_text()
        assert "crash" not in onboard_log


def test_that_mavproxy_loads_and_lists_a_px4_waypoint_file(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    pexpect = pytest.importorskip("pexpect")
    mavproxy = _mavproxy()
    with _stack(zenoh_endpoint, namespace, tmp_path, speed=1.0) as (_sup, _api, gcs_port):
        home = tmp_path / "mp-home"
        home.mkdir()
        wp_file = home / "mission_px4.txt"
        wp_file.write_text(
            "QGC WPL 110\n"
            f"0\t1\t3\t22\t0\t0\t0\tnan\t{LAT0:.7f}\t{LON0:.7f}\t1.0\t1\n"
            f"1\t0\t3\t16\t0\t0\t0\tnan\t{LAT0 + 1e-5:.7f}\t{LON0:.7f}\t1.0\t1\n"
            f"2\t0\t3\t19\t2\t0\t0\t0\t{LAT0 + 1e-5:.7f}\t{LON0 + 1e-5:.7f}\t1.0\t1\n"
            f"3\t0\t3\t21\t0\t0\t0\tnan\t0\t0\t0\t1\n")
        env = dict(os.environ, HOME=str(home))
        child = pexpect.spawn(
            sys.executable, [mavproxy, f"--master=udpin:127.0.0.1:{gcs_port}", "--no-state"],
            env=env, cwd=str(home), encoding="utf-8", timeout=20)
        try:
            child.expect("online system 1")
            child.expect(r"Received \d+ parameters")
            child.sendline(f"wp load {wp_file}")
            child.expect("Sent all 4 waypoints")
            child.expect("ACCEPTED")
            child.sendline("wp list")  # downloads and prints each item: cmd frame lat lon alt
            child.expect(r"16 3 47\.3977\d+ 8\.5455\d+ 1\.0+ ")
            child.expect(r"19 3 47\.3977\d+ 8\.5456\d+ 1\.0+ p1=2\.0")
            child.expect(r"21 3 0\.0+ 0\.0+ 0\.0+ p1=0\.0")
        finally:
            child.sendline("exit")
            child.close(force=True)
