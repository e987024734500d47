"""Simulated sensors: motion capture and IMU, each seeded, each with its own rate.

They read the plant's truth and hand out the companion's own sample types
(companion/messages.py), the same ones the daemon decodes from the wire in the lab.
"""

from __future__ import annotations

import math
from collections import deque

from mypy_extensions import mypyc_attr

from companion.messages import ImuSample, MocapPose
from companion.quaternion import quat_from_rotation_vector, quat_multiply
from sim_bridge.config import ImuConfig, MocapConfig
from sim_bridge.noise import NormalStream
from sim_bridge.plant import Plant


@mypyc_attr(serializable=True)
class Mocap:
    """A Vicon-class motion-capture system: pose of the centre frame at a fixed rate.

    Each frame is sampled at its capture time, corrupted by white noise, and delivered
    `latency_s` later; dropouts lose every frame for `dropout_duration_s`.
    """

    def __init__(self, config: MocapConfig, noise: NormalStream) -> None:
        self.config = config
        self._noise = noise
        self._period = 1.0 / config.rate_hz
        self._next_capture_s = 0.0
        self._pending: deque[tuple[float, MocapPose]] = deque()
        self._dropout_until_s = -1.0
        self.frames_captured = 0
        self.frames_dropped = 0

    def poll(self, plant: Plant) -> list[MocapPose]:
        """Capture if a frame is due at the plant's time; return frames whose latency has passed."""
        now = plant.time_s
        cfg = self.config
        if now + 1e-12 >= self._next_capture_s:
            self._next_capture_s += self._period
            if cfg.dropout_probability > 0.0 and now >= self._dropout_until_s and self._noise.uniform() < cfg.dropout_probability:
                self._dropout_until_s = now + cfg.dropout_duration_s
            if now < self._dropout_until_s:
                self.frames_dropped += 1
            else:
                noise = self._noise
                px, py, pz = plant.centre_position()
                sp, sa = cfg.position_noise_m, cfg.attitude_noise_rad
                q = quat_multiply(plant.attitude_wxyz,
                                  quat_from_rotation_vector(sa * noise.next(), sa * noise.next(), sa * noise.next()))  # q ⊗ exp(½ r)
                pose = MocapPose(now, (px + sp * noise.next(), py + sp * noise.next(), pz + sp * noise.next()), q)
                self._pending.append((now + cfg.latency_s, pose))
                self.frames_captured += 1
        out = []
        while self._pending and self._pending[0][0] <= now + 1e-12:
            out.append(self._pending.popleft()[1])
        return out


@mypyc_attr(serializable=True)
class Imu:
    """An MPU-6050-class IMU at the centre frame origin: white noise plus random-walk bias.

    Each sample is the mean of the true specific force and rate over the sample period (the
    sensor's anti-aliasing filter, or a delta-velocity output), so short events such as the
    start of a fold are integrated, not missed between samples. White noise per sample has
    σ = density · √rate; the bias walks by density · √dt each sample.
    """

    def __init__(self, config: ImuConfig, noise: NormalStream) -> None:
        self.config = config
        self._noise = noise
        self._period = 1.0 / config.rate_hz
        self._next_s = 0.0
        n = noise.next
        self.gyro_bias = [config.gyro_bias_initial_std * n() for _ in range(3)]
        self.accel_bias = [config.accel_bias_initial_std * n() for _ in range(3)]
        self._gyro_sigma = config.gyro_noise_density * math.sqrt(config.rate_hz)
        self._accel_sigma = config.accel_noise_density * math.sqrt(config.rate_hz)
        self._gyro_walk = config.gyro_bias_walk * math.sqrt(self._period)
        self._accel_walk = config.accel_bias_walk * math.sqrt(self._period)
        self._sum = [0.0] * 6
        self._count = 0

    def poll(self, plant: Plant) -> list[ImuSample]:
        """Call once per plant step: accumulates the truth, and samples when one is due."""
        now = plant.time_s
        acc = self._sum
        fx, fy, fz = plant.specific_force_b()
        wx, wy, wz = plant.rate_b_rad_s
        acc[0] += fx
        acc[1] += fy
        acc[2] += fz
        acc[3] += wx
        acc[4] += wy
        acc[5] += wz
        self._count += 1
        if now + 1e-12 < self._next_s:
            return []
        self._next_s += self._period
        inv = 1.0 / self._count
        f = (acc[0] * inv, acc[1] * inv, acc[2] * inv)
        w = (acc[3] * inv, acc[4] * inv, acc[5] * inv)
        self._sum = [0.0] * 6
        self._count = 0
        noise = self._noise
        gb, ab = self.gyro_bias, self.accel_bias
        for k in range(3):
            gb[k] += self._gyro_walk * noise.next()
            ab[k] += self._accel_walk * noise.next()
        gs, as_ = self._gyro_sigma, self._accel_sigma
        return [ImuSample(now,
                          (f[0] + ab[0] + as_ * noise.next(), f[1] + ab[1] + as_ * noise.next(), f[2] + ab[2] + as_ * noise.next()),
                          (w[0] + gb[0] + gs * noise.next(), w[1] + gb[1] + gs * noise.next(), w[2] + gb[2] + gs * noise.next()))]
