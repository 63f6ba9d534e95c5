"""The lockstep node over real Zenoh sessions on loopback (sim in a thread, controller here)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from protocol.airframe import CRAZYFLIE_21
from protocol.codec import decode_vehicle_state, encode, pack_map, unpack_map
from protocol.forest import Bounds, Forest, Trunk, forest_from_map, forest_to_map
from protocol.keys import Keys
from protocol.messages import MotorCommand, VehicleState
from protocol.session import ZenohConfig, open_session
from sim_bridge.node import SimNode, SimNodeConfig
from sim_bridge.physics import VehicleSim

HOVER = CRAZYFLIE_21.hover_rpm


@contextmanager
def running_sim(endpoint: str, keys: Keys, config: SimNodeConfig,
                world_map: bytes | None = None, link: str | None = None) -> Iterator[SimNode]:
    session = open_session(ZenohConfig(listen=(endpoint,), connect=()))
    link_session = None if link is None else open_session(
        ZenohConfig.for_lockstep_link(link, listen=True))
    sim = VehicleSim()
    sim.reset((0.0, 0.0, 1.0), motor_rpm=(HOVER,) * 4)
    node = SimNode(sim, session, keys, config, world_map=world_map, link=link_session)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
        yield node
    finally:
        node.stop()
        thread.join(timeout=10)
        node.close()
        if link_session is not None:
            link_session.close()
        session.close()
        sim.close()
    assert not thread.is_alive()


class Controller:
    """A controller in the test process: its own session, connected to the sim's endpoint
    (``link``: to the sim's lockstep link instead)."""

    def __init__(self, endpoint: str, keys: Keys, *, link: bool = False) -> None:
        self.session = open_session(ZenohConfig.for_lockstep_link(endpoint, listen=False)
                                    if link else ZenohConfig(listen=(), connect=(endpoint,)))
        self.states = self.session.declare_subscriber(keys.vehicle_state)
        self.motors = self.session.declare_publisher(keys.vehicle_motors)
        deadline = time.monotonic() + 5
        while not self.motors.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)

    def next_state(self) -> VehicleState:
        return decode_vehicle_state(self.states.recv().payload.to_bytes())

    def answer(self, state: VehicleState, rpm: tuple[float, ...] = (HOVER,) * 4) -> None:
        self.motors.put(encode(MotorCommand(state.step_id, state.t_sim_s, tuple(rpm))))

    def close(self) -> None:
        self.states.undeclare()
        self.motors.undeclare()
        self.session.close()


def fly(controller: Controller, steps: int,
        rpm_of: Callable[[int], tuple[float, ...]] = lambda _k: (HOVER,) * 4,
        between: Callable[[int], None] | None = None) -> list[VehicleState]:
    """Answer each new step once; return the states seen (first copy of each step)."""
    seen: dict[int, VehicleState] = {}
    while len(seen) < steps:
        state = controller.next_state()
        if state.step_id in seen:
            continue
        seen[state.step_id] = state
        if between is not None:
            between(state.step_id)
        controller.answer(state, rpm_of(state.step_id))
    return [seen[k] for k in sorted(seen)]


def test_that_the_sim_steps_only_when_the_command_for_the_current_step_arrives(
        zenoh_endpoint: str, namespace: str) -> None:
    keys = Keys(namespace=namespace)
    with running_sim(zenoh_endpoint, keys, SimNodeConfig(speed=None, free_wheel=False)) as node:
        controller = Controller(zenoh_endpoint, keys)
        try:
            states = fly(controller, 30)
            assert [s.step_id for s in states] == list(range(states[0].step_id,
                                                          states[0].step_id + 30))
            # Now hold the answer back: the sim must not advance on its own.
            held = controller.next_state()
            while held.step_id < states[-1].step_id + 1:
                held = controller.next_state()
            time.sleep(0.3)
            assert node.sim.step_id == held.step_id
            controller.answer(held)
            deadline = time.monotonic() + 5
            while node.sim.step_id == held.step_id and time.monotonic() < deadline:
                time.sleep(0.005)
            assert node.sim.step_id == held.step_id + 1
        finally:
            controller.close()


def test_that_a_stall_is_reported_and_the_sim_resumes(zenoh_endpoint: str,
                                                      namespace: str) -> None:
    keys = Keys(namespace=namespace)
    config = SimNodeConfig(speed=None, free_wheel=False, stall_timeout_s=0.3,
                           republish_period_s=0.05)
    with running_sim(zenoh_endpoint, keys, config) as node:
        controller = Controller(zenoh_endpoint, keys)
        try:
            states = fly(controller, 20)
            stalled_at = states[-1].step_id + 1
            time.sleep(0.8)  # the controller stops answering
            assert node.stats.stall_count == 1
            assert node.sim.step_id == stalled_at
            # The watchdog re-publishes the stalled state, stamped with the stall.
            republished = controller.next_state()
            while republished.stall_count == 0:
                republished = controller.next_state()
            assert republished.step_id == stalled_at
            # Commands return: the loop resumes from the stalled step.
            resumed = fly(controller, 20)
            assert resumed[-1].step_id >= stalled_at + 15
            assert resumed[-1].stall_count == 1
        finally:
            controller.close()


def _garbage() -> list[bytes]:
    good = msgpack.unpackb(encode(MotorCommand(0, 0.0, (HOVER,) * 4)))
    wrong_version = dict(good, v=99)
    nan_rpm = dict(good, motor_rpm=[HOVER, float("nan"), HOVER, HOVER])
    short = dict(good, motor_rpm=[HOVER, HOVER])
    rng = np.random.default_rng(0)
    return [rng.bytes(int(n)) for n in rng.integers(1, 200, 5)] + [
        msgpack.packb(wrong_version), msgpack.packb(nan_rpm), msgpack.packb(short)]


def test_that_garbage_on_the_motor_key_is_counted_and_changes_nothing(
        zenoh_endpoint: str, namespace: str) -> None:
    rng = np.random.default_rng(1)
    plan = [tuple(HOVER * (1 + 0.02 * rng.standard_normal(4))) for _ in range(200)]
    garbage = _garbage()
    runs = []
    for inject in (False, True):
        keys = Keys(namespace=f"{namespace}{int(inject)}")
        with running_sim(zenoh_endpoint, keys, SimNodeConfig(speed=None, free_wheel=False)) \
                as node:
            controller = Controller(zenoh_endpoint, keys)
            junk = controller.session.declare_publisher(keys.vehicle_motors)

            def spray(step: int, junk: zenoh.Publisher = junk, inject: bool = inject) -> None:
                if inject and step % 10 == 0:
                    for payload in garbage:
                        junk.put(payload)

            try:
                states = fly(controller, 200, rpm_of=lambda k: plan[k % 200],
                             between=spray)
            finally:
                junk.undeclare()
                controller.close()
            runs.append((states, node.stats.rejected_commands))
    (clean, clean_rejected), (dirty, dirty_rejected) = runs
    assert clean_rejected == 0
    assert dirty_rejected >= 19 * len(garbage)  # all garbage sent before the last steps
    strip = [(s.step_id, s.pos_world_m, s.quat_world_xyzw, s.vel_world_m_s) for s in clean]
    assert strip == [(s.step_id, s.pos_world_m, s.quat_world_xyzw, s.vel_world_m_s)
                     for s in dirty]


def test_that_stale_and_future_commands_are_dropped_and_counted(zenoh_endpoint: str,
                                                                namespace: str) -> None:
    keys = Keys(namespace=namespace)
    with running_sim(zenoh_endpoint, keys, SimNodeConfig(speed=None, free_wheel=False)) as node:
        controller = Controller(zenoh_endpoint, keys)
        try:
            states = fly(controller, 10)
            current = controller.next_state()
            while current.step_id <= states[-1].step_id:
                current = controller.next_state()
            before = node.stats.rejected_commands
            controller.answer(states[2])  # stale
            controller.motors.put(encode(MotorCommand(current.step_id + 5, 0.0, (HOVER,) * 4)))
            time.sleep(0.2)
            assert node.sim.step_id == current.step_id
            assert node.stats.rejected_commands == before + 2
            controller.answer(current)
            fly(controller, 5)
        finally:
            controller.close()


def test_that_the_world_queryable_serves_the_forest(zenoh_endpoint: str,
                                                   namespace: str) -> None:
    keys = Keys(namespace=namespace)
    forest = Forest(bounds_m=Bounds(x_m=(-5.0, 5.0), y_m=(-5.0, 5.0), z_m=(0.0, 3.0)),
                    trunks=(Trunk(x_m=1.0, y_m=2.0, radius_m=0.2, height_m=2.0, name="oak"),))
    with running_sim(zenoh_endpoint, keys, SimNodeConfig(speed=None, free_wheel=False),
                     world_map=pack_map(forest_to_map(forest))):
        session = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
        try:
            replies = []
            for _ in range(50):
                replies = [r.ok for r in session.get(keys.world, timeout=2.0) if r.ok]
                if replies:
                    break
                time.sleep(0.05)
            assert replies
            assert forest_from_map(unpack_map(replies[0].payload.to_bytes(), "world")) == forest
        finally:
            session.close()


def test_that_the_wake_up_stays_in_the_sims_session_and_still_stops_it(
        zenoh_endpoint: str, namespace: str) -> None:
    """The secure bus lets only the autopilot put on vehicle/motors: the sim's wake-up must not
    travel there (it would be refused), yet it must still end a blocking receive."""
    keys = Keys(namespace=namespace)
    watcher = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
    seen = watcher.declare_subscriber(keys.vehicle_all)  # linked to the sim only
    try:
        with running_sim(zenoh_endpoint, keys, SimNodeConfig(speed=None, free_wheel=False)):
            controller = Controller(zenoh_endpoint, keys)
            try:
                fly(controller, 3)
            finally:
                controller.close()
            time.sleep(0.2)
        # running_sim asserted the loop ended: the wake-up reached the sim's own receive.
        time.sleep(0.3)
        keys_seen = []
        while (sample := seen.try_recv()) is not None:
            keys_seen.append(str(sample.key_expr))
        assert keys.vehicle_state in keys_seen  # what the sim publishes does reach the watcher
        assert keys.vehicle_motors not in keys_seen  # the wake-up does not
    finally:
        seen.undeclare()
        watcher.close()


def test_that_on_the_lockstep_link_the_sim_steps_to_the_link_and_still_publishes_on_the_bus(
        zenoh_endpoint: str, namespace: str, tmp_path: Path) -> None:
    """With a lockstep link the commands come from the link only (the bus's do not move the
    sim), garbage there is counted and changes nothing, and every state is on both."""
    keys = Keys(namespace=namespace)
    link = f"unixsock-stream/{tmp_path}/lockstep.sock"
    watcher = open_session(ZenohConfig(listen=(), connect=(zenoh_endpoint,)))
    on_bus = watcher.declare_subscriber(keys.vehicle_state)
    bus_motors = watcher.declare_publisher(keys.vehicle_motors)
    try:
        with running_sim(zenoh_endpoint, keys, SimNodeConfig(speed=None, free_wheel=False),
                         link=link) as node:
            controller = Controller(link, keys, link=True)
            junk = controller.session.declare_publisher(keys.vehicle_motors)
            try:
                garbage = _garbage()

                def spray(step: int) -> None:
                    if step % 10 == 0:
                        for payload in garbage:
                            junk.put(payload)

                states = fly(controller, 60, between=spray)
                assert [s.step_id for s in states] == list(range(states[0].step_id,
                                                              states[0].step_id + 60))
                held = controller.next_state()
                while held.step_id <= states[-1].step_id:
                    held = controller.next_state()
                # The answer on the bus does not reach the loop: the sim holds.
                bus_motors.put(encode(MotorCommand(held.step_id, held.t_sim_s, (HOVER,) * 4)))
                time.sleep(0.3)
                assert node.sim.step_id == held.step_id
                assert node.stats.rejected_commands >= 5 * len(garbage)
                controller.answer(held)
                fly(controller, 5)
            finally:
                junk.undeclare()
                controller.close()
        # running_sim asserted the loop ended: the wake-up reached the link's receive.
        time.sleep(0.2)
        bus_steps = set()
        while (sample := on_bus.try_recv()) is not None:
            bus_steps.add(decode_vehicle_state(sample.payload.to_bytes()).step_id)
        assert {s.step_id for s in states} <= bus_steps
    finally:
        on_bus.undeclare()
        bus_motors.undeclare()
        watcher.close()
