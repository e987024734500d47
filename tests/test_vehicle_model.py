"""The vehicle model against the paper's numbers and an independent brute-force computation."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion import vehicle as vm
from companion.config_file import ConfigError, parse_toml

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "deploy" / "vehicle.toml"
FOLDS_DEG = np.linspace(0.0, 70.0, 15)


@pytest.fixture(scope="module")
def params() -> vm.VehicleParams:
    return vm.load_vehicle_params(str(SHIPPED))


def test_shipped_file_states_the_defaults(params):
    assert params == vm.VehicleParams()


def test_frame_side_matches_the_paper(params):
    assert vm.frame_side_m(params, 0.0) == pytest.approx(0.270, abs=0.001)
    assert 0.18 <= vm.frame_side_m(params, math.radians(70.0)) <= 0.19


def test_overall_width_matches_the_paper(params):
    # §IV-D: 41 cm stretched, 32 cm contracted, propellers included.
    assert vm.overall_width_m(params, 0.0) == pytest.approx(0.41, abs=0.01)
    assert vm.overall_width_m(params, math.radians(70.0)) == pytest.approx(0.32, abs=0.01)


def test_tip_to_tip_is_eq_1(params):
    f = params.frame
    for deg in FOLDS_DEG:
        a = math.radians(deg)
        assert vm.tip_to_tip_m(params, a) == pytest.approx(
            f.body_length_m + 2 * f.arm_length_m * math.cos(a) + 2 * f.motor_base_length_m)


def test_mass_is_the_paper_total(params):
    assert vm.mass_properties(params, 0.3).mass_kg == pytest.approx(0.805, abs=1e-12)


def test_inertia_is_diagonal_at_every_fold(params):
    for deg in FOLDS_DEG:
        j = vm.mass_properties(params, math.radians(deg)).inertia_kgm2
        off = j - np.diag(np.diag(j))
        assert np.abs(off).max() < 1e-9 * np.abs(np.diag(j)).max()
        assert np.all(np.diag(j) > 0.0)


def test_folding_reduces_roll_and_pitch_inertia(params):
    stretched = vm.mass_properties(params, 0.0).inertia_kgm2
    folded = vm.mass_properties(params, math.radians(70.0)).inertia_kgm2
    assert folded[0, 0] < stretched[0, 0]
    assert folded[1, 1] < stretched[1, 1]


def test_folding_moves_cog_down_and_rotors_in_and_down(params):
    cog0 = vm.mass_properties(params, 0.0).cog_c_m
    cog70 = vm.mass_properties(params, math.radians(70.0)).cog_c_m
    assert cog70[2] < cog0[2]
    assert np.allclose(cog70[:2], 0.0, atol=1e-12)
    r0 = vm.rotor_positions_c_m(params, 0.0)
    r70 = vm.rotor_positions_c_m(params, math.radians(70.0))
    drop = r0[:, 2] - r70[:, 2]
    assert np.allclose(drop, params.frame.arm_length_m * math.sin(math.radians(70.0)))
    # DESIGN.md §5: the roll/pitch arm shrinks about 30 %.
    arm0 = np.abs(vm.rotor_positions_b_m(params, 0.0)[:, 1]).max()
    arm70 = np.abs(vm.rotor_positions_b_m(params, math.radians(70.0))[:, 1]).max()
    assert 0.25 < 1.0 - arm70 / arm0 < 0.35


def _sample_box(rng, n, centre, rotation, size):
    local = (rng.random((n, 3)) - 0.5) * np.asarray(size)
    return centre + local @ rotation.T


def _sample_cylinder(rng, n, centre, radius, height):
    r = radius * np.sqrt(rng.random(n))
    t = 2 * math.pi * rng.random(n)
    z = (rng.random(n) - 0.5) * height
    return centre + np.column_stack([r * np.cos(t), r * np.sin(t), z])


def brute_force(params: vm.VehicleParams, fold: float, n: int = 40000, seed: int = 1):
    """Sampled point masses, placed from the paper's geometry without using companion.vehicle's parts."""
    rng = np.random.default_rng(seed)
    f, m = params.frame, params.mass
    clouds = [(m.body_kg, _sample_box(rng, n, np.zeros(3), np.eye(3), (f.body_length_m, f.body_length_m, f.body_height_m)))]
    for az in vm.ROTOR_AZIMUTH_RAD:
        u = np.array([math.cos(az), math.sin(az), 0.0])
        t = np.array([-math.sin(az), math.cos(az), 0.0])
        z = np.array([0.0, 0.0, 1.0])
        hinge = u * f.body_length_m / 2 + z * f.hinge_height_m
        arm_axis = math.cos(fold) * u - math.sin(fold) * z
        arm_up = math.sin(fold) * u + math.cos(fold) * z
        arm_rot = np.column_stack([arm_axis, t, arm_up])
        clouds.append((m.arm_kg, _sample_box(rng, n, hinge + arm_axis * f.arm_length_m / 2, arm_rot,
                                              (f.arm_length_m, f.arm_width_m, f.arm_height_m))))
        joint_b = hinge + arm_axis * f.arm_length_m
        level = np.column_stack([u, t, z])
        clouds.append((m.motor_base_kg, _sample_box(rng, n, joint_b + u * f.motor_base_length_m / 2, level,
                                                     (f.motor_base_length_m, f.motor_base_width_m, f.motor_base_height_m))))
        motor = joint_b + u * f.motor_base_length_m + z * (f.motor_base_height_m + f.motor_height_m) / 2
        clouds.append((m.rotor_kg, _sample_cylinder(rng, n, motor, f.motor_radius_m, f.motor_height_m)))
    masses = np.concatenate([np.full(len(c), mk / len(c)) for mk, c in clouds])
    points = np.vstack([c for _, c in clouds])
    cog = masses @ points / masses.sum()
    r = points - cog
    inertia = np.einsum("i,ij,ik->jk", masses, r, r)
    inertia = np.eye(3) * np.trace(inertia) - inertia
    return masses.sum(), cog, inertia


@pytest.mark.parametrize("fold_deg", [0.0, 35.0, 70.0])
def test_inertia_agrees_with_brute_force_within_one_percent(params, fold_deg):
    fold = math.radians(fold_deg)
    mass, cog, inertia = brute_force(params, fold)
    model = vm.mass_properties(params, fold)
    assert model.mass_kg == pytest.approx(mass)
    assert np.allclose(model.cog_c_m, cog, atol=3e-4)
    for k in range(3):
        assert model.inertia_kgm2[k, k] == pytest.approx(inertia[k, k], rel=0.01)


def test_servo_and_fold_are_proportional(params):
    assert vm.fold_from_servo(params, math.radians(50.0)) == pytest.approx(math.radians(70.0))
    assert vm.fold_from_servo(params, math.radians(25.0)) == pytest.approx(math.radians(35.0))
    assert vm.servo_from_fold(params, vm.fold_from_servo(params, 0.3)) == pytest.approx(0.3)


@pytest.mark.parametrize("fold_deg", [0.0, 70.0])
def test_allocation_matrix_maps_hover_to_pure_thrust(params, fold_deg):
    a = vm.allocation_matrix(params, math.radians(fold_deg))
    wrench = a @ np.full(4, params.mass_kg * vm.GRAVITY_M_S2 / 4)
    assert wrench[0] == pytest.approx(params.mass_kg * vm.GRAVITY_M_S2)
    assert np.allclose(wrench[1:], 0.0, atol=1e-12)
    # More thrust on the left (+y) rotors gives +τx: the left side rises.
    left = a @ np.array([1.0, 1.0, 0.0, 0.0])
    assert left[1] > 0 and abs(left[2]) < 1e-12
    assert np.linalg.matrix_rank(a) == 4


def _write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "vehicle.toml"
    path.write_text(text)
    return str(path)


def test_unknown_key_is_rejected_with_file_line_and_key(tmp_path):
    path = _write(tmp_path, "[frame]\nbody_length_m = 0.122\narm_lenght_m = 0.09\n")
    with pytest.raises(ConfigError) as err:
        vm.load_vehicle_params(path)
    assert err.value.line == 3
    assert err.value.key == "frame.arm_lenght_m"
    assert "did you mean 'arm_length_m'" in str(err.value)
    assert str(err.value).startswith(f"{path}:3:")


def test_wrong_type_is_rejected_with_line(tmp_path):
    path = _write(tmp_path, "# header\n\n[mass]\nbody_kg = \"heavy\"\n")
    with pytest.raises(ConfigError) as err:
        vm.load_vehicle_params(path)
    assert (err.value.line, err.value.key) == (4, "mass.body_kg")
    assert "expected a number" in err.value.message


def test_unknown_table_and_non_physical_values_are_rejected(tmp_path):
    with pytest.raises(ConfigError) as err:
        vm.load_vehicle_params(_write(tmp_path, "[rotors]\nk = 1\n"))
    assert err.value.key == "rotors" and err.value.line == 1
    with pytest.raises(ConfigError) as err:
        vm.load_vehicle_params(_write(tmp_path, "[mass]\nrotor_kg = -0.1\n"))
    assert err.value.key == "mass.rotor_kg" and err.value.line == 2
    with pytest.raises(ConfigError) as err:
        vm.load_vehicle_params(_write(tmp_path, "[frame]\nfold_max_deg = 95\n"))
    assert err.value.key == "frame.fold_max_deg" and err.value.line == 2


def test_degrees_in_the_file_are_radians_inside(tmp_path):
    params = vm.load_vehicle_params(_write(tmp_path, "[frame]\nfold_max_deg = 60\n[servo]\nslew_deg_s = 300\n"))
    assert params.frame.fold_max_rad == pytest.approx(math.radians(60))
    assert params.servo.slew_rad_s == pytest.approx(math.radians(300))


def test_toml_syntax_error_names_the_line():
    with pytest.raises(ConfigError) as err:
        parse_toml("[frame]\nbody_length_m = = 1\n", "x.toml")
    assert err.value.line == 2 and err.value.file == "x.toml"


def test_mq_sim_model_json():
    out = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "model", "--fold-deg", "70", "--json"],
                         capture_output=True, text=True, check=True, cwd=ROOT)
    data = json.loads(out.stdout)
    assert data["fold_deg"] == pytest.approx(70.0)
    assert 0.18 <= data["frame_side_m"] <= 0.19
    assert data["mass_kg"] == pytest.approx(0.805)
    assert len(data["cog_offset_m"]) == 3
    assert np.array(data["inertia_kgm2"]).shape == (3, 3)
    assert np.array(data["rotor_positions_m"]).shape == (4, 3)
    assert data["overall_width_m"] == pytest.approx(data["frame_side_m"] + 0.14)


def test_mq_sim_model_rejects_a_fold_outside_the_range():
    out = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "model", "--fold-deg", "80"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2
    assert "outside the fold range 0–70°" in out.stderr
