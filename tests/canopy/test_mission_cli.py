"""``canopy mission send --wait`` against a fake ground station: it ends when the stack or its
mission is gone, with a non-zero exit and the reason."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from canopy.mission_cli import mission_gone_reason
from protocol.keys import Keys
from protocol.mission_api import decode_request, encode_reply
from protocol.session import ZenohConfig, open_session

pytestmark = pytest.mark.system


def _status(phase: str, mission: str | None, mission_id: str | None) -> dict[str, Any]:
    return {"phase": phase, "mission": mission, "mission_id": mission_id, "label": "",
            "targets_inspected": 0, "targets_total": 3, "t_sim_s": 1.0, "paused": False,
            "failure": None, "events": []}


class FakeGroundStation:
    """A Zenoh session answering ``<ns>/gs/mission`` as the daemon would (per mission_api)."""

    def __init__(self, endpoint: str, keys: Keys, status: dict[str, Any]) -> None:
        self.keys = keys
        self.status = status
        self.status_queries = 0
        self._lock = threading.Lock()
        self.session = open_session(ZenohConfig(listen=(), connect=(endpoint,)))
        self._queryable = self.session.declare_queryable(keys.mission, self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        request = decode_request(query.payload.to_bytes() if query.payload else b"")
        with self._lock:
            if request["op"] == "submit":
                self.status = _status("planning", "fake", "id-1")
            else:
                self.status_queries += 1
            status = dict(self.status)
        query.reply(self.keys.mission, encode_reply(True, status))

    def wait_for_status_queries(self, n: int, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.status_queries < n:
            assert time.monotonic() < deadline, "the client never asked for the status"
            time.sleep(0.05)

    def close(self) -> None:
        self._queryable.undeclare()
        self.session.close()


def _send_wait(endpoint: str, namespace: str, tmp_path: Path) -> subprocess.Popen[str]:
    mission = tmp_path / "mission.toml"
    mission.write_text("# the fake ground station does not read it\n")
    return subprocess.Popen(
        [sys.executable, "-m", "canopy", "mission", "send", str(mission), "--wait",
         "--zenoh-endpoint", endpoint, "--namespace", namespace],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("whole_stack", [False, True], ids=["ground-station", "whole-stack"])
def test_that_a_waiting_send_exits_non_zero_when_the_ground_station_stops_answering(
        zenoh_endpoint: str, namespace: str, tmp_path: Path, whole_stack: bool) -> None:
    keys = Keys(namespace=namespace)
    hub: zenoh.Session | None = open_session(ZenohConfig.for_hub(zenoh_endpoint))
    gs = FakeGroundStation(zenoh_endpoint, keys, _status("idle", None, None))
    try:
        cli = _send_wait(zenoh_endpoint, namespace, tmp_path)
        gs.wait_for_status_queries(2)  # accepted, and waiting
        gs.close()
        if whole_stack and hub is not None:
            hub.close()
            hub = None
        stopped = time.monotonic()
        out, err = cli.communicate(timeout=60)
        took_s = time.monotonic() - stopped
    finally:
        if hub is not None:
            hub.close()
    print(f"`mission send --wait` ended {took_s:.2f} s after the "
          f"{'stack' if whole_stack else 'ground station'} stopped")
    assert cli.returncode == 1, (out, err)
    assert "accepted" in out
    assert "the stack is gone: no ground station answered" in err, err


@pytest.mark.parametrize(("after", "reason"), [
    (_status("idle", None, None), "the ground station reports no mission (it was restarted?)"),
    (_status("following", "other", "id-2"), "now runs another mission ('other', following)"),
])
def test_that_a_waiting_send_exits_non_zero_when_its_mission_is_gone(
        zenoh_endpoint: str, namespace: str, tmp_path: Path, after: dict[str, Any],
        reason: str) -> None:
    keys = Keys(namespace=namespace)
    hub = open_session(ZenohConfig.for_hub(zenoh_endpoint))
    gs = FakeGroundStation(zenoh_endpoint, keys, _status("idle", None, None))
    try:
        cli = _send_wait(zenoh_endpoint, namespace, tmp_path)
        gs.wait_for_status_queries(2)
        gs.close()  # the ground station restarts ...
        gs = FakeGroundStation(zenoh_endpoint, keys, after)  # ... and answers again, at once
        out, err = cli.communicate(timeout=60)
        gs.close()
    finally:
        hub.close()
    assert cli.returncode == 1, (out, err)
    assert "the mission 'fake' is gone: " in err and reason in err, err


def test_that_the_mission_is_known_by_its_id_or_else_by_its_name() -> None:
    assert mission_gone_reason(_status("following", "fake", "id-1"), "id-1", "fake") is None
    assert mission_gone_reason(_status("completed", "fake", "id-2"), "id-1", "fake") is not None
    # A ground station that gives no ids: the name, and idle means gone.
    old = _status("following", "fake", None)
    del old["mission_id"]
    assert mission_gone_reason(old, "id-1", "fake") is None
    assert mission_gone_reason(dict(old, mission="other"), "id-1", "fake") is not None
    assert mission_gone_reason(dict(old, phase="idle"), None, "fake") is not None
