"""Data that crosses the flight core's boundary: sensor samples in, actuator commands out.

These are the core's own types, independent of any wire format: the daemon's link shells
decode Arduino frames and MAVLink into them, and the simulator builds them directly in
lockstep. World frame z up; body frame x forward, y left, z up (DESIGN.md §4).
"""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # (w, x, y, z), body → world


@dataclass(frozen=True, slots=True)
class MocapPose:
    """A motion-capture pose of the centre frame {F_c}, valid at `time_s` (before latency)."""

    time_s: float
    position_w_m: Vec3
    attitude_wxyz: Quat


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU sample in the body frame: specific force and angular rate."""

    time_s: float
    accel_b_m_s2: Vec3
    gyro_b_rad_s: Vec3


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """What the flight core asks of the actuators for the next control period.

    `rotor_speed_rad_s` in rotor order front-left, rear-left, rear-right, front-right;
    `fold_servo_rad` is the central servo angle γ (the fold angle α ∝ γ).
    """

    rotor_speed_rad_s: tuple[float, float, float, float]
    fold_servo_rad: float
    armed: bool
