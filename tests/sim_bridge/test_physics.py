"""Physics of the PyBullet vehicle against closed-form expectations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21
from protocol.conditions import AirframeScale, Noise, Wind, load_conditions
from protocol.forest import Bounds, Forest, Trunk
from sim_bridge.params import PHYSICS_DT_S
from sim_bridge.physics import TRUNKS_PER_BODY, SimConfig, VehicleSim, trunk_groups

HOVER = CRAZYFLIE_21.hover_rpm


@pytest.fixture
def sim() -> VehicleSim:
    sut = VehicleSim()
    yield sut
    sut.close()


def test_that_free_fall_matches_half_g_t_squared_within_one_percent(sim: VehicleSim) -> None:
    sim.reset((0.0, 0.0, 10.0))
    for _ in range(50):  # 0.5 s
        state = sim.step((0.0, 0.0, 0.0, 0.0))
    expected = 0.5 * CRAZYFLIE_21.gravity_m_s2 * state.t_sim_s**2
    assert state.t_sim_s == pytest.approx(0.5)
    assert 10.0 - state.pos_world_m[2] == pytest.approx(expected, rel=0.01)


def test_that_hover_rpm_holds_altitude_within_a_centimetre_for_five_seconds(
        sim: VehicleSim) -> None:
    sim.reset((0.0, 0.0, 1.0), motor_rpm=(HOVER,) * 4)
    heights = [sim.step((HOVER,) * 4).pos_world_m[2] for _ in range(500)]
    assert max(abs(z - 1.0) for z in heights) < 0.01


def test_that_raising_motors_1_and_3_yaws_counter_clockwise(sim: VehicleSim) -> None:
    sim.reset((0.0, 0.0, 1.0), motor_rpm=(HOVER,) * 4)
    boosted = (HOVER, 1.05 * HOVER, HOVER, 1.05 * HOVER)
    for _ in range(20):
        state = sim.step(boosted)
    # The parameter module says motors 1 and 3 have a +km reaction torque.
    assert CRAZYFLIE_21.motor_yaw_sign[1] > 0 and CRAZYFLIE_21.motor_yaw_sign[3] > 0
    assert state.omega_body_rad_s[2] > 0.1
    yaw = 2 * math.atan2(state.quat_world_xyzw[2], state.quat_world_xyzw[3])
    assert yaw > 0
    assert abs(state.omega_body_rad_s[0]) < 1e-6 and abs(state.omega_body_rad_s[1]) < 1e-6


@pytest.mark.parametrize(
    ("boost", "axis", "sign"),
    [((0, 1), 0, -1.0),   # right pair up: negative roll
     ((2, 3), 0, +1.0),   # left pair up: positive roll
     ((0, 3), 1, -1.0),   # front pair up: nose up, negative pitch
     ((1, 2), 1, +1.0)],  # rear pair up: nose down, positive pitch
)
def test_that_roll_and_pitch_torques_match_the_arm_geometry(
        sim: VehicleSim, boost: tuple[int, int], axis: int, sign: float) -> None:
    rpm = [HOVER] * 4
    for i in boost:
        rpm[i] = 1.02 * HOVER
    sim.reset((0.0, 0.0, 1.0), motor_rpm=tuple(rpm))
    state = sim.step(tuple(rpm))
    # Expected angular acceleration from r × F with the motors at (±arm/√2, ±arm/√2).
    arm_xy = CRAZYFLIE_21.arm_m / math.sqrt(2.0)
    extra_thrust = CRAZYFLIE_21.kf_n_per_rpm2 * ((1.02 * HOVER) ** 2 - HOVER**2)
    torque = 2 * arm_xy * extra_thrust
    alpha = sign * torque / CRAZYFLIE_21.inertia_kg_m2[axis]
    measured = state.omega_body_rad_s[axis] / CONTROL_DT_S
    assert measured == pytest.approx(alpha, rel=0.02)
    other = 1 - axis
    assert abs(state.omega_body_rad_s[other]) < 1e-6


def test_that_the_motor_lag_is_first_order_with_the_documented_time_constant(
        sim: VehicleSim) -> None:
    sim.reset((0.0, 0.0, 5.0))
    tau = CRAZYFLIE_21.motor_tau_s
    steps = round(tau / CONTROL_DT_S)
    for _ in range(steps):
        state = sim.step((HOVER,) * 4)
    expected = HOVER * (1 - math.exp(-steps * CONTROL_DT_S / tau))
    assert state.motor_rpm[0] == pytest.approx(expected, rel=1e-9)
    assert 0.6 < state.motor_rpm[0] / HOVER < 0.66  # 1 - 1/e after one time constant


def test_that_commands_are_clamped_to_the_motor_range(sim: VehicleSim) -> None:
    sim.reset((0.0, 0.0, 5.0), motor_rpm=(HOVER,) * 4)
    for _ in range(200):
        state = sim.step((1e9, 1e9, 1e9, 1e9))
    assert max(state.motor_rpm) == pytest.approx(CRAZYFLIE_21.max_rpm, rel=1e-6)
    with pytest.raises(ValueError, match="finite"):
        sim.step((float("nan"), 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="4 numbers"):
        sim.step((1.0, 2.0))


def test_that_the_body_rates_are_reported_in_the_body_frame(sim: VehicleSim) -> None:
    # Yawed 90°, rolling about body x: the world-frame rate would be about world y.
    sim.reset((0.0, 0.0, 5.0), math.pi / 2, omega_body_rad_s=(0.3, 0.0, 0.0),
              motor_rpm=(HOVER,) * 4)
    state = sim.step((HOVER,) * 4)
    assert state.omega_body_rad_s[0] == pytest.approx(0.3, abs=1e-3)
    assert abs(state.omega_body_rad_s[1]) < 1e-3


def test_that_two_runs_with_the_same_commands_are_bit_identical() -> None:
    rng = np.random.default_rng(7)
    commands = [tuple(HOVER * (1 + 0.05 * rng.standard_normal(4))) for _ in range(300)]
    streams = []
    for _ in range(2):
        sut = VehicleSim(config=SimConfig(noise=Noise(1e-3, 1e-3, 2e-3, 2e-3),
                                          wind=Wind(gust_std_n=0.01), seed=3))
        sut.reset((0.0, 0.0, 1.0), motor_rpm=(HOVER,) * 4)
        streams.append([sut.step(c) for c in commands])
        sut.close()
    assert streams[0] == streams[1]


def test_that_resting_on_the_ground_is_not_a_collision(sim: VehicleSim) -> None:
    state = sim.reset()
    for _ in range(200):
        state = sim.step((0.0, 0.0, 0.0, 0.0))
    assert state.in_contact
    assert state.collision_count == 0
    assert abs(state.pos_world_m[2] - sim.rest_height_m) < 0.005


def test_that_a_hard_landing_is_a_collision_and_a_gentle_one_is_not(sim: VehicleSim) -> None:
    sim.reset((0.0, 0.0, 0.3), vel_world_m_s=(0.0, 0.0, -0.2), motor_rpm=(HOVER,) * 4)
    for _ in range(300):
        state = sim.step((HOVER * 0.98,) * 4)
    assert state.in_contact and state.collision_count == 0
    sim.reset((0.0, 0.0, 2.0))
    for _ in range(100):
        state = sim.step((0.0, 0.0, 0.0, 0.0))
    assert state.collision_count == 1


def test_that_flying_into_a_trunk_is_a_collision() -> None:
    forest = Forest(bounds_m=Bounds(x_m=(-5.0, 5.0), y_m=(-5.0, 5.0), z_m=(0.0, 3.0)),
                    trunks=(Trunk(x_m=1.0, y_m=0.0, radius_m=0.2, height_m=2.0),))
    sut = VehicleSim(forest=forest)
    try:
        sut.reset((0.0, 0.0, 1.0), vel_world_m_s=(1.0, 0.0, 0.0), motor_rpm=(HOVER,) * 4)
        collisions = [sut.step((HOVER,) * 4).collision for _ in range(100)]
        assert any(collisions)
        assert sut.true_state().collision_count >= 1
    finally:
        sut.close()


def _grid_forest(rows: int, cols: int) -> Forest:
    """Trunks of radius 0.1 m on a 1 m grid, listed in a shuffled order (not spatial)."""
    cells = [(float(i), float(j)) for i in range(rows) for j in range(cols)]
    order = np.random.default_rng(3).permutation(len(cells))
    trunks = tuple(Trunk(x_m=cells[k][0], y_m=cells[k][1], radius_m=0.1, height_m=2.0)
                   for k in order)
    return Forest(bounds_m=Bounds(x_m=(-2.0, rows + 1.0), y_m=(-2.0, cols + 1.0),
                                  z_m=(0.0, 3.0)), trunks=trunks)


def test_that_trunk_groups_cover_every_trunk_once_in_compact_groups() -> None:
    forest = _grid_forest(10, 10)
    xy = [(t.x_m, t.y_m) for t in forest.trunks]
    groups = trunk_groups(xy)
    flat = sorted(i for g in groups for i in g)
    assert flat == list(range(len(xy)))
    assert all(1 <= len(g) <= TRUNKS_PER_BODY for g in groups)
    # Compact: every group's bounding box is a small patch of the 9 m x 9 m grid.
    for g in groups:
        xs, ys = [xy[i][0] for i in g], [xy[i][1] for i in g]
        assert (max(xs) - min(xs)) * (max(ys) - min(ys)) <= 16.0


@pytest.mark.parametrize("index", [0, 17, 45, 99])
def test_that_each_trunk_of_a_large_forest_collides_and_is_named(
        index: int, caplog: pytest.LogCaptureFixture) -> None:
    # More trunks than one PyBullet compound shape holds: every one must still be solid.
    forest = _grid_forest(10, 10)
    trunk = forest.trunks[index]
    sut = VehicleSim(forest=forest)
    try:
        sut.reset((trunk.x_m - 0.35, trunk.y_m + 0.5, 1.0), vel_world_m_s=(1.0, 0.0, 0.0),
                  motor_rpm=(HOVER,) * 4)
        with caplog.at_level("WARNING", logger="sim_bridge.physics"):
            collisions = [sut.step((HOVER,) * 4).collision for _ in range(60)]
        assert not any(collisions)  # passes 0.4 m beside it: no contact
        sut.reset((trunk.x_m - 0.35, trunk.y_m, 1.0), vel_world_m_s=(1.0, 0.0, 0.0),
                  motor_rpm=(HOVER,) * 4)
        with caplog.at_level("WARNING", logger="sim_bridge.physics"):
            collisions = [sut.step((HOVER,) * 4).collision for _ in range(60)]
        assert any(collisions)
        assert f"collision with trunk(s) [{index}]" in caplog.text
    finally:
        sut.close()


def test_that_a_constant_wind_force_accelerates_the_vehicle(sim: VehicleSim) -> None:
    sut = VehicleSim(config=SimConfig(wind=Wind(force_world_n=(0.033, 0.0, 0.0))))
    try:
        sut.reset((0.0, 0.0, 1.0), motor_rpm=(HOVER,) * 4)
        for _ in range(100):
            state = sut.step((HOVER,) * 4)
        # a = F/m = 1 m/s² for 1 s.
        assert state.vel_world_m_s[0] == pytest.approx(1.0, rel=0.01)
    finally:
        sut.close()


def test_that_odometry_noise_changes_the_published_state_but_not_the_truth() -> None:
    sut = VehicleSim(config=SimConfig(noise=Noise(pos_m=0.01), seed=1))
    try:
        sut.reset((0.0, 0.0, 1.0), motor_rpm=(HOVER,) * 4)
        published = sut.step((HOVER,) * 4)
        truth = sut.true_state()
        assert published.pos_world_m != truth.pos_world_m
        assert abs(published.pos_world_m[0] - truth.pos_world_m[0]) < 0.06
        assert truth.pos_world_m[0] == 0.0
    finally:
        sut.close()


def test_that_the_physics_runs_five_substeps_per_control_tick() -> None:
    assert pytest.approx(5 * PHYSICS_DT_S) == CONTROL_DT_S
    assert pytest.approx(500.0) == 1.0 / PHYSICS_DT_S


def test_that_the_paper_noise_has_the_paper_sigma_on_each_published_axis() -> None:
    paper = load_conditions("paper")
    sut = VehicleSim(config=SimConfig(noise=paper.noise, seed=4))
    try:
        sut.reset((0.0, 0.0, 1.0), motor_rpm=(HOVER,) * 4)
        diffs: dict[str, list[np.ndarray]] = {"pos": [], "vel": [], "quat": [], "omega": []}
        for _ in range(2000):
            odom = sut.step((HOVER,) * 4)
            truth = sut.last_truth
            assert truth is not None and truth.step_id == odom.step_id
            diffs["pos"].append(np.subtract(odom.pos_world_m, truth.pos_world_m))
            diffs["vel"].append(np.subtract(odom.vel_world_m_s, truth.vel_world_m_s))
            diffs["quat"].append(np.subtract(odom.quat_world_xyzw, truth.quat_world_xyzw))
            diffs["omega"].append(np.subtract(odom.omega_body_rad_s, truth.omega_body_rad_s))
    finally:
        sut.close()
    sigma = {"pos": paper.noise.pos_m, "vel": paper.noise.vel_m_s, "quat": paper.noise.quat,
             "omega": paper.noise.omega_rad_s}
    for name, rows in diffs.items():
        std = np.std(np.array(rows), axis=0)
        axes = std[:3] if name == "quat" else std  # w absorbs the renormalisation
        np.testing.assert_allclose(axes, sigma[name], rtol=0.1, err_msg=name)


def test_that_a_mismatched_airframe_keeps_the_motors_top_speed_and_hovers_lower() -> None:
    scale = AirframeScale(mass_scale=1.03, kf_scale=0.97, motor_tau_scale=1.1)
    heavy = scale.apply(CRAZYFLIE_21)
    assert heavy.max_rpm == pytest.approx(CRAZYFLIE_21.max_rpm, rel=1e-12)
    assert heavy.mass_kg == pytest.approx(0.03399)
    assert heavy.motor_tau_s == pytest.approx(CRAZYFLIE_21.motor_tau_s * 1.1)
    assert heavy.inertia_kg_m2 == CRAZYFLIE_21.inertia_kg_m2
    sut = VehicleSim(params=heavy)
    try:
        sut.reset((0.0, 0.0, 1.0), motor_rpm=(HOVER,) * 4)
        for _ in range(50):
            state = sut.step((HOVER,) * 4)
        # nominal hover rpm on a 3 % heavier, 3 % weaker vehicle: it sinks (a = -0.06 g).
        assert state.vel_world_m_s[2] == pytest.approx(-9.81 * (1 - 0.97 / 1.03) * 0.5, rel=0.1)
    finally:
        sut.close()


def test_that_gusts_push_only_horizontally() -> None:
    sut = VehicleSim(config=SimConfig(wind=Wind(gust_std_n=0.01, gust_tau_s=0.5), seed=2))
    try:
        sut.reset((0.0, 0.0, 1.0), motor_rpm=(HOVER,) * 4)
        for _ in range(200):
            state = sut.step((HOVER,) * 4)
        assert math.hypot(*state.vel_world_m_s[:2]) > 1e-3
        assert abs(state.vel_world_m_s[2]) < 1e-6
    finally:
        sut.close()


def test_that_noise_and_gusts_of_a_seed_are_the_same_from_the_spin_up_however_long_it_rested(
) -> None:
    breeze = load_conditions("breeze")
    config = SimConfig(noise=breeze.noise, wind=breeze.wind, seed=5)
    climb = [(HOVER * 1.05,) * 4] * 100 + [(HOVER,) * 4] * 200
    flights = []
    for rest_ticks in (30, 173):  # e.g. a mission submitted sooner or later after start-up
        sut = VehicleSim(config=config)
        try:
            sut.reset()
            for _ in range(rest_ticks):
                sut.step((0.0,) * 4)
            noise, truth = [], []
            for command in climb:
                odom = sut.step(command)
                assert sut.last_truth is not None
                noise.append(np.subtract(odom.pos_world_m, sut.last_truth.pos_world_m))
                truth.append(sut.last_truth.pos_world_m)
            flights.append((np.array(noise), np.array(truth)))
        finally:
            sut.close()
    (noise_a, truth_a), (noise_b, truth_b) = flights
    assert truth_a[-1][2] > 0.3  # it flew
    np.testing.assert_allclose(noise_a, noise_b, rtol=0, atol=1e-15)  # the same draws (to rounding)
    # The same gusts pushed it: over this open-loop flight (it drifts ~1.7 m) the paths agree
    # to 0.2 mm, what the resting vehicle's micrometre jitter at the spin-up grows into; with
    # another seed's gusts they part by ~0.7 m (measured).
    np.testing.assert_allclose(truth_a - truth_a[0], truth_b - truth_b[0], rtol=0, atol=1e-3)
