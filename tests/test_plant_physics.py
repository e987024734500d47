"""The simulated airframe: conservation laws, gravity, hover, aerodynamic effects, payloads, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion import vehicle as vm
from companion.messages import ActuatorCommand
from sim_bridge.config import AeroConfig, Mismatch, PlantConfig
from sim_bridge.lockstep import LockstepSim
from companion.quaternion import quat_to_matrix
from sim_bridge.plant import Plant
from sim_bridge.world import Obstacle, PayloadSpec, World, wall_with_gap

PARAMS = vm.VehicleParams()
G = vm.GRAVITY_M_S2
OFF = ActuatorCommand((0.0, 0.0, 0.0, 0.0), 0.0, False)
HOVER_W = vm.hover_rotor_speed_rad_s(PARAMS)


def hover_command(fold_rad: float = 0.0, omega: float = HOVER_W) -> ActuatorCommand:
    return ActuatorCommand((omega,) * 4, vm.servo_from_fold(PARAMS, fold_rad), True)


def only(**aero) -> PlantConfig:
    """Everything off except what is named."""
    base = dict(ground_effect=False, interaction=False, rotor_drag=False, body_drag_area_m2=0.0)
    base.update(aero)
    return PlantConfig(aero=AeroConfig(**base))


@pytest.mark.parametrize("fold_deg, payload", [(0.0, False), (70.0, True)])
def test_torque_free_tumbling_conserves_momentum_and_energy(fold_deg, payload):
    fold = math.radians(fold_deg)
    world = World(payloads=(PayloadSpec("box", (0.002, -0.01, 0.0), (0.12, 0.15, 0.19), 0.077),)) if payload else World()
    plant = Plant(PARAMS, PlantConfig.ideal(), world, position_w_m=(0.0, 0.0, 0.25), fold_rad=fold, on_ground=False)
    plant.step(ActuatorCommand((0.0,) * 4, vm.servo_from_fold(PARAMS, fold), False))
    assert (plant.payload is not None) == payload  # a held, off-centre payload makes J non-axisymmetric
    plant.set_state(attitude_wxyz=(0.9, 0.1, -0.3, 0.2), rate_b_rad_s=(2.0, -1.0, 3.0))
    j = plant.inertia_kgm2

    def momentum_and_energy():
        w = np.array(plant.rate_b_rad_s)
        r = np.array(quat_to_matrix(plant.attitude_wxyz)).reshape(3, 3)
        return r @ j @ w, 0.5 * w @ j @ w

    l0, e0 = momentum_and_energy()
    hold = ActuatorCommand((0.0,) * 4, vm.servo_from_fold(PARAMS, fold), False)
    for _ in range(10_000):  # 10 s at 1 kHz
        plant.step(hold)
    l1, e1 = momentum_and_energy()
    assert np.linalg.norm(l1 - l0) / np.linalg.norm(l0) < 1e-6
    assert abs(e1 - e0) / e0 < 1e-6
    assert plant.payload is not None or not payload


def test_free_fall_matches_g():
    plant = Plant(PARAMS, PlantConfig.ideal(), position_w_m=(0.0, 0.0, 10.0), on_ground=False)
    for _ in range(1000):
        plant.step(OFF)
    z = plant.truth().position_w_m[2]
    vz = plant.truth().velocity_w_m_s[2]
    assert z == pytest.approx(10.0 - 0.5 * G * 1.0**2, abs=1e-9)
    assert vz == pytest.approx(-G, rel=1e-6)


@pytest.mark.parametrize("fold_deg", [0.0, 35.0, 70.0])
def test_analytical_hover_speeds_hold_within_a_millimetre(fold_deg):
    fold = math.radians(fold_deg)
    plant = Plant(PARAMS, PlantConfig.ideal(), position_w_m=(0.3, -0.2, 1.0), fold_rad=fold,
                  on_ground=False, rotor_speed_rad_s=HOVER_W)
    start = np.array(plant.truth().position_w_m)
    worst = 0.0
    for _ in range(2000):
        plant.step(hover_command(fold))
        worst = max(worst, float(np.linalg.norm(np.array(plant.truth().position_w_m) - start)))
    assert worst < 1e-3


def test_hover_speed_a_percent_off_is_not_a_hover():
    # The check above can fail: 1 % more speed climbs far more than a millimetre in 2 s.
    plant = Plant(PARAMS, PlantConfig.ideal(), position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER_W * 1.01)
    for _ in range(2000):
        plant.step(hover_command(omega=HOVER_W * 1.01))
    assert plant.truth().position_w_m[2] - 1.0 > 0.05


def sanchez_cuevas(z, radius, d, b, kb):
    """Sanchez-Cuevas, Heredia & Ollero 2017, written out independently for the test."""
    return 1.0 / (1.0 - (radius / (4 * z)) ** 2 - radius**2 * z / (d**2 + 4 * z**2) ** 1.5
                  - 0.5 * radius**2 * z / (2 * d**2 + 4 * z**2) ** 1.5 - 2 * radius**2 * z * kb / (b**2 + 4 * z**2) ** 1.5)


@pytest.mark.parametrize("fold_deg", [0.0, 70.0])
def test_ground_effect_factor_follows_its_formula(fold_deg):
    fold = math.radians(fold_deg)
    cfg = only(ground_effect=True)
    radius = PARAMS.frame.prop_diameter_m / 2
    side = vm.frame_side_m(PARAMS, fold)
    hubs_b = vm.rotor_positions_b_m(PARAMS, fold)
    b = math.hypot(hubs_b[0, 0], hubs_b[0, 1])
    factors = []
    for height in (0.08, 0.12, 0.2, 0.4, 1.0):
        plant = Plant(PARAMS, cfg, position_w_m=(0.0, 0.0, 2.0), fold_rad=fold, on_ground=False, rotor_speed_rad_s=HOVER_W)
        hub_height = vm.rotor_positions_c_m(PARAMS, fold)[0, 2]
        plant.set_state(position_w_m=(0.0, 0.0, height - hub_height + plant.cog_c_m[2]))
        plant.step(hover_command(fold))
        measured = plant.truth().rotor_thrust_n[0] / (PARAMS.rotor.thrust_coeff_n_s2 * HOVER_W**2)
        assert measured == pytest.approx(sanchez_cuevas(height, radius, side, b, 2.0), rel=1e-3)
        factors.append(measured)
    assert all(a > b_ for a, b_ in zip(factors, factors[1:]))  # weaker with height
    assert factors[-1] == pytest.approx(1.0, abs=0.01)


def test_ground_effect_is_stronger_folded_at_the_same_body_height():
    thrust = {}
    for fold_deg in (0.0, 70.0):
        fold = math.radians(fold_deg)
        plant = Plant(PARAMS, only(ground_effect=True), position_w_m=(0.0, 0.0, 0.2), fold_rad=fold, on_ground=False, rotor_speed_rad_s=HOVER_W)
        plant.step(hover_command(fold))
        thrust[fold_deg] = sum(plant.truth().rotor_thrust_n)
    assert thrust[70.0] > thrust[0.0] * 1.02


@pytest.mark.parametrize("fold_deg", [0.0, 35.0, 70.0])
def test_interaction_loss_follows_its_formula(fold_deg):
    fold = math.radians(fold_deg)
    cfg = only(interaction=True, interaction_turbulence_at_contact=0.0, interaction_spread=0.0)
    plant = Plant(PARAMS, cfg, position_w_m=(0.0, 0.0, 1.0), fold_rad=fold, on_ground=False, rotor_speed_rad_s=HOVER_W)
    plant.step(hover_command(fold))
    diameter = PARAMS.frame.prop_diameter_m
    gap = vm.frame_side_m(PARAMS, fold) - diameter
    expected = 0.08 * math.exp(-(gap / diameter) / 0.3)
    loss = 1.0 - np.array(plant.truth().rotor_thrust_n) / (PARAMS.rotor.thrust_coeff_n_s2 * HOVER_W**2)
    assert np.allclose(loss, expected, rtol=1e-3)


def test_interaction_turbulence_grows_as_the_rotors_close_and_differs_per_rotor():
    spread = {}
    for fold_deg in (0.0, 70.0):
        fold = math.radians(fold_deg)
        plant = Plant(PARAMS, only(interaction=True), position_w_m=(0.0, 0.0, 1.0), fold_rad=fold, on_ground=False, rotor_speed_rad_s=HOVER_W)
        samples = []
        for _ in range(3000):
            plant.step(hover_command(fold))
            plant.set_state(position_w_m=(0.0, 0.0, 1.0), velocity_w_m_s=(0, 0, 0), attitude_wxyz=(1, 0, 0, 0), rate_b_rad_s=(0, 0, 0))
            samples.append(plant.truth().rotor_thrust_n)
        spread[fold_deg] = np.std(np.array(samples), axis=0)
    assert np.all(spread[70.0] > 3.0 * spread[0.0])
    assert np.ptp(spread[70.0]) > 0.02 * spread[70.0].mean()


def test_rotor_drag_opposes_motion():
    plant = Plant(PARAMS, only(rotor_drag=True), position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER_W)
    plant.set_state(velocity_w_m_s=(2.0, -1.0, 0.0))
    for _ in range(200):
        plant.step(hover_command())
    v = plant.truth().velocity_w_m_s
    assert 0.0 < v[0] < 2.0 and -1.0 < v[1] < 0.0


def test_thrust_mismatch_is_invisible_in_the_model_but_felt_by_the_plant():
    plant = Plant(PARAMS, dataclasses.replace(PlantConfig.ideal(), mismatch=Mismatch(thrust_scale=0.9)),
                  position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER_W)
    for _ in range(500):
        plant.step(hover_command())
    assert plant.truth().velocity_w_m_s[2] == pytest.approx(-0.1 * G * 0.5, rel=0.05)


def grasp_plant(config=PlantConfig.ideal()):
    box = PayloadSpec("box", (0.0, 0.0, 0.0), (0.12, 0.15, 0.19), 0.077)
    return Plant(PARAMS, config, World(payloads=(box,)), position_w_m=(0.0, 0.0, 0.25),
                 fold_rad=math.radians(70.0), on_ground=False, rotor_speed_rad_s=HOVER_W), box


def test_grasp_adds_exactly_the_payload_mass_and_moves_cog_by_parallel_axis():
    plant, box = grasp_plant()
    vehicle_mass, vehicle_cog, vehicle_j = plant.mass_kg, np.array(plant.cog_c_m), plant.inertia_kgm2
    plant.step(hover_command(math.radians(70.0)))
    assert plant.payload is box
    assert plant.mass_kg == vehicle_mass + box.mass_kg
    payload_centre_c = np.array([0.0, 0.0, box.size_m[2] / 2 - 0.25])
    expected_cog = (vehicle_mass * vehicle_cog + box.mass_kg * payload_centre_c) / (vehicle_mass + box.mass_kg)
    assert np.allclose(plant.cog_c_m, expected_cog, atol=1e-6)
    sx, sy, sz = box.size_m
    j_box = box.mass_kg / 12 * np.diag([sy**2 + sz**2, sx**2 + sz**2, sx**2 + sy**2])

    def shifted(mass, j, offset):
        return j + mass * (offset @ offset * np.eye(3) - np.outer(offset, offset))

    expected_j = shifted(vehicle_mass, vehicle_j, vehicle_cog - expected_cog) + shifted(box.mass_kg, j_box, payload_centre_c - expected_cog)
    assert np.allclose(plant.inertia_kgm2, expected_j, rtol=1e-4, atol=1e-9)


def test_unfolding_releases_the_payload_and_it_falls():
    plant, box = grasp_plant()
    plant.step(hover_command(math.radians(70.0)))
    assert plant.payload is box
    for _ in range(1500):
        plant.step(hover_command(0.0))
    assert plant.payload is None
    assert plant.mass_kg == pytest.approx(PARAMS.mass_kg)
    assert plant.payload_positions()["box"][2] == 0.0
    assert [e for _, e in plant.events] == ["grasped box", "released box"]


def test_stretched_vehicle_does_not_grasp():
    box = PayloadSpec("box", (0.0, 0.0, 0.0), (0.12, 0.15, 0.19), 0.077)
    plant = Plant(PARAMS, PlantConfig.ideal(), World(payloads=(box,)), position_w_m=(0.0, 0.0, 0.25), on_ground=False)
    plant.step(hover_command(0.0))
    assert plant.payload is None


def test_walls_report_contact_of_props_and_frame():
    wall = wall_with_gap("wall", (1.0, 0.0, 1.0), 0.43)
    for fold_deg, lateral, expect_contact in [(70.0, 0.0, False), (0.0, 0.0, False), (0.0, 0.05, True), (70.0, 0.12, True)]:
        fold = math.radians(fold_deg)
        plant = Plant(PARAMS, PlantConfig.ideal(), World(obstacles=wall), position_w_m=(0.0, lateral, 1.0), fold_rad=fold, on_ground=False)
        plant.set_state(velocity_w_m_s=(2.0, 0.0, 0.0))
        for _ in range(1000):
            plant.step(ActuatorCommand((0.0,) * 4, vm.servo_from_fold(PARAMS, fold), False))
            plant.set_state(velocity_w_m_s=(2.0, 0.0, 0.0), position_w_m=(plant.truth().cog_w_m[0], lateral + plant.cog_c_m[1], 1.0 + plant.cog_c_m[2]))
        assert plant.truth().position_w_m[0] > 1.5  # it went through the wall's plane
        assert bool(plant.contacts.contacts) == expect_contact, (fold_deg, lateral)
        if not expect_contact:
            width = vm.overall_width_m(PARAMS, fold)
            assert plant.contacts.min_clearance_m == pytest.approx((0.43 - width) / 2, abs=0.01)


def test_obstacle_signed_distance():
    box = Obstacle("b", (0.0, 0.0, 0.0), (1.0, 0.5, 0.25), yaw_rad=math.pi / 2)
    d = box.signed_distance(np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [1.0, 0.0, 0.0]]))
    assert d[0] == pytest.approx(-0.25)
    assert d[1] == pytest.approx(1.0)  # rotated: its 1 m half extent now runs along y
    assert d[2] == pytest.approx(0.5)


def test_landing_is_recorded_with_its_speed_and_the_vehicle_rests_level():
    plant = Plant(PARAMS, PlantConfig(), position_w_m=(0.0, 0.0, 0.6), on_ground=False)
    for _ in range(1000):
        plant.step(OFF)
    assert plant.on_ground
    assert len(plant.touchdowns) == 1
    t, speed = plant.touchdowns[0]
    lowest = 0.6 + min(vm.frame_points_c_m(PARAMS, 0.0)[:, 2])
    assert speed == pytest.approx(math.sqrt(2 * G * lowest), rel=0.03)
    assert plant.truth().velocity_w_m_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    assert plant.attitude_wxyz[1:3] == (0.0, 0.0)


def test_resting_imu_reads_gravity_up():
    plant = Plant(PARAMS, PlantConfig.ideal(), position_w_m=(0.0, 0.0, 0.0))
    plant.config = dataclasses.replace(plant.config, ground=True)
    for _ in range(10):
        plant.step(OFF)
    assert plant.specific_force_b() == pytest.approx((0.0, 0.0, G), abs=1e-6)


def fly(seed: int) -> tuple[np.ndarray, list]:
    wall = wall_with_gap("wall", (3.0, 0.0, 1.0), 0.43)
    world = World(obstacles=wall, payloads=(PayloadSpec("box", (1.0, 1.0, 0.0), (0.12, 0.15, 0.19), 0.077),))
    config = PlantConfig(seed=seed, aero=AeroConfig(wind_mean_w_m_s=(0.5, 0.0, 0.0), wind_gust_std_m_s=0.3))
    plant = Plant(PARAMS, config, world, position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER_W)
    samples = []

    def controller(now, observation):
        samples.extend(observation.mocap + observation.imu)
        return hover_command(math.radians(70.0) if now > 0.5 else 0.0)

    run = LockstepSim(plant, controller).run(2.0)
    return np.hstack([run.position_w_m, run.attitude_wxyz, run.rotor_speed_rad_s, run.fold_rad[:, None]]), samples


def test_same_seed_same_trajectory_bit_for_bit():
    a, sa = fly(7)
    b, sb = fly(7)
    assert np.array_equal(a, b)
    assert sa == sb and len(sa) > 900  # 2 s of IMU at 400 Hz and mocap at 100 Hz


def test_different_seeds_differ():
    a, sa = fly(7)
    b, sb = fly(8)
    assert not np.array_equal(a, b)
    assert sa != sb


def test_lockstep_runs_the_controller_at_its_rate_and_sensors_at_theirs():
    plant = Plant(PARAMS, PlantConfig.ideal(), position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER_W)
    ticks, mocap, imu = [], [], []

    def controller(now, observation):
        ticks.append(now)
        mocap.extend((now, m) for m in observation.mocap)
        imu.extend(observation.imu)
        return hover_command()

    LockstepSim(plant, controller, controller_rate_hz=400.0).run(1.0)
    assert len(ticks) == 400
    assert len(imu) == pytest.approx(400, abs=1)
    assert len(mocap) == pytest.approx(99, abs=1)  # 100 Hz, the first 10 ms still in flight
    # Every mocap frame reaches the controller after its latency, and no later than one tick after.
    assert all(0.010 - 1e-9 <= now - m.time_s <= 0.010 + 1 / 400 + 1e-9 for now, m in mocap)
