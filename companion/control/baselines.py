"""Baselines with the ASMC's interface (DESIGN.md §6).

- `pid`: a PX4-like cascade, `CascadePid` below.
- `asmc-nodob`: the ASMC of `asmc.py` with its observer switched off (`use_observer=False`);
  no separate copy of the law (see `controller.make_controller`).

The PX4-like cascade (PX4 mc_pos_control and mc_att_control, re-derived, not copied):
position P → velocity PID (derivative on the measured acceleration, integrator clamped)
→ acceleration → force f = m (a + g) → attitude from f and ψ_d (the same Lee construction
as the ASMC, with a tilt limit) → attitude P on the quaternion error q_e = q⁻¹ q_d
(ω_sp = 2 sign(q_e,w) K ∘ q_e,xyz, plus the yaw-rate feed-forward ψ̇_d Rᵀe_z) → rate PID.
PX4's rate loop outputs a normalised torque; here the rate PID gives an angular acceleration
that is multiplied by J(α), so its gains keep their meaning as the arms fold.
"""

from __future__ import annotations

import math

from companion.control.attitude import attitude_from_force
from companion.control.gains import PidGains
from companion.control.types import Setpoint, VehicleState
from companion.quaternion import euler_to_quat
from companion.messages import Vec3
from companion.vehicle import GRAVITY_M_S2

_TWO_PI = 2.0 * math.pi


def _clamp(x: float, limit: float) -> float:
    return limit if x > limit else (-limit if x < -limit else x)


class CascadePid:
    """PX4-like cascaded PID; `update` returns what the ASMC's does."""

    __slots__ = ("gains", "_mass", "_vel_int", "_rate_int", "_prev_v", "_prev_w",
                 "_acc_f", "_wdot_f", "_primed", "_inertia")

    def __init__(self, gains: PidGains, mass_nominal_kg: float) -> None:
        self.gains = gains
        self._mass = mass_nominal_kg
        self.reset()

    def reset(self) -> None:
        """Clear integrators and derivative filters."""
        self._vel_int = (0.0, 0.0, 0.0)
        self._rate_int = (0.0, 0.0, 0.0)
        self._prev_v = (0.0, 0.0, 0.0)
        self._prev_w = (0.0, 0.0, 0.0)
        self._acc_f = (0.0, 0.0, 0.0)
        self._wdot_f = (0.0, 0.0, 0.0)
        self._primed = False
        self._inertia = (0.0, 0.0, 0.0)

    @property
    def mass_estimate_kg(self) -> float:
        """The nominal mass (no adaptation)."""
        return self._mass

    @property
    def mass_resolution_kg(self) -> float:
        """0: the mass is the nominal one, never estimated."""
        return 0.0

    @property
    def adapting(self) -> bool:
        """Never: the cascade learns no model."""
        return False

    @property
    def inertia_estimate_kgm2(self) -> Vec3:
        """J(α) of the last tick (no adaptation)."""
        return self._inertia

    @property
    def disturbance_estimate(self) -> tuple[Vec3, Vec3]:
        """No observer: zeros."""
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)

    def applied(self, thrust_n: float, torque_b_nm: Vec3, saturated: bool) -> None:
        """Nothing to learn from the applied wrench (kept for the common interface)."""

    def update(self, dt: float, state: VehicleState, setpoint: Setpoint,
               inertia_model_kgm2: Vec3, rotor_height_m: float = 0.0) -> tuple[Vec3, Vec3, Vec3, float]:
        """One tick: (f world N, τ^b body N m, ζ_d rad, thrust T N); dt ≤ 0 means no integration.
        `rotor_height_m` (the ASMC's drag-moment lever) is not used by this law."""
        g = self.gains
        integrate = dt > 0.0 and self._primed
        px, py, pz = state.position_w_m
        vx, vy, vz = state.velocity_w_m_s
        qw, qx, qy, qz = state.attitude_wxyz
        wx, wy, wz = state.rate_b_rad_s
        pdx, pdy, pdz = setpoint.position_w_m
        vfx, vfy, vfz = setpoint.velocity_w_m_s
        afx, afy, afz = setpoint.accel_w_m_s2

        # position P → velocity setpoint (with feed-forward), speed-limited
        kp = g.pos_p
        vsx, vsy = vfx + kp[0] * (pdx - px), vfy + kp[1] * (pdy - py)
        vsz = vfz + kp[2] * (pdz - pz)
        horizontal = math.hypot(vsx, vsy)
        if horizontal > g.vel_max_xy_m_s:
            scale = g.vel_max_xy_m_s / horizontal
            vsx, vsy = vsx * scale, vsy * scale
        vsz = g.vel_max_up_m_s if vsz > g.vel_max_up_m_s else (-g.vel_max_down_m_s if vsz < -g.vel_max_down_m_s else vsz)

        # velocity PID → acceleration setpoint
        evx, evy, evz = vsx - vx, vsy - vy, vsz - vz
        ix, iy, iz = self._vel_int
        ax_f, ay_f, az_f = self._acc_f
        if integrate:
            ki, lim = g.vel_i, g.vel_i_limit_m_s2
            ix = _clamp(ix + ki[0] * evx * dt, lim[0])
            iy = _clamp(iy + ki[1] * evy * dt, lim[1])
            iz = _clamp(iz + ki[2] * evz * dt, lim[2])
            self._vel_int = (ix, iy, iz)
            pvx, pvy, pvz = self._prev_v
            a = -math.expm1(-_TWO_PI * g.accel_d_cutoff_hz * dt)
            ax_f += a * ((vx - pvx) / dt - ax_f)
            ay_f += a * ((vy - pvy) / dt - ay_f)
            az_f += a * ((vz - pvz) / dt - az_f)
            self._acc_f = (ax_f, ay_f, az_f)
        self._prev_v = (vx, vy, vz)
        kv, kd = g.vel_p, g.vel_d
        m = self._mass
        fx = m * (afx + kv[0] * evx + ix - kd[0] * ax_f)
        fy = m * (afy + kv[1] * evy + iy - kd[1] * ay_f)
        fz = m * (afz + kv[2] * evz + iz - kd[2] * az_f + GRAVITY_M_S2)

        # thrust vector → attitude setpoint and collective thrust
        (phd, thd, psd), _ = attitude_from_force((fx, fy, fz), setpoint.yaw_rad, g.tilt_max_rad)
        r13 = 2.0 * (qx * qz + qw * qy)
        r23 = 2.0 * (qy * qz - qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        thrust = max(0.0, fx * r13 + fy * r23 + fz * r33)

        # attitude P on the quaternion error q_e = q⁻¹ ⊗ q_d (body frame)
        dw, dx, dy, dz = euler_to_quat(phd, thd, psd)
        ew = qw * dw + qx * dx + qy * dy + qz * dz
        ex = qw * dx - qx * dw - qy * dz + qz * dy
        ey = qw * dy + qx * dz - qy * dw - qz * dx
        ez = qw * dz - qx * dy + qy * dx - qz * dw
        sign = 2.0 if ew >= 0.0 else -2.0
        ka = g.att_p
        yaw_rate = setpoint.yaw_rate_rad_s  # ψ̇_d about world z, in body axes: Rᵀ e_z ψ̇_d
        rsx = sign * ka[0] * ex + 2.0 * (qx * qz - qw * qy) * yaw_rate
        rsy = sign * ka[1] * ey + 2.0 * (qy * qz + qw * qx) * yaw_rate
        rsz = sign * ka[2] * ez + r33 * yaw_rate
        rsx, rsy = _clamp(rsx, g.rate_max_rp_rad_s), _clamp(rsy, g.rate_max_rp_rad_s)
        rsz = _clamp(rsz, g.rate_max_yaw_rad_s)

        # rate PID → angular acceleration → torque J(α) ω̇
        erx, ery, erz = rsx - wx, rsy - wy, rsz - wz
        jx, jy, jz = self._rate_int
        wdx, wdy, wdz = self._wdot_f
        if integrate:
            ki, lim = g.rate_i, g.rate_i_limit_rad_s2
            jx = _clamp(jx + ki[0] * erx * dt, lim[0])
            jy = _clamp(jy + ki[1] * ery * dt, lim[1])
            jz = _clamp(jz + ki[2] * erz * dt, lim[2])
            self._rate_int = (jx, jy, jz)
            pwx, pwy, pwz = self._prev_w
            a = -math.expm1(-_TWO_PI * g.rate_d_cutoff_hz * dt)
            wdx += a * ((wx - pwx) / dt - wdx)
            wdy += a * ((wy - pwy) / dt - wdy)
            wdz += a * ((wz - pwz) / dt - wdz)
            self._wdot_f = (wdx, wdy, wdz)
        self._prev_w = (wx, wy, wz)
        kr, kdr = g.rate_p, g.rate_d
        ix_, iy_, iz_ = self._inertia = inertia_model_kgm2
        tx = ix_ * (kr[0] * erx + jx - kdr[0] * wdx)
        ty = iy_ * (kr[1] * ery + jy - kdr[1] * wdy)
        tz = iz_ * (kr[2] * erz + jz - kdr[2] * wdz)
        self._primed = True
        return (fx, fy, fz), (tx, ty, tz), (phd, thd, psd), thrust
