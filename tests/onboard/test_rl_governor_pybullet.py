"""The RL controller's reference governor on an off-nominal airframe, in the PyBullet vehicle.

On the heavy, weak corner of the mismatch (mass +3 %, kf −3 %, motor τ +10 %) the shipped
policy flips from some far starts with a large yaw error — this one is from the random starts
of ``canopy eval`` (level, at rest, no odometry noise). With the position error it sees
limited to :data:`onboard.policy.POS_ERR_LIMIT_M` (the default) it reaches the target.
"""

from __future__ import annotations

import numpy as np
import pytest

from onboard.policy import Policy, RlController, policy_path
from protocol.airframe import CRAZYFLIE_21
from protocol.conditions import AirframeScale
from training.bars import SUCCESS_ATT_DEG, SUCCESS_POS_M

physics = pytest.importorskip("sim_bridge.physics")
evaluate = pytest.importorskip("training.evaluate")

START = {"start_pos_world_m": (-1.866, 0.433, 1.376), "start_yaw_rad": 0.614,
         "target_yaw_rad": 2.913}  # 1.92 m from the target, 132° of yaw to turn


def test_that_the_governor_keeps_a_far_start_on_a_weak_airframe_from_flipping() -> None:
    params = AirframeScale(mass_scale=1.03, kf_scale=0.97, motor_tau_scale=1.1).apply(CRAZYFLIE_21)
    sim = physics.VehicleSim(params)
    policy = Policy.load(policy_path("paper_track"))
    try:
        without = evaluate.fly(sim, RlController(policy, pos_err_limit_m=0.0), duration_s=5.0,
                               **START)
        governed = evaluate.fly(sim, RlController(policy), duration_s=5.0, **START)
    finally:
        sim.close()

    assert without.crashed  # a flip (body z below the horizon) within the 5 s
    assert not governed.crashed
    assert float(np.linalg.norm(governed.pos_err_world_m[-1])) < SUCCESS_POS_M
    assert float(governed.att_err_deg[-1]) < SUCCESS_ATT_DEG
