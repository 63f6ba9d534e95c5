"""The RL controller's position integrator on an off-nominal airframe, in the PyBullet vehicle.

The shipped hover policy has no integral action: on an airframe with mass +3 %, kf −3 % and a
10 % slower motor (the ``mismatch`` corner) it hovers about 2 cm below the target. With the
controller's integrator (on by default) the steady offset drops below 5 mm.
"""

from __future__ import annotations

import numpy as np
import pytest

from onboard.controllers import Reference
from onboard.policy import Policy, RlController
from protocol.airframe import CRAZYFLIE_21
from protocol.conditions import AirframeScale

physics = pytest.importorskip("sim_bridge.physics")

TARGET = (0.0, 0.0, 1.5)


def _steady_offset_m(integrator: bool) -> float:
    params = AirframeScale(mass_scale=1.03, kf_scale=0.97, motor_tau_scale=1.1).apply(CRAZYFLIE_21)
    sim = physics.VehicleSim(params)
    try:
        sut = RlController(Policy.load(), integrator_enabled=integrator)
        state = sim.reset(TARGET, motor_rpm=(CRAZYFLIE_21.hover_rpm,) * 4)
        errors = []
        for _ in range(1000):  # 10 s; the offset is the mean over the last 3 s
            state = sim.step(sut.compute(state, Reference(TARGET, 0.0), state.t_sim_s))
            errors.append(np.asarray(sim.true_state().pos_world_m) - TARGET)
        return float(np.linalg.norm(np.mean(errors[700:], axis=0)))
    finally:
        sim.close()


def test_that_the_integrator_removes_the_hover_offset_of_a_heavy_weak_airframe() -> None:
    without = _steady_offset_m(integrator=False)
    with_integrator = _steady_offset_m(integrator=True)

    print(f"steady hover offset, mass +3 % / kf -3 % / tau +10 %: without the integrator "
          f"{1000 * without:.2f} mm, with it {1000 * with_integrator:.3f} mm")
    assert 0.015 < without < 0.03
    assert with_integrator < 0.005
