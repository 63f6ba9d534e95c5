"""Flight conditions seen from outside: odometry minus truth on the bus has the paper's σ."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from protocol.codec import decode_vehicle_state
from protocol.conditions import load_conditions
from protocol.keys import Keys
from protocol.messages import VehicleState
from protocol.session import ZenohConfig, open_session

pytestmark = pytest.mark.system


def _pairs(zenoh_endpoint: str, namespace: str, conditions: str,
           count: int) -> list[tuple[VehicleState, VehicleState]]:
    """(odometry, truth) pairs of the same tick, as an outside client receives them."""
    keys = Keys(namespace=namespace)
    hub = open_session(ZenohConfig(mode="router", listen=(zenoh_endpoint,), connect=()))
    session = open_session(ZenohConfig(mode="client", connect=(zenoh_endpoint,)))
    try:
        odom_sub = session.declare_subscriber(keys.vehicle_state)
        truth_sub = session.declare_subscriber(keys.vehicle_truth)
        sim = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge", "--zenoh-endpoint", zenoh_endpoint,
             "--namespace", namespace, "--speed", "4", "--conditions", conditions,
             "--seed", "5", "--log-level", "warning"], stdin=subprocess.DEVNULL)
        try:
            odom: dict[int, VehicleState] = {}
            truth: dict[int, VehicleState] = {}
            while len(set(odom) & set(truth)) < count:
                for sub, store in ((odom_sub, odom), (truth_sub, truth)):
                    sample = sub.try_recv()
                    while sample is not None:
                        state = decode_vehicle_state(sample.payload.to_bytes())
                        store.setdefault(state.step_id, state)
                        sample = sub.try_recv()
                assert sim.poll() is None, "sim_bridge exited"
        finally:
            sim.terminate()
            sim.wait(timeout=10)
    finally:
        session.close()
        hub.close()
    steps = sorted(set(odom) & set(truth))[:count]
    return [(odom[k], truth[k]) for k in steps]


def _std_per_axis(pairs: list[tuple[VehicleState, VehicleState]]) -> dict[str, np.ndarray]:
    fields = {"pos": "pos_world_m", "vel": "vel_world_m_s", "quat": "quat_world_xyzw",
              "omega": "omega_body_rad_s"}
    return {name: np.std([np.subtract(getattr(o, f), getattr(t, f)) for o, t in pairs], axis=0)
            for name, f in fields.items()}


def test_that_the_paper_conditions_put_the_papers_sigma_on_the_odometry_only(
        zenoh_endpoint: str, namespace: str) -> None:
    noise = load_conditions("paper").noise
    std = _std_per_axis(_pairs(zenoh_endpoint, namespace, "paper", 400))
    expected = {"pos": noise.pos_m, "vel": noise.vel_m_s, "quat": noise.quat,
                "omega": noise.omega_rad_s}
    for name, axes in std.items():
        measured = axes[:3] if name == "quat" else axes  # w absorbs the renormalisation
        print(f"{name}: std {np.round(measured, 6)} (paper {expected[name]})")
        np.testing.assert_allclose(measured, expected[name], rtol=0.3, err_msg=name)


def test_that_ideal_conditions_publish_the_truth_as_odometry(
        zenoh_endpoint: str, namespace: str) -> None:
    for odom, truth in _pairs(zenoh_endpoint, namespace, "ideal", 100):
        assert odom == truth
