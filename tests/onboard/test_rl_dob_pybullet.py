"""The RL controller's disturbance feed-forward in the PyBullet vehicle, in the breeze.

The ``breeze`` conditions push the vehicle with a steady 0.010 N from the west and 2 s gusts
(and the paper's odometry noise). Hovering at the target for 6 s, the shipped tracking policy
holds markedly closer with its disturbance feed-forward (``RL_DOB_EN`` = 1, the default) than
without it (the integrator on in both).
"""

from __future__ import annotations

import numpy as np
import pytest

from onboard.policy import Policy, RlController, policy_path
from protocol.airframe import CRAZYFLIE_21
from protocol.conditions import load_conditions

physics = pytest.importorskip("sim_bridge.physics")
evaluate = pytest.importorskip("training.evaluate")


def test_that_the_disturbance_feed_forward_holds_the_hover_closer_in_the_breeze() -> None:
    breeze = load_conditions("breeze")
    sim = physics.VehicleSim(CRAZYFLIE_21, config=physics.SimConfig(
        noise=breeze.noise, wind=breeze.wind, seed=3))
    policy = Policy.load(policy_path("paper_track"))
    rms_m = {}
    try:
        for enabled in (False, True):
            flight = evaluate.fly(sim, RlController(policy, disturbance_observer_enabled=enabled),
                                  start_pos_world_m=evaluate.TARGET_POS_WORLD_M,
                                  start_yaw_rad=0.0, target_yaw_rad=0.0, duration_s=6.0)
            assert not flight.crashed
            err = np.linalg.norm(flight.pos_err_world_m[-300:], axis=1)  # the last 3 s
            rms_m[enabled] = float(np.sqrt(np.mean(err ** 2)))
    finally:
        sim.close()
    print(f"hover RMS over the last 3 s in the breeze: {rms_m[False] * 1e3:.1f} mm without, "
          f"{rms_m[True] * 1e3:.1f} mm with the disturbance feed-forward")
    assert rms_m[True] < 0.6 * rms_m[False]
