"""Momentum-based disturbance observer (paper §III-A, eqs. 9–12; Ruggiero et al. 2014).

    f̂_d   = K_f (m ṗ − ∫ (f_c − m g + f̂_d) dt)                 (eq. 9, world frame)
    τ̂_d^b = K_t (J ω − ∫ (τ_c − ω × Jω + τ̂_d^b) dt)            (eq. 10, body frame, eq. 8)

Differentiating with the dynamics (eqs. 6, 8) gives the closed loop of eqs. 11–12,
d/dt f̂_d = K_f (f_d − f̂_d): each estimate is the true disturbance through a first-order
low-pass, 1 − e^{−K t} for a step.

Discrete time. Over one tick of length Δt the momentum changes by Δ(mṗ) and Δ(Jω); with the
command held over the tick (what the mixer applied on the previous tick) the raw disturbance
seen over the tick is

    r_f = Δ(mṗ)/Δt − f_c + m g,        r_τ = Δ(Jω)/Δt − τ_c + ½ (ω×Jω |_k−1 + ω×Jω |_k).

Differencing eq. 9 between ticks gives f̂_k = f̂_{k−1} + K Δt (r_k − f̂_{k−1}) (explicit Euler
for the ∫f̂_d term); the observer uses the exact zero-order-hold factor 1 − e^{−K Δt} in place
of K Δt, so that a constant disturbance is followed exactly as 1 − e^{−K t} at the ticks
(eqs. 11–12), at any tick rate, and a change of Δt or K never makes the estimate jump.

Varying mass and inertia. Translational momentum uses the current estimate m̂ on both sides
of the difference (m̂ (ṗ_k − ṗ_{k−1})): an update of m̂ is not a force. Angular momentum uses
J(α) at each tick (J_k ω_k − J_{k−1} ω_{k−1}), so the reaction of the folding arms
(d(Jω)/dt = J ω̇ + J̇ ω) is part of the model, not of the disturbance.
"""

from __future__ import annotations

from math import expm1

from mypy_extensions import mypyc_attr

from companion.control.gains import ObserverGains
from companion.messages import Vec3
from companion.vehicle import GRAVITY_M_S2


@mypyc_attr(serializable=True)
class DisturbanceObserver:
    """Estimates f̂_d (world, N) and τ̂_d^b (body, N m); call `update` then `set_applied` each tick."""

    __slots__ = ("_kf", "_kt", "_flim", "_tlim", "force_w_n", "torque_b_nm",
                 "_fc", "_tc", "_v", "_h", "_gyro", "_primed")

    def __init__(self, gains: ObserverGains) -> None:
        self._kf = tuple(float(k) for k in gains.k_f)
        self._kt = tuple(float(k) for k in gains.k_t)
        self._flim = gains.force_limit_n
        self._tlim = gains.torque_limit_nm
        self.reset()

    def reset(self) -> None:
        """Forget the estimates and the previous tick (the next update only primes)."""
        self.force_w_n: Vec3 = (0.0, 0.0, 0.0)
        self.torque_b_nm: Vec3 = (0.0, 0.0, 0.0)
        self._fc: Vec3 = (0.0, 0.0, 0.0)
        self._tc: Vec3 = (0.0, 0.0, 0.0)
        self._v: Vec3 = (0.0, 0.0, 0.0)
        self._h: Vec3 = (0.0, 0.0, 0.0)
        self._gyro: Vec3 = (0.0, 0.0, 0.0)
        self._primed = False

    def set_applied(self, force_w_n: Vec3, torque_b_nm: Vec3) -> None:
        """f_c (world) and τ_c (body) that act from now until the next `update`."""
        self._fc = force_w_n
        self._tc = torque_b_nm

    def set_applied_torque(self, torque_b_nm: Vec3) -> None:
        """τ_c alone: the torque the rotors produced over the tick (an actuator model's), in place of the command."""
        self._tc = torque_b_nm

    def update(self, dt: float, mass_kg: float, velocity_w_m_s: Vec3, inertia_diag: Vec3,
               rate_b_rad_s: Vec3) -> tuple[Vec3, Vec3]:
        """Advance eqs. 9–10 by one tick of `dt` seconds; dt ≤ 0 only re-primes. Returns (f̂_d, τ̂_d^b)."""
        vx, vy, vz = velocity_w_m_s
        wx, wy, wz = rate_b_rad_s
        hx, hy, hz = inertia_diag[0] * wx, inertia_diag[1] * wy, inertia_diag[2] * wz
        gx, gy, gz = wy * hz - wz * hy, wz * hx - wx * hz, wx * hy - wy * hx  # ω × Jω
        if self._primed and dt > 0.0:
            kf0, kf1, kf2 = self._kf
            kt0, kt1, kt2 = self._kt
            # 1 − e^{−KΔt} per axis, every tick: the tick length may jitter
            af0, af1, af2 = -expm1(-kf0 * dt), -expm1(-kf1 * dt), -expm1(-kf2 * dt)
            at0, at1, at2 = -expm1(-kt0 * dt), -expm1(-kt1 * dt), -expm1(-kt2 * dt)
            inv_dt = 1.0 / dt
            m_dt = mass_kg * inv_dt
            pvx, pvy, pvz = self._v
            fcx, fcy, fcz = self._fc
            fx, fy, fz = self.force_w_n
            lim = self._flim
            # eq. 9 (through eq. 11): momentum change minus the commanded force and gravity
            fx += af0 * (m_dt * (vx - pvx) - fcx - fx)
            fy += af1 * (m_dt * (vy - pvy) - fcy - fy)
            fz += af2 * (m_dt * (vz - pvz) - fcz + mass_kg * GRAVITY_M_S2 - fz)
            self.force_w_n = (lim if fx > lim else (-lim if fx < -lim else fx),
                              lim if fy > lim else (-lim if fy < -lim else fy),
                              lim if fz > lim else (-lim if fz < -lim else fz))
            phx, phy, phz = self._h
            pgx, pgy, pgz = self._gyro
            tcx, tcy, tcz = self._tc
            tx, ty, tz = self.torque_b_nm
            lim = self._tlim
            # eq. 10 (through eq. 12): angular momentum change minus τ_c, plus ω × Jω (trapezoid)
            tx += at0 * ((hx - phx) * inv_dt - tcx + 0.5 * (gx + pgx) - tx)
            ty += at1 * ((hy - phy) * inv_dt - tcy + 0.5 * (gy + pgy) - ty)
            tz += at2 * ((hz - phz) * inv_dt - tcz + 0.5 * (gz + pgz) - tz)
            self.torque_b_nm = (lim if tx > lim else (-lim if tx < -lim else tx),
                                lim if ty > lim else (-lim if ty < -lim else ty),
                                lim if tz > lim else (-lim if tz < -lim else tz))
        self._v = velocity_w_m_s
        self._h = (hx, hy, hz)
        self._gyro = (gx, gy, gz)
        self._primed = True
        return self.force_w_n, self.torque_b_nm
