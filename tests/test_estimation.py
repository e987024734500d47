"""Mocap + IMU fusion against the simulator's truth: accuracy, latency compensation, bias, bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion import vehicle as vm
from companion.estimation import Estimator
from companion.messages import ActuatorCommand, MocapPose
from sim_bridge.config import ImuConfig, MocapConfig, PlantConfig
from sim_bridge.lockstep import LockstepSim
from sim_bridge.plant import Plant

PARAMS = vm.VehicleParams()
HOVER = vm.hover_rotor_speed_rad_s(PARAMS)


def fly(config: PlantConfig, seconds: float, velocity=(0.0, 0.0, 0.0), restamp: bool = False, fold_every_s=None):
    """Open-loop hover (a steady drift) with the estimator fed as the flight core would feed it."""
    plant = Plant(PARAMS, config, position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER)
    plant.set_state(velocity_w_m_s=velocity)
    estimator = Estimator()
    errors = []

    def controller(now, observation):
        poses = observation.mocap
        if restamp:  # pretend each pose was captured when it arrived: no latency compensation
            poses = tuple(dataclasses.replace(p, time_s=now) for p in poses)
        for sample in sorted(poses + observation.imu, key=lambda s: s.time_s):
            (estimator.correct if isinstance(sample, MocapPose) else estimator.predict)(sample)
        if now > 0.5:
            truth, est = plant.truth(), estimator.estimate()
            q, qt = est.attitude_wxyz, truth.attitude_wxyz
            errors.append((np.linalg.norm(np.subtract(est.position_w_m, truth.position_w_m)),
                           np.linalg.norm(np.subtract(est.velocity_w_m_s, truth.velocity_w_m_s)),
                           2 * math.acos(min(1.0, abs(sum(a * b for a, b in zip(q, qt)))))))
        fold = math.radians(50.0) if fold_every_s and int(now / fold_every_s) % 2 else 0.0
        return ActuatorCommand((HOVER,) * 4, fold, True)

    LockstepSim(plant, controller).run(seconds)
    return np.array(errors), estimator


def sensors_only(seed=1, **mocap) -> PlantConfig:
    return dataclasses.replace(PlantConfig.ideal(seed=seed), mocap=MocapConfig(**mocap))


def test_estimate_tracks_truth_through_noise_and_folding():
    errors, estimator = fly(sensors_only(), 4.0, fold_every_s=1.0)
    rms_position = math.sqrt(np.mean(errors[:, 0] ** 2))
    assert rms_position < 0.002
    assert errors[:, 1].max() < 0.03
    assert math.degrees(errors[:, 2].max()) < 0.5
    assert estimator.estimate().converged


def test_latency_is_compensated():
    config = sensors_only(latency_s=0.03)
    compensated, _ = fly(config, 2.0, velocity=(1.0, 0.0, 0.0))
    ignored, _ = fly(config, 2.0, velocity=(1.0, 0.0, 0.0), restamp=True)
    # Ignoring 30 ms at 1 m/s lags ~3 cm; compensating removes most of it.
    assert np.mean(ignored[-100:, 0]) > 0.02
    assert np.mean(compensated[-100:, 0]) < 0.2 * np.mean(ignored[-100:, 0])


def test_gyro_bias_is_learned():
    config = dataclasses.replace(PlantConfig.ideal(seed=4), imu=ImuConfig(gyro_bias_initial_std=0.05, gyro_bias_walk=0.0))
    plant = Plant(PARAMS, config, position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER)
    estimator = Estimator()

    def controller(now, observation):
        for sample in sorted(observation.mocap + observation.imu, key=lambda s: s.time_s):
            (estimator.correct if isinstance(sample, MocapPose) else estimator.predict)(sample)
        return ActuatorCommand((HOVER,) * 4, 0.0, True)

    sim = LockstepSim(plant, controller)
    sim.run(10.0)
    true_bias = np.array(sim.imu.gyro_bias)
    assert np.linalg.norm(true_bias) > 0.02
    assert np.allclose(estimator.estimate().gyro_bias_b_rad_s, true_bias, atol=0.15 * np.abs(true_bias).max())


@pytest.mark.parametrize("pose", [
    MocapPose(1.0, (math.nan, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),
    MocapPose(1.0, (0.0, 0.0, 1.0), (2.0, 0.0, 0.0, 0.0)),
    MocapPose(1.0, (0.0, math.inf, 1.0), (1.0, 0.0, 0.0, 0.0)),
])
def test_bad_poses_are_counted_and_change_nothing(pose):
    estimator = Estimator()
    estimator.correct(MocapPose(0.0, (0.1, 0.2, 1.0), (1.0, 0.0, 0.0, 0.0)))
    before = estimator.estimate()
    assert estimator.correct(pose) is False
    assert estimator.poses_rejected == 1
    assert estimator.estimate() == before


def test_stale_or_reordered_pose_is_rejected():
    estimator = Estimator()
    estimator.correct(MocapPose(1.0, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)))
    assert estimator.correct(MocapPose(0.5, (5.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))) is False
    assert estimator.estimate().position_w_m == (0.0, 0.0, 1.0)
