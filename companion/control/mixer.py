"""Mixer: wrench (T, τx, τy, τz) → four rotor thrusts and speeds, at the current fold angle.

The allocation is the inverse of `companion.vehicle.allocation_matrix(params, α)`: as the arms
fold the roll/pitch lever shrinks (≈30 % at 70°), so the same torque needs larger thrust
differences. Inverting A(α) (eqs. 1–5 give the rotor positions about the moving CoG) costs
~0.2 ms, too much for a tick while folding, so A and A⁻¹ are tabulated at construction on a
1° grid over the fold range and interpolated linearly (`companion/fold_table.py`); the result is
cached for the last fold angle (hovering at a fixed fold costs one float comparison). At the grid angles the mixer is
A(α)⁻¹ exactly; between them the interpolation error is below 1e-5 of the largest entry.

Each rotor can give T ∈ [k_f ω_idle², k_f ω_max²]. When the wrench does not fit, it is
desaturated in priority order, like PX4's sequential allocator (airmode for roll/pitch):

0. the collective itself into the rotors' range (a collective below idle rises to it, one
   above full thrust comes down);
1. roll/pitch with the collective: the collective shifts down as far as needed, but *up* by
   at most `rp_collective_margin` of a rotor's range on any rotor, to fit the roll/pitch
   torque; what still does not fit scales roll and pitch down together (keeping the torque
   direction). Thrust priority: an attitude loop that asks for more torque than the rotors
   have cannot turn into a climb (with the collective free to rise, a light airframe on the
   old 50 Hz ESC refresh oscillated in roll and climbed at full thrust to 4.5 m);
2. yaw: added on top of 1 and reduced until it fits; it may only *lower* the collective, by at
   most `yaw_collective_margin` of the rotor range on any rotor (PX4's yaw margin at full
   thrust); yaw never raises the collective;
3. the collective takes what is left: it is the quantity given up by the shifts above.

So yaw authority is the first thing reduced, then the collective, and roll/pitch are given up
only beyond what the collective (lowered, or raised within its margin) can carry. Rotor speed
ω = √(T/k_f).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from mypy_extensions import mypyc_attr

from companion.control.types import Vec4
from companion.messages import Vec3
from companion.fold_table import FoldTable, grid_nodes
from companion.vehicle import VehicleParams, allocation_matrix

_INF = float("inf")
_TOL = 1e-9  # N: shifts and violations below this are numerical noise, not saturation


def _pair_root(f: float, low_i: float, high_i: float, slope_i: float,
               low_j: float, high_j: float, slope_j: float) -> float:
    """Tighten f by the two pair constraints L_i ≤ U_j and L_j ≤ U_i (see below)."""
    rate = slope_j - slope_i
    if rate > 0.0:  # L_i − U_j = low_i − high_j + f·rate grows with f
        root = (high_j - low_i) / rate
    elif rate < 0.0:  # L_j − U_i grows with f
        root = (high_i - low_j) / -rate
    else:
        return f
    return root if root < f else f


def _fraction_that_fits(t: Vec4, d: Vec4, c: Vec4, lo: float, hi: float, k_min: float, k_max: float) -> float:
    """Largest f ∈ [0, 1] such that some k ∈ [k_min, k_max] puts t + f d + k c inside [lo, hi].

    Each rotor bounds k from below by L_i(f) = (lo − t_i)/c_i − f d_i/c_i and from above by
    U_i(f) = (hi − t_i)/c_i − f d_i/c_i (c_i > 0: the collective raises every rotor). A k
    exists iff every L_i ≤ every U_j, L_i ≤ k_max and U_j ≥ k_min: linear in f, so the
    largest f is the smallest root among the constraints that tighten with f (f = 0 is
    assumed to fit). Unrolled for four rotors: this runs inside the 400 Hz tick.
    """
    t0, t1, t2, t3 = t
    c0, c1, c2, c3 = c
    l0, l1, l2, l3 = (lo - t0) / c0, (lo - t1) / c1, (lo - t2) / c2, (lo - t3) / c3
    h0, h1, h2, h3 = (hi - t0) / c0, (hi - t1) / c1, (hi - t2) / c2, (hi - t3) / c3
    s0, s1, s2, s3 = d[0] / c0, d[1] / c1, d[2] / c2, d[3] / c3
    f = _pair_root(1.0, l0, h0, s0, l1, h1, s1)
    f = _pair_root(f, l0, h0, s0, l2, h2, s2)
    f = _pair_root(f, l0, h0, s0, l3, h3, s3)
    f = _pair_root(f, l1, h1, s1, l2, h2, s2)
    f = _pair_root(f, l1, h1, s1, l3, h3, s3)
    f = _pair_root(f, l2, h2, s2, l3, h3, s3)
    if k_max < _INF or k_min > -_INF:
        for low, high, slope in ((l0, h0, s0), (l1, h1, s1), (l2, h2, s2), (l3, h3, s3)):
            if slope < 0.0:  # L_i rises with f up to k_max
                root = (k_max - low) / -slope
            elif slope > 0.0:  # U_i falls with f down to k_min
                root = (high - k_min) / slope
            else:
                continue
            if root < f:
                f = root
    return f if f > 0.0 else 0.0


def _closest_shift(t: Vec4, c: Vec4, lo: float, hi: float, k_min: float, k_max: float) -> float:
    """The collective shift k ∈ [k_min, k_max] nearest 0 that puts t + k c inside [lo, hi]."""
    low = max((lo - t[0]) / c[0], (lo - t[1]) / c[1], (lo - t[2]) / c[2], (lo - t[3]) / c[3], k_min)
    high = min((hi - t[0]) / c[0], (hi - t[1]) / c[1], (hi - t[2]) / c[2], (hi - t[3]) / c[3], k_max)
    if low > high:  # no fit (rounding only, after _fraction_that_fits): split the violation
        return 0.5 * (low + high)
    return low if low > 0.0 else (high if high < 0.0 else 0.0)


@functools.lru_cache(maxsize=8)
def _allocation_tables(params: VehicleParams, nodes: int) -> tuple[tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]]:
    """(inverse, forward) allocation at each fold node, once per vehicle model (a gain change
    rebuilds the mixer on the loop thread: ~45 ms here, ~180 ms on a Pi 4, without this cache).
    The inverse is column-major (c_T, c_x, c_y, c_z); ValueError when the CoG leaves the rotors."""
    frame = params.frame
    inv_table, fwd_table = [], []
    for fold in np.linspace(frame.fold_min_rad, frame.fold_max_rad, nodes):
        a = allocation_matrix(params, float(fold))
        inv = np.linalg.inv(a)
        if np.any(inv[:, 0] <= 0.0):
            raise ValueError(f"fold {math.degrees(fold):.1f}°: the CoG is outside the rotors, pure thrust needs a negative rotor")
        inv_table.append(tuple(float(x) for x in inv.T.ravel()))
        fwd_table.append(tuple(float(x) for x in a.ravel()))
    return tuple(inv_table), tuple(fwd_table)


@mypyc_attr(serializable=True)
class Mixer:
    """Fold-aware inverse allocation with prioritised desaturation."""

    __slots__ = ("_k_f", "thrust_min_n", "thrust_max_n", "_yaw_shift_max", "_rp_shift_max", "_inverse", "_allocation",
                 "_inv")

    def __init__(self, params: VehicleParams, yaw_collective_margin: float = 0.15, grid_deg: float = 1.0,
                 rp_collective_margin: float = 0.1) -> None:
        rotor, frame = params.rotor, params.frame
        self._k_f = rotor.thrust_coeff_n_s2
        self.thrust_min_n = rotor.thrust_coeff_n_s2 * rotor.omega_idle_rad_s ** 2
        self.thrust_max_n = rotor.thrust_coeff_n_s2 * rotor.omega_max_rad_s ** 2
        inv_rows, fwd_rows = _allocation_tables(params, grid_nodes(frame.fold_min_rad, frame.fold_max_rad, grid_deg))
        self._inverse = FoldTable(frame.fold_min_rad, frame.fold_max_rad, inv_rows)  # A(α)⁻¹, column-major
        self._allocation = FoldTable(frame.fold_min_rad, frame.fold_max_rad, fwd_rows)  # A(α), read when saturated
        # the largest collective shift yaw may take: `margin` of the range on the most-shifted rotor
        widest = max(max(row[0:4]) for row in inv_rows)
        self._yaw_shift_max = yaw_collective_margin * (self.thrust_max_n - self.thrust_min_n) / widest
        # the most roll/pitch may raise the collective: `margin` of the range on the most-shifted rotor
        self._rp_shift_max = rp_collective_margin * (self.thrust_max_n - self.thrust_min_n) / widest
        self._inv = self._inverse(frame.fold_min_rad)

    def allocation_inverse(self, fold_rad: float) -> np.ndarray:
        """A(α)⁻¹ as the mixer uses it (4×4; for tests and tools)."""
        return np.array(self._inverse(fold_rad)).reshape(4, 4).T

    def mix(self, thrust_n: float, torque_b_nm: Vec3, fold_rad: float) -> tuple[Vec4, Vec4, bool, Vec4]:
        """Rotor thrusts and speeds for a wrench: (thrusts N, speeds rad/s, saturated, applied wrench).

        The applied wrench (T, τx, τy, τz) = A(α) · thrusts is what the rotors deliver after
        desaturation; the observer is fed with it (paper: "f_c, τ_c ... achieve the actual applied").
        """
        inv = self._inv = self._inverse(fold_rad)
        tx, ty, tz = torque_b_nm
        lo, hi = self.thrust_min_n, self.thrust_max_n
        t0 = inv[0] * thrust_n + inv[4] * tx + inv[8] * ty + inv[12] * tz
        t1 = inv[1] * thrust_n + inv[5] * tx + inv[9] * ty + inv[13] * tz
        t2 = inv[2] * thrust_n + inv[6] * tx + inv[10] * ty + inv[14] * tz
        t3 = inv[3] * thrust_n + inv[7] * tx + inv[11] * ty + inv[15] * tz
        saturated = not (lo <= t0 <= hi and lo <= t1 <= hi and lo <= t2 <= hi and lo <= t3 <= hi)
        if saturated:
            t0, t1, t2, t3 = self._desaturate(thrust_n, tx, ty, tz)
        thrusts = (t0, t1, t2, t3)
        k_f = self._k_f
        speeds = (math.sqrt(t0 / k_f), math.sqrt(t1 / k_f), math.sqrt(t2 / k_f), math.sqrt(t3 / k_f))
        if saturated:
            a = self._allocation(fold_rad)
            applied = (a[0] * t0 + a[1] * t1 + a[2] * t2 + a[3] * t3,
                       a[4] * t0 + a[5] * t1 + a[6] * t2 + a[7] * t3,
                       a[8] * t0 + a[9] * t1 + a[10] * t2 + a[11] * t3,
                       a[12] * t0 + a[13] * t1 + a[14] * t2 + a[15] * t3)
        else:
            applied = (thrust_n, tx, ty, tz)
        return thrusts, speeds, saturated, applied

    def _desaturate(self, thrust_n: float, tx: float, ty: float, tz: float) -> Vec4:
        """Steps 1–3 of the module docstring, for a wrench that does not fit as asked."""
        inv = self._inv
        lo, hi = self.thrust_min_n, self.thrust_max_n
        c0, c1, c2, c3 = inv[0:4]
        c: Vec4 = (c0, c1, c2, c3)
        # 0. the collective into the rotors' range
        base = (c0 * thrust_n, c1 * thrust_n, c2 * thrust_n, c3 * thrust_n)
        k = _closest_shift(base, c, lo, hi, -_INF, _INF)
        base = (base[0] + k * c0, base[1] + k * c1, base[2] + k * c2, base[3] + k * c3)
        # 1. roll/pitch with the collective: down without bound, up by at most the margin
        rp = (inv[4] * tx + inv[8] * ty, inv[5] * tx + inv[9] * ty,
              inv[6] * tx + inv[10] * ty, inv[7] * tx + inv[11] * ty)
        up = self._rp_shift_max
        f = _fraction_that_fits(base, rp, c, lo, hi, -_INF, up)
        t = (base[0] + f * rp[0], base[1] + f * rp[1], base[2] + f * rp[2], base[3] + f * rp[3])
        k = _closest_shift(t, c, lo, hi, -_INF, up)
        t = (t[0] + k * c0, t[1] + k * c1, t[2] + k * c2, t[3] + k * c3)
        # 2. yaw, lowering the collective by at most the yaw margin
        yaw = (inv[12] * tz, inv[13] * tz, inv[14] * tz, inv[15] * tz)
        margin = self._yaw_shift_max
        f = _fraction_that_fits(t, yaw, c, lo, hi, -margin, 0.0)
        t = (t[0] + f * yaw[0], t[1] + f * yaw[1], t[2] + f * yaw[2], t[3] + f * yaw[3])
        k = _closest_shift(t, c, lo, hi, -margin, 0.0)
        # 3. the collective is what gave way; clip rounding
        t0, t1, t2, t3 = t[0] + k * c0, t[1] + k * c1, t[2] + k * c2, t[3] + k * c3
        return (lo if t0 < lo else (hi if t0 > hi else t0), lo if t1 < lo else (hi if t1 > hi else t1),
                lo if t2 < lo else (hi if t2 > hi else t2), lo if t3 < lo else (hi if t3 > hi else t3))
