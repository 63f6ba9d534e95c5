"""The daemon's telemetry inboxes: samples queued in order, and the loop woken on each."""

from __future__ import annotations

import threading
import time
from typing import Any, cast

import zenoh

from ground_station.daemon import LINK_FRESH_S, MissionDaemon, _Inbox
from ground_station.vehicle_client import VehicleClient
from protocol.keys import Keys
from protocol.session import ZenohConfig, open_session


def test_that_an_inbox_keeps_the_order_and_sets_the_wake_event() -> None:
    wake = threading.Event()
    inbox = _Inbox(wake)
    assert inbox.try_recv() is None and not wake.is_set()
    samples = [object(), object(), object()]
    for s in samples:
        inbox(cast(zenoh.Sample, s))
    assert wake.is_set()
    assert [inbox.try_recv() for _ in range(4)] == [*samples, None]


def test_that_each_vehicles_telemetry_reaches_its_own_inbox_and_wakes_the_loop(
        zenoh_endpoint: str, namespace: str) -> None:
    fleet = tuple(Keys(namespace, f"cf{k}") for k in (1, 2))
    hub = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    vehicle = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
    daemon = MissionDaemon(hub, fleet[0], fleet=fleet)
    try:
        wake: threading.Event = daemon._wake
        inboxes: list[Any] = daemon._fleet_inbox
        pubs = [vehicle.declare_publisher(k.mavlink_down) for k in fleet]
        got: list[list[bytes]] = [[], []]
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not all(got):
            wake.clear()
            for k, pub in enumerate(pubs):
                pub.put(f"frame of cf{k + 1}".encode())
            assert wake.wait(5.0), "no telemetry woke the loop"
            for k, inbox in enumerate(inboxes):
                while (sample := inbox.try_recv()) is not None:
                    got[k].append(sample.payload.to_bytes())
        assert got[0] and set(got[0]) == {b"frame of cf1"}
        assert got[1] and set(got[1]) == {b"frame of cf2"}
        daemon.stop()
        assert wake.is_set()  # stop wakes a waiting loop
    finally:
        daemon.close()
        vehicle.close()
        hub.close()


def test_that_a_mission_starts_from_the_idle_clients_fresh_view_of_the_vehicle(
        zenoh_endpoint: str, namespace: str) -> None:
    hub = open_session(ZenohConfig(listen=(zenoh_endpoint,), connect=()))
    daemon = MissionDaemon(hub, Keys(namespace, "cf1"))
    try:
        idle = daemon._idle_client.telemetry
        idle.last_heartbeat_wall_s, idle.pos_world_m, idle.armed = 100.0, (1.0, 2.0, 0.0), False
        idle.params["OFB_TRUST_RAD"] = 2.5
        fresh = VehicleClient()
        daemon._carry_link(fresh, 101.0)  # heard 1 s ago: linked at once
        assert fresh.telemetry == idle and fresh.telemetry.params is not idle.params
        stale = VehicleClient()
        daemon._carry_link(stale, 100.0 + LINK_FRESH_S + 0.1)  # too long ago: wait for one
        assert stale.telemetry.last_heartbeat_wall_s is None and stale.telemetry.params == {}
    finally:
        daemon.close()
        hub.close()


def test_that_take_all_takes_what_is_queued_and_leaves_later_arrivals() -> None:
    wake = threading.Event()
    inbox = _Inbox(wake)
    first = [object(), object()]
    for s in first:
        inbox(cast(zenoh.Sample, s))
    taken = inbox.take_all()
    later = object()
    inbox(cast(zenoh.Sample, later))  # arrives while the loop works on what it took
    assert taken == first
    assert inbox.take_all() == [later] and inbox.take_all() == []
