"""From the centre frame {F_c} (the motion capture's, the mission's) to the point the controller
regulates: the CoG, which moves in {F_c} as the arms fold (paper eq. 2).

p_CoG = p_c + R r_CoG(α) and ṗ_CoG = ṗ_c + R (ω × r_CoG + ṙ_CoG): while the arms fold the CoG moves
in {F_c} at ṙ_CoG = r'(α) α̇. The reference moves the same way, with its velocity and acceleration
fed forward, ċ = c'(α) α̇ and c̈ = c''(α) α̇² + c'(α) α̈ (derivatives of the tabulated eq. 2), so that
folding does not move the body.

The regulated point is the model's CoG raised by `above_cog_m`. Regulating a point a distance d
below the true CoG makes the position dynamics non-minimum-phase (ẍ = g θ − d θ̈: a zero at
√(g/d), 44 rad/s for d = 5 mm), and with this attitude loop a CoG model 5 mm too low already
diverged in hover. A point a little above the modelled CoG keeps a CoG-height error of that size
on the safe side.

Pure and allocation-light: plain floats, one table lookup per fold angle.
"""

from __future__ import annotations

import functools
import math

from mypy_extensions import mypyc_attr

from companion import vehicle as vm
from companion.control.types import Setpoint, VehicleState
from companion.estimation import Estimate
from companion.fold_table import FoldTable, grid_nodes, grid_rad


@functools.lru_cache(maxsize=8)
def _cog_heights(params: vm.VehicleParams) -> tuple[tuple[float], ...]:
    """Height of the CoG in {F_c} (eq. 2) on a 1° fold grid."""
    frame = params.frame
    nodes = grid_nodes(frame.fold_min_rad, frame.fold_max_rad)
    return tuple((float(vm.mass_properties(params, a).cog_c_m[2]),)
                 for a in grid_rad(frame.fold_min_rad, frame.fold_max_rad, nodes))


@mypyc_attr(serializable=True)
class CogFrame:
    """`to_cog(est, setpoint, fold, fold_rate, fold_accel)`: the estimate and the reference at the
    regulated point (see the module docstring)."""

    __slots__ = ("_heights", "_above_m", "_fold", "_terms")

    def __init__(self, params: vm.VehicleParams, above_cog_m: float) -> None:
        frame = params.frame
        self._heights = FoldTable(frame.fold_min_rad, frame.fold_max_rad, _cog_heights(params))
        self._above_m = above_cog_m
        self._fold = math.nan
        self._terms = (0.0, 0.0, 0.0)

    def height_m(self, fold_rad: float) -> float:
        """Height in {F_c} of the regulated point at `fold_rad`."""
        return self._heights.first(fold_rad) + self._above_m

    def _height_terms(self, fold: float) -> tuple[float, float, float]:
        """c(α), c'(α), c''(α), by central differences on the table; reused while the arms are still."""
        if fold != self._fold:
            h = 1e-3
            cz = self.height_m(fold)
            c_lo, c_hi = self.height_m(fold - h), self.height_m(fold + h)
            self._fold = fold
            self._terms = (cz, (c_hi - c_lo) / (2.0 * h), (c_hi - 2.0 * cz + c_lo) / (h * h))
        return self._terms

    def to_cog(self, est: Estimate, setpoint: Setpoint, fold_rad: float, fold_rate_rad_s: float,
               fold_accel_rad_s2: float) -> tuple[VehicleState, Setpoint]:
        cz, d1, d2 = self._height_terms(fold_rad)
        rate, accel = fold_rate_rad_s, fold_accel_rad_s2
        q = est.attitude_wxyz
        qw, qx, qy, qz = q
        # Columns of R(q): R (0, 0, c_z) = c_z r₃; R (ω × (0, 0, c_z) + ṙ) = c_z (ω_y r₁ − ω_x r₂) + ṙ_z r₃
        r1x, r1y, r1z = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qw * qz), 2.0 * (qx * qz - qw * qy)
        r2x, r2y, r2z = 2.0 * (qx * qy - qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz + qw * qx)
        r3x, r3y, r3z = 2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
        ox, oy, oz = cz * r3x, cz * r3y, cz * r3z
        wx, wy, _ = est.rate_b_rad_s
        a, b, c = cz * wy, -cz * wx, d1 * rate
        vx = a * r1x + b * r2x + c * r3x
        vy = a * r1y + b * r2y + c * r3y
        vz = a * r1z + b * r2z + c * r3z
        p, v = est.position_w_m, est.velocity_w_m_s
        state = VehicleState((p[0] + ox, p[1] + oy, p[2] + oz), (v[0] + vx, v[1] + vy, v[2] + vz), q, est.rate_b_rad_s)
        sp, sv, sa = setpoint.position_w_m, setpoint.velocity_w_m_s, setpoint.accel_w_m_s2
        cog_setpoint = Setpoint((sp[0], sp[1], sp[2] + cz), (sv[0], sv[1], sv[2] + d1 * rate),
                                (sa[0], sa[1], sa[2] + d2 * rate * rate + d1 * accel),
                                setpoint.yaw_rad, setpoint.yaw_rate_rad_s)
        return state, cog_setpoint
