"""What crosses the controller's boundary: the estimated state, the setpoint, the command.

Conventions (DESIGN.md §4): SI units; world frame z up; body frame x forward, y left, z up,
origin at the CoG (paper §II-B); attitude as a unit quaternion (w, x, y, z) rotating body
vectors into the world; Euler angles ζ = (φ, θ, ψ) are ZYX (R = R_z(ψ) R_y(θ) R_x(φ)).
Rotor order front-left, rear-left, rear-right, front-right (companion.vehicle).
"""

from __future__ import annotations

from dataclasses import dataclass

from mypy_extensions import mypyc_attr

from companion.messages import Quat, Vec3

Vec4 = tuple[float, float, float, float]

ZERO3: Vec3 = (0.0, 0.0, 0.0)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class VehicleState:
    """The estimated state of the CoG: p, ṗ (world), attitude body → world, ω (body)."""

    position_w_m: Vec3
    velocity_w_m_s: Vec3
    attitude_wxyz: Quat
    rate_b_rad_s: Vec3

    def __init__(self, position_w_m: Vec3, velocity_w_m_s: Vec3, attitude_wxyz: Quat, rate_b_rad_s: Vec3) -> None:
        object.__setattr__(self, "position_w_m", position_w_m)
        object.__setattr__(self, "velocity_w_m_s", velocity_w_m_s)
        object.__setattr__(self, "attitude_wxyz", attitude_wxyz)
        object.__setattr__(self, "rate_b_rad_s", rate_b_rad_s)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class Setpoint:
    """The reference: p_d, ṗ_d, p̈_d (world) and the heading ψ_d, ψ̇_d (paper Fig. 2 inputs)."""

    position_w_m: Vec3
    velocity_w_m_s: Vec3 = ZERO3
    accel_w_m_s2: Vec3 = ZERO3
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0

    def __init__(
        self, position_w_m: Vec3, velocity_w_m_s: Vec3 = ZERO3, accel_w_m_s2: Vec3 = ZERO3, yaw_rad: float = 0.0,
        yaw_rate_rad_s: float = 0.0,
    ) -> None:
        object.__setattr__(self, "position_w_m", position_w_m)
        object.__setattr__(self, "velocity_w_m_s", velocity_w_m_s)
        object.__setattr__(self, "accel_w_m_s2", accel_w_m_s2)
        object.__setattr__(self, "yaw_rad", yaw_rad)
        object.__setattr__(self, "yaw_rate_rad_s", yaw_rate_rad_s)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class ControlOutput:
    """One tick's command and what the controller believes.

    `force_w_n` is the position loop's force f (eq. 20, or the PID's m(a + g)), `torque_b_nm`
    the body torque the attitude loop asked for (eq. 21 brought to the body frame) — both
    before the mixer; `rotor_thrust_n` is what the mixer could realise, and `saturated` says
    whether it had to give anything up. `attitude_setpoint` is ζ_d = (φ_d, θ_d, ψ_d) in
    radians. The diagnostics are m̂, b̂ = diag(Ĵ) and the observer's f̂_d (world) and τ̂_d
    (body); a controller without adaptation or observer reports its nominal values and zeros.
    """

    rotor_thrust_n: Vec4
    rotor_speed_rad_s: Vec4
    force_w_n: Vec3
    torque_b_nm: Vec3
    attitude_setpoint: Vec3
    saturated: bool
    mass_estimate_kg: float
    inertia_estimate_kgm2: Vec3
    force_disturbance_w_n: Vec3
    torque_disturbance_b_nm: Vec3
    adapting: bool = False  # the adaptation (eqs. 23–24) ran this tick: the estimates are inside their model's band

    def __init__(
        self, rotor_thrust_n: Vec4, rotor_speed_rad_s: Vec4, force_w_n: Vec3, torque_b_nm: Vec3,
        attitude_setpoint: Vec3, saturated: bool, mass_estimate_kg: float, inertia_estimate_kgm2: Vec3,
        force_disturbance_w_n: Vec3, torque_disturbance_b_nm: Vec3, adapting: bool = False,
    ) -> None:
        object.__setattr__(self, "rotor_thrust_n", rotor_thrust_n)
        object.__setattr__(self, "rotor_speed_rad_s", rotor_speed_rad_s)
        object.__setattr__(self, "force_w_n", force_w_n)
        object.__setattr__(self, "torque_b_nm", torque_b_nm)
        object.__setattr__(self, "attitude_setpoint", attitude_setpoint)
        object.__setattr__(self, "saturated", saturated)
        object.__setattr__(self, "mass_estimate_kg", mass_estimate_kg)
        object.__setattr__(self, "inertia_estimate_kgm2", inertia_estimate_kgm2)
        object.__setattr__(self, "force_disturbance_w_n", force_disturbance_w_n)
        object.__setattr__(self, "torque_disturbance_b_nm", torque_disturbance_b_nm)
        object.__setattr__(self, "adapting", adapting)
