"""Cascade adaptive sliding-mode controller with disturbance compensation (paper §III-B).

Position loop (world frame) → force f (eq. 20) → desired attitude ζ_d from f and ψ_d (Lee
2010, `attitude.attitude_from_force`) → attitude loop in ZYX Euler coordinates → generalised
torque τ (eq. 21) → body torque τ^b = W⁻ᵀ τ. The observer's f̂_d and τ̂_d (eqs. 9–12) are
subtracted as feed-forward; m̂ and b̂ = diag(Ĵ) adapt by eqs. 23–24.

    e1 = p − p_d,  e2 = ζ − ζ_d  (ψ error wrapped to [−π, π))                      (13)
    s1 = ė1 + Λ1 e1 = ṗ − ṗ_r                                                       (14)
    s2 = ė2 + Λ2 e2 = ζ̇ − ζ̇_r                                                       (15)
    ṗ_r = ṗ_d − Λ1 e1,  ζ̇_r = ζ̇_d − Λ2 e2  (so p̈_r = p̈_d − Λ1 ė1, ζ̈_r = ζ̈_d − Λ2 ė2) (16)
    B ζ̈_r + C ζ̇_r = Y(ζ̈_r, ζ̇_r, ζ̇, ζ) b                                             (17)
    Δ1 = s1 − σ1 sat(s1/σ1),  Δ2 = s2 − σ2 sat(s2/σ2)                              (18, 19)
    f = m̂ (g + p̈_r) − K_p1 Δ1 − K_p2 sat(s1/σ1) − f̂_d                              (20)
    τ = Y b̂ − K_ζ1 Δ2 − (K_ζ2 − σ2 C) sat(s2/σ2) − Wᵀ τ̂_d^b                          (21)
    m̂̇ = −Γ1⁻¹ (g + p̈_r)ᵀ Δ1,   b̂̇ = −Γ2⁻¹ Yᵀ Δ2                                    (23, 24)

with g = (0, 0, g) (eq. 6: m p̈ + m g = f + f_d, world z up), B = WᵀJW and
C = WᵀJẆ − WᵀS(JWζ̇)W (`attitude`; Ḃ − 2C is skew-symmetric, DESIGN.md §6).

The regressor. With ω = Wζ̇ (measured body rate), a = Wζ̈_r, u = Ẇζ̇_r and c = Wζ̇_r,

    Y b = Wᵀ [ (a + u) ∘ b + c × (ω ∘ b) ]

(B ζ̈_r = WᵀJa; WᵀJẆζ̇_r = WᵀJu; −WᵀS(Jω)c = Wᵀ(c × Jω)), so Y = Wᵀ [diag(a + u) + S(c) diag(ω)]
and Yᵀ Δ2 = (a + u) ∘ d + ω ∘ (d × c) with d = WΔ2. Because τ^b = W⁻ᵀτ, the Wᵀ in front of
Y b̂, of σ2 C sat and of the observer term cancels: only the K_ζ terms are mapped by W⁻ᵀ.

Inertia estimate. b̂ = J(α) ∘ (1 + ρ): it starts at the model's J(α), follows J(α) as the
arms fold, and eq. 24 integrates the learned relative correction ρ̇ = b̂̇ / J(α), projected onto
b̂ ∈ [inertia_min_ratio, inertia_max_ratio] · J(α). m̂ starts at the nominal mass and is
projected onto [mass_min_ratio, mass_max_ratio] · m_nominal. With `freeze_adaptation_when_saturated`
neither adapts on a tick after the mixer had to give something up (the law was not applied).

Desired attitude rates. ζ̇_d, ζ̈_d come from finite differences of ζ_d: the difference of
(φ_d, θ_d) over the tick through a first-order low-pass (cut-off `ref_rate_cutoff_hz`, factor
1 − e^{−2π f_c Δt}) gives ζ̇_d; the difference of that through a second low-pass
(`ref_accel_cutoff_hz`) gives ζ̈_d; both are clamped (`ref_*_limit`). The heading rate is the
setpoint's ψ̇_d, and ψ̈_d its filtered difference. The first tick (and any tick with Δt ≤ 0)
only primes the differences: no integration, zero desired rates.

Rotor drag. The drag force d̂ v_d is fed forward in eq. 20 (Faessler, Franchi & Scaramuzza
2018), and its moment about the CoG in eq. 21: the drag acts in the rotor plane, h(α) above the
CoG (`controller.InertiaTable`), so τ^b gets −d̂ h (v_d,b,y, −v_d,b,x, 0). The observer is told
both at the measured velocity, so f̂_d and τ̂_d are what the model leaves out. d̂ learns from
what f̂_d still shows along the velocity, d̂̇ = −γ_d f̃ᵀ ṽ / (v0² + |ṽ|²), with f̃ and ṽ the
horizontal f̂_d and v less their means through a low-pass of `drag_excitation_filter_per_s`
(0.5 /s). In a steady wind w the drag of the air-relative velocity is −D v + D w: the constant
D w sits in f̂_d, and with f̂_d, v themselves (the law before) it was learned as drag wherever
the velocity pointed, so on a circle d̂ swung over its range every lap. Drag and a steady wind
cannot be told apart at a constant velocity; only a velocity that changes shows the drag, and
that is what ṽ keeps. In the campaign's circles with 2–3 m/s of wind and drag ×2–3 (gusts off)
the rms went from 29–32 to 22–28 mm, about what a d̂ fixed at the true drag gives (20–28); the
nominal and drag ×0 / ×3 circles did not move (5.87 / 6.25 / 7.28 mm rms before, 5.85 / 6.22 / 7.21 after).

Actuation prediction (not in the paper; `actuation_prediction`). Between the torque of eq. 21
and the body sit the transport to the board, the ESC refresh (a 20 ms hold at 50 Hz: 10 ms of
delay on average) and the motor lag (T_m ≈ 36 ms): D = `actuation_transport_delay_s` + ½/f_ESC
of pure delay, then T_m (`make_controller` takes f_ESC and T_m from the vehicle model). Outside
the boundary layer the law's slope K_ζ1 crosses over at 5–6 Hz, where that delay leaves too little
phase: with 50 Hz ESCs and motors twice the model's T_m, roll and pitch limit-cycled (README,
Robustness). So the K_ζ terms of eq. 21 act on s2 predicted at t + D + T_m (Smith 1957; the
actuator-model feed-forward of INDI, Smeur et al. 2016, does the same for the rate):

    τ_m         the modelled produced torque: the torques the mixer applied, D later, through T_m
    δω          = Ĵ⁻¹ [∫_{t−D}^t (τ_c − τ_m) dr + (D + T_m) Ĵ ω̇]     the body rate the commands
                  already given will have added (the torque in the pipeline not yet produced, and
                  the current acceleration over the horizon; exact for a lag and a delay)
    Ĵ ω̇         = τ_m + ξ − ω × Ĵω, ξ the torque besides τ_m, from the angular momentum through a
                  first-order filter of `prediction_observer_per_s` (eq. 10's form, but fast: the
                  law's observer at K_t = 0.5 /s left the feedback's own torque as a bias in δω)
    s2,pred     = s2 + W⁻¹δω + Λ2 h ė2,   h = D + T_m   (rate and angle at t + h; the angle
                  against the reference extrapolated to t + h along ζ̇_d; the rate against ζ̇_d
                  itself: with ζ̇_d + h ζ̈_d, the filtered difference ζ̈_d, the circle ran 9.9 / 6.4 mm
                  max / rms, without 8.5 / 5.9)

and Δ2, sat(s2/σ2) of the K_ζ terms are taken of s2,pred; Y b̂ (the feed-forward and its Λ2 ė2)
and the adaptation keep the measured s2, so inside the layer (where K_ζ1 does not act and the
stiffness K_ζ2/σ2 is a tenth of Ĵ Λ2) the loop and the margins table barely move. The observer
(eq. 10) is told τ_m, the torque the rotors produce, rather than the command: told the command, it
would learn the lag as a disturbance and feed it back.

Wind moment (not in the paper; `wind_moment_feedforward`). In wind the rotors' drag acts on the
air-relative velocity, −D (v − w), in the rotor plane, h(α) above the CoG; the drag model above
knows only the ground velocity, and the observer's f̂_d takes the wind's part D w (and gusts) as a
force. Its moment h ẑ_b × D w was left to τ̂_d, which follows at K_t = 0.5 /s. A fold turns that
moment over (h: +2.8 cm stretched, −2.8 cm at 70°): in the campaign's traverse-gap:0 (2.65 m/s,
rotor drag ×2.24, f̂_d ≈ 1.75 N) the pitch moment changed by about 0.09 N m and roll by 0.04 as the
arms folded at the gap, τ̂_d took 2–4 s to follow (τ̂_d,y 62 → 145 mN m), roll flew 1–2° off, and
the vehicle drifted 45 mm sideways through the gap (steady wind alone; 63 mm with the gusts, against
52 mm of clearance on each side). So f̂_d,h, through a low-pass of `wind_moment_filter_per_s`
(at 4 /s and unfiltered the x loop lost 1–5° of phase margin at one end of the fold range, at 1 /s
neither), is taken to act in the rotor plane, as the rotor drag (about 98 % of the wind's force on
this airframe; the body's drag is the rest) does: its moment h ẑ_b × f̂_d,b = h (−f̂_b,y, f̂_b,x, 0)
is fed forward in eq. 21 and told to the observer, and follows h(α) through a fold at once.

Thrust: T = f · z_b of the current attitude (see `attitude.attitude_from_force`).
Hot path: plain floats and tuples, no numpy.
"""

from __future__ import annotations

import math
from collections import deque

from mypy_extensions import mypyc_attr

from companion.control.attitude import COS_THETA_MIN, attitude_from_force
from companion.control.gains import AsmcGains, ObserverGains
from companion.control.observer import DisturbanceObserver
from companion.control.types import Setpoint, VehicleState
from companion.messages import Vec3
from companion.vehicle import GRAVITY_M_S2

_TWO_PI = 2.0 * math.pi
_PI = math.pi
_DRAG_V0_2 = 0.3 ** 2  # (m/s)²: below about 0.3 m/s the drag law slows down (there is little drag to see)


@mypyc_attr(serializable=True)
class AdaptiveSlidingModeController:
    """The law of eqs. 13–24; `use_observer=False` is the paper's "observer off" (asmc-nodob)."""

    __slots__ = ("gains", "_mass_nominal", "_observer", "_lambda1", "_lambda2", "_kp1", "_kp2", "_kz1", "_kz2",
                 "_gamma2_on", "_mass", "_rho", "_b", "_prev_saturated", "_w_rate", "_w_accel",
                 "_ref_prev", "_ref_rate", "_ref_accel", "_primed", "_zb", "_zero", "_thrust_full", "_tan_tilt",
                 "force_limited", "adapting", "_drag", "_v_h", "_drag_moment",
                 "_delay", "_lag", "_horizon", "_predict", "_k_xi", "_now", "_pipe", "_tm", "_xi", "_h_prev",
                 "_g_prev", "rate_correction", "_wind_moment", "_k_wind", "_wind_force", "_drag_means",
                 "_inv_sigma1", "_inv_sigma2", "_mass_lo", "_mass_hi")

    def __init__(self, gains: AsmcGains, observer_gains: ObserverGains, mass_nominal_kg: float,
                 use_observer: bool = True, thrust_full_n: float = math.inf,
                 actuation_delay_s: float = 0.0, motor_lag_s: float = 0.0) -> None:
        self.gains = gains
        self._thrust_full = thrust_full_n  # the rotors' collective at full speed (the mixer's 4 × T_max)
        self._tan_tilt = math.tan(gains.tilt_max_rad)
        self._mass_nominal = mass_nominal_kg
        self._observer = DisturbanceObserver(observer_gains) if use_observer else None
        self._lambda1, self._lambda2 = gains.lambda1, gains.lambda2
        self._kp1, self._kp2, self._kz1, self._kz2 = gains.k_p1, gains.k_p2, gains.k_zeta1, gains.k_zeta2
        self._gamma2_on = any(g > 0.0 for g in gains.gamma2_inv)
        # per tick constants of the gains (a gain change builds a new controller)
        self._inv_sigma1, self._inv_sigma2 = 1.0 / gains.sigma1, 1.0 / gains.sigma2
        self._mass_lo, self._mass_hi = gains.mass_min_ratio * mass_nominal_kg, gains.mass_max_ratio * mass_nominal_kg
        self._w_rate = _TWO_PI * gains.ref_rate_cutoff_hz
        self._w_accel = _TWO_PI * gains.ref_accel_cutoff_hz
        self._zero = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        # the actuator model of the prediction (module docstring): D of pure delay, then the lag T_m
        self._predict = gains.actuation_prediction and actuation_delay_s + motor_lag_s > 0.0
        self._delay, self._lag = max(0.0, actuation_delay_s), max(0.0, motor_lag_s)
        self._horizon = self._delay + self._lag
        self._k_xi = gains.prediction_observer_per_s
        self._wind_moment = gains.wind_moment_feedforward and use_observer
        self._k_wind = gains.wind_moment_filter_per_s
        self.reset()

    # --- state and diagnostics -------------------------------------------------------

    def reset(self) -> None:
        """m̂ back to nominal, b̂ back to J(α), observer and reference differences cleared."""
        self._mass = self._mass_nominal
        self._rho = (0.0, 0.0, 0.0)
        self._b = (0.0, 0.0, 0.0)
        self._prev_saturated = False
        self._ref_prev = (0.0, 0.0, 0.0)  # φ_d, θ_d, ψ̇_d of the last tick
        self._ref_rate = (0.0, 0.0, 0.0)  # ζ̇_d
        self._ref_accel = (0.0, 0.0, 0.0)  # ζ̈_d
        self._primed = False
        self._zb = (0.0, 0.0, 1.0)
        self._drag = self.gains.drag_initial_kg_s  # d̂: the rotor-drag coefficient the feed-forward uses
        self._v_h = (0.0, 0.0)  # the measured horizontal velocity of the last tick (the drag model's input)
        self._drag_moment = (0.0, 0.0)  # the modelled rotor-drag moment (body x, y) at the measured velocity, N m
        self.force_limited = False  # the last tick's force (eq. 20) had to be limited (`_limit_force`)
        self.adapting = False  # eqs. 23–24 ran on the last tick
        self._now = 0.0  # the law's own clock: the sum of its ticks' Δt (the actuator model's time)
        self._pipe: deque[tuple[float, float, float, float]] = deque()  # (applied at, τ_c): the last D's commands
        self._tm = (0.0, 0.0, 0.0)  # τ_m: the modelled produced torque, body N m
        self._xi = (0.0, 0.0, 0.0)  # ξ: the torque besides τ_m (the prediction's fast estimate), body N m
        self._h_prev: Vec3 | None = None  # Ĵω of the last tick (None: none to difference)
        self._g_prev = (0.0, 0.0, 0.0)  # ω × Ĵω of the last tick
        self.rate_correction = (0.0, 0.0, 0.0)  # δω of the last tick: predicted minus measured body rate, rad/s
        self._wind_force = (0.0, 0.0)  # f̂_d (world x, y) through the wind moment's low-pass, N
        self._drag_means = (0.0, 0.0, 0.0, 0.0)  # the means of f̂_d,h (N) and of the drag law's regressor (m/s)
        if self._observer is not None:
            self._observer.reset()

    @property
    def mass_estimate_kg(self) -> float:
        """m̂ (eq. 23)."""
        return self._mass

    @property
    def mass_resolution_kg(self) -> float:
        """K_p2,z / g: inside the boundary layer eq. 23 adapts on Δ1 = 0 and stops, and the switching
        term carries up to K_p2,z of force error, so m̂ may rest anywhere within this of the mass it sees."""
        return self._kp2[2] / GRAVITY_M_S2

    @property
    def drag_estimate_kg_s(self) -> float:
        """d̂: the horizontal rotor-drag coefficient (N per m/s) the feed-forward uses."""
        return self._drag

    @property
    def inertia_estimate_kgm2(self) -> Vec3:
        """b̂ = diag(Ĵ) used on the last tick (eq. 24)."""
        return self._b

    @property
    def inertia_correction(self) -> Vec3:
        """ρ: the learned relative correction, b̂ = J(α) ∘ (1 + ρ)."""
        return self._rho

    @property
    def disturbance_estimate(self) -> tuple[Vec3, Vec3]:
        """(f̂_d world N, τ̂_d^b body N m); zeros with the observer off."""
        obs = self._observer
        return (obs.force_w_n, obs.torque_b_nm) if obs is not None else self._zero

    # --- one tick ----------------------------------------------------------------------

    def _limit_force(self, fx: float, fy: float, fz: float, mass_kg: float) -> tuple[float, float, float, bool]:
        """The force of eq. 20 brought inside what the vehicle can do, vertical first.

        f_z ∈ [thrust_min_ratio · m̂ g, thrust_max_ratio · T_full]: never a force that points down
        (its desired attitude would be upside down: an offboard step of −0.5 m flipped the
        reference between ±35° every tick and the mixer's roll/pitch priority raised the
        collective into a climb). The horizontal part then gets what is left, within the tilt
        limit and the total: |f_h| ≤ min(f_z tan θ_max, √(f_max² − f_z²)) (PX4 gives vertical
        thrust priority the same way). Returns (f, limited).
        """
        g = self.gains
        f_max = g.thrust_max_ratio * self._thrust_full
        fz_min = g.thrust_min_ratio * mass_kg * GRAVITY_M_S2
        limited = False
        if fz < fz_min:
            fz, limited = fz_min, True
        if fz > f_max:
            fz, limited = f_max, True
        h_max = fz * self._tan_tilt
        if f_max < math.inf:
            room = f_max * f_max - fz * fz
            room = math.sqrt(room if room > 0.0 else 0.0)  # max(0.0, room): a builtin max costs ~1 300 instructions
            h_max = room if room < h_max else h_max
        h2 = fx * fx + fy * fy
        if h2 > h_max * h_max:
            scale = h_max / math.sqrt(h2)
            fx, fy, limited = fx * scale, fy * scale, True
        return fx, fy, fz, limited

    def applied(self, thrust_n: float, torque_b_nm: Vec3, saturated: bool) -> None:
        """What the mixer realised this tick: f_c = T z_b and τ_c for the observer (eqs. 9–10).

        The observer is also told the modelled rotor drag −d̂ v_h as a known force, so that f̂_d
        is what the model leaves out (wind, CoG, lag) and d̂ learns from f̂_d (`update`)."""
        self._prev_saturated = saturated
        obs = self._observer
        if obs is not None:
            zx, zy, zz = self._zb
            d = self._drag
            vx, vy = self._v_h
            mx, my = self._drag_moment
            obs.set_applied((thrust_n * zx - d * vx, thrust_n * zy - d * vy, thrust_n * zz),
                            (torque_b_nm[0] + mx, torque_b_nm[1] + my, torque_b_nm[2]))
        if self._predict:  # the torque acts from now on: it enters the actuator model's pipeline
            self._pipe.append((self._now, torque_b_nm[0], torque_b_nm[1], torque_b_nm[2]))

    # --- the actuation prediction (module docstring) ---------------------------------------

    def _advance_actuators(self, dt: float) -> Vec3:
        """Move the actuator model on by `dt`: the pipeline's torques, D later, through the lag T_m,
        give τ_m at the new time. Returns the mean of τ_m over the tick (what the rotors produced)."""
        tmx, tmy, tmz = self._tm
        t0 = self._now
        t1 = t0 + dt
        self._now = t1
        delay, lag = self._delay, self._lag
        pipe = self._pipe
        n = len(pipe)
        sx = sy = sz = 0.0
        i = -1  # the entry in force at a − D: the last applied at or before it (−1: none yet)
        a = t0
        while a < t1 - 1e-12:
            while i + 1 < n and pipe[i + 1][0] <= a - delay + 1e-12:
                i += 1
            if i >= 0:
                _, vx, vy, vz = pipe[i]
            else:
                vx, vy, vz = tmx, tmy, tmz  # nothing commanded yet: the model holds
            b = pipe[i + 1][0] + delay if i + 1 < n else t1
            b = t1 if b > t1 else b
            h = b - a
            if h > 1e-12:
                if lag > 0.0:
                    e = math.exp(-h / lag)
                    f = lag * (1.0 - e) / h  # the mean of e^{−s/T_m} over the segment
                    sx += h * (vx + (tmx - vx) * f)
                    sy += h * (vy + (tmy - vy) * f)
                    sz += h * (vz + (tmz - vz) * f)
                    tmx, tmy, tmz = vx + (tmx - vx) * e, vy + (tmy - vy) * e, vz + (tmz - vz) * e
                else:
                    sx, sy, sz = sx + h * vx, sy + h * vy, sz + h * vz
                    tmx, tmy, tmz = vx, vy, vz
            a = b
        self._tm = (tmx, tmy, tmz)
        while len(pipe) > 1 and pipe[1][0] <= t1 - delay + 1e-12:  # keep the entry in force at t1 − D
            pipe.popleft()
        return (sx / dt, sy / dt, sz / dt)

    def _rate_correction(self, dt: float, wx: float, wy: float, wz: float, tm_mean: Vec3) -> Vec3:
        """δω = Ĵ⁻¹ [∫_{t−D}^t (τ_c − τ_m) dr + (D + T_m)(τ_m + ξ − ω × Ĵω)], with ξ moved on by `dt`."""
        bx, by, bz = self._b
        hx, hy, hz = bx * wx, by * wy, bz * wz
        gx, gy, gz = wy * hz - wz * hy, wz * hx - wx * hz, wx * hy - wy * hx  # ω × Ĵω
        xx, xy, xz = self._xi
        hp = self._h_prev
        if hp is not None:  # ξ: Δ(Ĵω)/Δt − τ_m + ω × Ĵω (trapezoid) through 1 − e^{−k Δt}, as eq. 10
            k = -math.expm1(-self._k_xi * dt)
            px, py, pz = self._g_prev
            xx += k * ((hx - hp[0]) / dt - tm_mean[0] + 0.5 * (gx + px) - xx)
            xy += k * ((hy - hp[1]) / dt - tm_mean[1] + 0.5 * (gy + py) - xy)
            xz += k * ((hz - hp[2]) / dt - tm_mean[2] + 0.5 * (gz + pz) - xz)
            self._xi = (xx, xy, xz)
        self._h_prev = (hx, hy, hz)
        self._g_prev = (gx, gy, gz)
        tmx, tmy, tmz = self._tm
        now = self._now
        start = now - self._delay
        ix = iy = iz = 0.0  # ∫_{t−D}^t (τ_c − τ_m) dr: applied, not yet produced
        pipe = self._pipe
        n = len(pipe)
        for j in range(n):
            t_j, ux, uy, uz = pipe[j]
            a = t_j if t_j > start else start
            b = pipe[j + 1][0] if j + 1 < n else now
            h = (now if b > now else b) - a
            if h > 0.0:
                ix, iy, iz = ix + h * (ux - tmx), iy + h * (uy - tmy), iz + h * (uz - tmz)
        hor = self._horizon
        return ((ix + hor * (tmx + xx - gx)) / bx, (iy + hor * (tmy + xy - gy)) / by, (iz + hor * (tmz + xz - gz)) / bz)

    def update(self, dt: float, state: VehicleState, setpoint: Setpoint,
               inertia_model_kgm2: Vec3, rotor_height_m: float = 0.0) -> tuple[Vec3, Vec3, Vec3, float]:
        """One tick: returns (f world N (eq. 20), τ^b body N m (eq. 21), ζ_d rad, thrust T N).

        `inertia_model_kgm2` is diag J(α) at the current fold, `rotor_height_m` h(α) the height of the
        rotor plane above the CoG (the rotor drag's lever); dt ≤ 0 means no integration.
        """
        g = self.gains
        integrate = dt > 0.0 and self._primed
        px, py, pz = state.position_w_m
        vx, vy, vz = state.velocity_w_m_s
        qw, qx, qy, qz = state.attitude_wxyz
        wx, wy, wz = state.rate_b_rad_s
        pdx, pdy, pdz = setpoint.position_w_m
        vdx, vdy, vdz = setpoint.velocity_w_m_s
        adx, ady, adz = setpoint.accel_w_m_s2

        # b̂ = J(α) ∘ (1 + ρ)
        jx, jy, jz = inertia_model_kgm2
        rho_x, rho_y, rho_z = self._rho
        bx, by, bz = jx * (1.0 + rho_x), jy * (1.0 + rho_y), jz * (1.0 + rho_z)
        self._b = (bx, by, bz)
        m = self._mass

        # the actuator model over the last tick; the observer is told the torque it produced
        predict = self._predict
        tm_mean = self._tm
        if predict and integrate:
            tm_mean = self._advance_actuators(dt)
            if self._observer is not None:
                mx, my = self._drag_moment
                self._observer.set_applied_torque((tm_mean[0] + mx, tm_mean[1] + my, tm_mean[2]))

        # f̂_d, τ̂_d^b (eqs. 9–12), with the command applied since the last tick
        if self._observer is not None:
            (fdx, fdy, fdz), (tdx, tdy, tdz) = self._observer.update(
                dt if integrate else 0.0, m, state.velocity_w_m_s, self._b, state.rate_b_rad_s)
        else:
            fdx = fdy = fdz = tdx = tdy = tdz = 0.0

        # attitude: body z axis in the world and ZYX Euler angles
        # entries of R(q), used here and by the rotor-drag moment below (r00 … r21 name R[i][j] 0-based,
        # r13 … r33 1-based)
        r00, r10 = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qw * qz)
        r01, r11, r21 = 2.0 * (qx * qy - qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz + qw * qx)
        r13 = 2.0 * (qx * qz + qw * qy)
        r23 = 2.0 * (qy * qz - qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        r31 = 2.0 * (qx * qz - qw * qy)
        phi = math.atan2(r21, r33)
        theta = math.asin(1.0 if r31 < -1.0 else (-1.0 if r31 > 1.0 else -r31))
        psi = math.atan2(r10, r00)
        self._zb = (r13, r23, r33)

        # --- position loop: eqs. 13, 14, 16, 18, 20 ----------------------------------------
        l1x, l1y, l1z = self._lambda1
        sigma1 = g.sigma1
        inv_s1 = self._inv_sigma1
        # e1 and ė1 enter bounded (`error_limit_m`, `velocity_error_limit_m_s`): far from the
        # reference the surface asks for a bounded velocity correction, as PX4 saturates its
        # position error into a velocity command, instead of a force that grows with the error.
        ex, ey, ez = g.error_limit_m
        vex, vey, vez = g.velocity_error_limit_m_s
        e1x, e1y, e1z = px - pdx, py - pdy, pz - pdz  # eq. 13
        de1x, de1y, de1z = vx - vdx, vy - vdy, vz - vdz  # ė1
        clipped = (e1x > ex or e1x < -ex or e1y > ey or e1y < -ey or e1z > ez or e1z < -ez
                   or de1x > vex or de1x < -vex or de1y > vey or de1y < -vey or de1z > vez or de1z < -vez)
        if clipped:
            e1x = ex if e1x > ex else (-ex if e1x < -ex else e1x)
            e1y = ey if e1y > ey else (-ey if e1y < -ey else e1y)
            e1z = ez if e1z > ez else (-ez if e1z < -ez else e1z)
            de1x = vex if de1x > vex else (-vex if de1x < -vex else de1x)
            de1y = vey if de1y > vey else (-vey if de1y < -vey else de1y)
            de1z = vez if de1z > vez else (-vez if de1z < -vez else de1z)
        s1x = de1x + l1x * e1x  # eq. 14
        s1y = de1y + l1y * e1y
        s1z = de1z + l1z * e1z
        grx = adx - l1x * de1x  # g + p̈_r, p̈_r = p̈_d − Λ1 ė1 (eq. 16)
        gry = ady - l1y * de1y
        grz = GRAVITY_M_S2 + adz - l1z * de1z
        sat1x = s1x * inv_s1
        sat1x = 1.0 if sat1x > 1.0 else (-1.0 if sat1x < -1.0 else sat1x)
        sat1y = s1y * inv_s1
        sat1y = 1.0 if sat1y > 1.0 else (-1.0 if sat1y < -1.0 else sat1y)
        sat1z = s1z * inv_s1
        sat1z = 1.0 if sat1z > 1.0 else (-1.0 if sat1z < -1.0 else sat1z)
        d1x, d1y, d1z = s1x - sigma1 * sat1x, s1y - sigma1 * sat1y, s1z - sigma1 * sat1z  # eq. 18
        kp1, kp2 = self._kp1, self._kp2
        fx = m * grx - kp1[0] * d1x - kp2[0] * sat1x - fdx  # eq. 20
        fy = m * gry - kp1[1] * d1y - kp2[1] * sat1y - fdy
        fz = m * grz - kp1[2] * d1z - kp2[2] * sat1z - fdz
        # Rotor drag (Faessler, Franchi & Scaramuzza 2018: −D v in the rotor plane, which a level
        # vehicle has horizontal) is fed forward from the reference velocity with a learned d̂: on
        # the 0.75 m/s circle it was a steady along-track lag of 15–17 mm, 48 mm at three times
        # the drag. The law for d̂ has the form of eq. 23 with the regressor v_d, on s1 rather than Δ1 so
        # that it also learns inside the boundary layer (below: at zero drag the circle ran 4 mm rms, not 8).
        drag = self._drag
        fx += drag * vdx
        fy += drag * vdy
        fx, fy, fz, limited = self._limit_force(fx, fy, fz, m)
        self.force_limited = limited

        # The adaptation (eqs. 23–24) learns only where its model holds: not on a tick after the
        # mixer gave something up, nor while the force is limited or an error is clipped (the law
        # was not applied), nor on a late tick (Δt > `adaptation_max_dt_s`: a loop overrun made the
        # demo's m̂ swing 0.40–1.28 kg with no payload), nor with a sliding variable outside `adaptation_band_m_s` (a transient
        # the model does not describe: an offboard step drove m̂ from 0.805 to 1.61 kg that way).
        band = g.adaptation_band_m_s
        adapt = (integrate and dt <= g.adaptation_max_dt_s
                 and not (self._prev_saturated and g.freeze_adaptation_when_saturated)
                 and not limited and not clipped and -band <= s1x <= band and -band <= s1y <= band
                 and -band <= s1z <= band)
        self.adapting = adapt
        self._v_h = (vx, vy)
        if g.drag_adaptation_rate > 0.0 and self._observer is not None:
            # d̂̇ = −γ_d f̃ᵀ ṽ / (v0² + |ṽ|²) (horizontal, normalised), projected on [0, drag_max]:
            # what the observer still sees along the velocity is drag the model has not got. f̃, ṽ
            # are f̂_d,h and v less their means (`drag_excitation_filter_per_s`): a steady wind
            # puts a constant D w into f̂_d, and f̂_dᵀ v on a circle in 2–3 m/s of wind swung d̂
            # over its whole range every lap (module docstring, "Rotor drag").
            ffx, ffy, rx, ry = fdx, fdy, vx, vy
            if g.drag_excitation_filter_per_s > 0.0:
                mfx, mfy, mvx, mvy = self._drag_means
                if integrate:
                    a_m = -math.expm1(-g.drag_excitation_filter_per_s * dt)
                    mfx, mfy = mfx + a_m * (fdx - mfx), mfy + a_m * (fdy - mfy)
                    mvx, mvy = mvx + a_m * (vx - mvx), mvy + a_m * (vy - mvy)
                    self._drag_means = (mfx, mfy, mvx, mvy)
                ffx, ffy, rx, ry = fdx - mfx, fdy - mfy, vx - mvx, vy - mvy
            if adapt:
                drag -= g.drag_adaptation_rate * (ffx * rx + ffy * ry) / (_DRAG_V0_2 + rx * rx + ry * ry) * dt
                self._drag = 0.0 if drag < 0.0 else (g.drag_max_kg_s if drag > g.drag_max_kg_s else drag)
        if adapt and g.gamma1_inv > 0.0:  # eq. 23, projected
            m -= g.gamma1_inv * (grx * d1x + gry * d1y + grz * d1z) * dt
            lo, hi = self._mass_lo, self._mass_hi
            self._mass = lo if m < lo else (hi if m > hi else m)

        # --- desired attitude (Lee 2010) and thrust --------------------------------------
        (phd, thd, psd), _ = attitude_from_force((fx, fy, fz), setpoint.yaw_rad, g.tilt_max_rad)
        thrust = fx * r13 + fy * r23 + fz * r33
        if thrust < 0.0:
            thrust = 0.0

        # ζ̇_d, ζ̈_d: filtered finite differences of ζ_d (module docstring)
        yaw_rate_d = setpoint.yaw_rate_rad_s
        if integrate:
            a_r, a_a = -math.expm1(-self._w_rate * dt), -math.expm1(-self._w_accel * dt)
            rlim, alim = g.ref_rate_limit_rad_s, g.ref_accel_limit_rad_s2
            pphd, pthd, pyaw_rate = self._ref_prev
            ophd, othd, _ = self._ref_rate
            aphd, athd, apsd = self._ref_accel
            dphd = ophd + a_r * ((phd - pphd) / dt - ophd)
            dphd = rlim if dphd > rlim else (-rlim if dphd < -rlim else dphd)
            dthd = othd + a_r * ((thd - pthd) / dt - othd)
            dthd = rlim if dthd > rlim else (-rlim if dthd < -rlim else dthd)
            aphd += a_a * ((dphd - ophd) / dt - aphd)
            aphd = alim if aphd > alim else (-alim if aphd < -alim else aphd)
            athd += a_a * ((dthd - othd) / dt - athd)
            athd = alim if athd > alim else (-alim if athd < -alim else athd)
            apsd += a_a * ((yaw_rate_d - pyaw_rate) / dt - apsd)
            apsd = alim if apsd > alim else (-alim if apsd < -alim else apsd)
            self._ref_rate = (dphd, dthd, yaw_rate_d)
            self._ref_accel = (aphd, athd, apsd)
        else:
            dphd = dthd = aphd = athd = apsd = 0.0
            self._ref_rate = (0.0, 0.0, yaw_rate_d)
            self._ref_accel = (0.0, 0.0, 0.0)
        self._ref_prev = (phd, thd, yaw_rate_d)
        dpsd = yaw_rate_d

        # --- attitude loop: eqs. 13, 15, 16, 17, 19, 21 -----------------------------------
        sf, cf = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        if ct < COS_THETA_MIN:
            ct = COS_THETA_MIN
        tt = st / ct
        # ζ̇ = W⁻¹ ω
        dphi = wx + (sf * wy + cf * wz) * tt
        dth = cf * wy - sf * wz
        dpsi = (sf * wy + cf * wz) / ct
        l2x, l2y, l2z = self._lambda2
        sigma2 = g.sigma2
        inv_s2 = self._inv_sigma2
        e2x, e2y = phi - phd, theta - thd  # eq. 13
        e2z = (psi - psd + _PI) % _TWO_PI - _PI
        de2x, de2y, de2z = dphi - dphd, dth - dthd, dpsi - dpsd
        zrx, zry, zrz = dphd - l2x * e2x, dthd - l2y * e2y, dpsd - l2z * e2z  # ζ̇_r (eq. 16)
        s2x, s2y, s2z = dphi - zrx, dth - zry, dpsi - zrz  # eq. 15
        arx, ary, arz = aphd - l2x * de2x, athd - l2y * de2y, apsd - l2z * de2z  # ζ̈_r
        sat2x = s2x * inv_s2
        sat2x = 1.0 if sat2x > 1.0 else (-1.0 if sat2x < -1.0 else sat2x)
        sat2y = s2y * inv_s2
        sat2y = 1.0 if sat2y > 1.0 else (-1.0 if sat2y < -1.0 else sat2y)
        sat2z = s2z * inv_s2
        sat2z = 1.0 if sat2z > 1.0 else (-1.0 if sat2z < -1.0 else sat2z)
        d2x, d2y, d2z = s2x - sigma2 * sat2x, s2y - sigma2 * sat2y, s2z - sigma2 * sat2z  # eq. 19
        # The K_ζ terms act on s2 predicted at t + h (module docstring, "Actuation prediction")
        if predict and integrate:
            dwx, dwy, dwz = self._rate_correction(dt, wx, wy, wz, tm_mean)
            self.rate_correction = (dwx, dwy, dwz)
            hor = self._horizon
            dz = sf * dwy + cf * dwz
            k2x = s2x + dwx + dz * tt + l2x * hor * de2x  # W⁻¹δω + Λ2 h ė2
            k2y = s2y + cf * dwy - sf * dwz + l2y * hor * de2y
            k2z = s2z + dz / ct + l2z * hor * de2z
            q2x = k2x * inv_s2
            q2x = 1.0 if q2x > 1.0 else (-1.0 if q2x < -1.0 else q2x)
            q2y = k2y * inv_s2
            q2y = 1.0 if q2y > 1.0 else (-1.0 if q2y < -1.0 else q2y)
            q2z = k2z * inv_s2
            q2z = 1.0 if q2z > 1.0 else (-1.0 if q2z < -1.0 else q2z)
            k2x, k2y, k2z = k2x - sigma2 * q2x, k2y - sigma2 * q2y, k2z - sigma2 * q2z
        else:
            if predict:  # a first tick or a gap: the rotors have settled on the last command
                self._h_prev = None  # no difference of the momentum across it
                self.rate_correction = (0.0, 0.0, 0.0)
                pipe = self._pipe
                if pipe:
                    _, ux, uy, uz = pipe[-1]
                    self._tm = (ux, uy, uz)
                    pipe.clear()
            k2x, k2y, k2z, q2x, q2y, q2z = d2x, d2y, d2z, sat2x, sat2y, sat2z

        sfct, cfct = sf * ct, cf * ct
        # Ẇ v = (−cθ θ̇ v3, −sφ φ̇ v2 + (cφ cθ φ̇ − sφ sθ θ̇) v3, −cφ φ̇ v2 − (sφ cθ φ̇ + cφ sθ θ̇) v3)
        wd13 = -ct * dth
        wd22, wd23 = -sf * dphi, cfct * dphi - sf * st * dth
        wd32, wd33 = -cf * dphi, -sfct * dphi - cf * st * dth
        # a + u = W ζ̈_r + Ẇ ζ̇_r, c = W ζ̇_r
        aux = arx - st * arz + wd13 * zrz
        auy = cf * ary + sfct * arz + wd22 * zry + wd23 * zrz
        auz = -sf * ary + cfct * arz + wd32 * zry + wd33 * zrz
        cx, cy, cz = zrx - st * zrz, cf * zry + sfct * zrz, -sf * zry + cfct * zrz
        hx, hy, hz = bx * wx, by * wy, bz * wz  # Ĵω
        # W⁻ᵀ Y b̂ = (a + u) ∘ b̂ + c × Ĵω  (eq. 17)
        yx = aux * bx + cy * hz - cz * hy
        yy = auy * by + cz * hx - cx * hz
        yz = auz * bz + cx * hy - cy * hx
        # W⁻ᵀ σ2 C sat = σ2 [Ĵ Ẇ sat − Ĵω × (W sat)]
        wsx, wsy, wsz = sat2x - st * sat2z, cf * sat2y + sfct * sat2z, -sf * sat2y + cfct * sat2z
        csx = bx * (wd13 * sat2z) - (hy * wsz - hz * wsy)
        csy = by * (wd22 * sat2y + wd23 * sat2z) - (hz * wsx - hx * wsz)
        csz = bz * (wd32 * sat2y + wd33 * sat2z) - (hx * wsy - hy * wsx)
        # W⁻ᵀ (K_ζ1 Δ2 + K_ζ2 sat), of the predicted s2
        kz1, kz2 = self._kz1, self._kz2
        kx = kz1[0] * k2x + kz2[0] * q2x
        ky = kz1[1] * k2y + kz2[1] * q2y
        kz = kz1[2] * k2z + kz2[2] * q2z
        # Rotor-drag moment. The drag −d̂ v_⊥ of the rotors acts in the rotor plane, h(α) above the
        # CoG (+2.8 cm stretched, −2.8 cm folded to 70°), so it pitches the vehicle by
        # h ẑ_b × (−d̂ v_b) = d̂ h (v_b,y, −v_b,x, 0). On the circle that moment turns with the velocity
        # (0.006 N m at 0.75 m/s, three times that at three times the drag), faster than the
        # torque observer follows, and the attitude loop had to hold it with K_ζ1: 0.2–0.6° of
        # tilt error, the circle's along-track error. It is fed forward from the reference
        # velocity, and told to the observer at the measured velocity (`applied`), as the drag
        # force is (Faessler, Franchi & Scaramuzza 2018 model the force; the moment is its lever).
        dh = self._drag * rotor_height_m
        mx, my = dh * (r01 * vx + r11 * vy + r21 * vz), -dh * (r00 * vx + r10 * vy + r31 * vz)
        mdx, mdy = dh * (r01 * vdx + r11 * vdy + r21 * vdz), -dh * (r00 * vdx + r10 * vdy + r31 * vdz)
        if self._wind_moment:
            # The wind's moment ("Wind moment" in the module docstring): the observer's horizontal
            # f̂_d, taken to act in the rotor plane, h ẑ_b × f̂_d,b = h (−f̂_b,y, f̂_b,x, 0).
            wfx, wfy = self._wind_force
            if integrate:
                a_w = -math.expm1(-self._k_wind * dt)
                wfx, wfy = wfx + a_w * (fdx - wfx), wfy + a_w * (fdy - wfy)
                self._wind_force = (wfx, wfy)
            fbx, fby = r00 * wfx + r10 * wfy, r01 * wfx + r11 * wfy
            wmx, wmy = -rotor_height_m * fby, rotor_height_m * fbx
            mx, my, mdx, mdy = mx + wmx, my + wmy, mdx + wmx, mdy + wmy
        self._drag_moment = (mx, my)
        tx = yx + sigma2 * csx - kx - tdx - mdx  # eq. 21, τ^b = W⁻ᵀ τ
        ty = yy + sigma2 * csy - (sf * tt * kx + cf * ky + sf / ct * kz) - tdy - mdy
        tz = yz + sigma2 * csz - (cf * tt * kx - sf * ky + cf / ct * kz) - tdz

        if adapt and self._gamma2_on:  # eq. 24 on ρ = b̂/J(α) − 1, projected
            ddx, ddy, ddz = d2x - st * d2z, cf * d2y + sfct * d2z, -sf * d2y + cfct * d2z  # d = WΔ2
            ytx = aux * ddx + wx * (ddy * cz - ddz * cy)  # Yᵀ Δ2 = (a + u) ∘ d + ω ∘ (d × c)
            yty = auy * ddy + wy * (ddz * cx - ddx * cz)
            ytz = auz * ddz + wz * (ddx * cy - ddy * cx)
            g2x, g2y, g2z = g.gamma2_inv
            lo, hi = g.inertia_min_ratio - 1.0, g.inertia_max_ratio - 1.0
            rho_x -= g2x * ytx * dt / jx
            rho_y -= g2y * yty * dt / jy
            rho_z -= g2z * ytz * dt / jz
            self._rho = (lo if rho_x < lo else (hi if rho_x > hi else rho_x),
                         lo if rho_y < lo else (hi if rho_y > hi else rho_y),
                         lo if rho_z < lo else (hi if rho_z > hi else rho_z))

        self._primed = True
        return (fx, fy, fz), (tx, ty, tz), (phd, thd, psd), thrust
