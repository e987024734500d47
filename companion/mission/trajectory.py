"""Reference trajectories for the mission executor: position, velocity and acceleration against time.

Each trajectory is a small frozen object with `duration_s` and `sample(t)` for t ≥ 0 (past the
end it holds the end point). All in the world frame, z up, SI units. Pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mypy_extensions import mypyc_attr

Vec3 = tuple[float, float, float]
Sample = tuple[Vec3, Vec3, Vec3]  # position, velocity, acceleration

_ZERO: Vec3 = (0.0, 0.0, 0.0)


def trapezoid(distance_m: float, v_max: float, a_max: float) -> tuple[float, float, float]:
    """Time of the ramp, peak speed and total time of a rest-to-rest trapezoidal profile."""
    if distance_m <= 0.0:
        return 0.0, 0.0, 0.0
    t_ramp = v_max / a_max
    if a_max * t_ramp * t_ramp >= distance_m:  # never reaches v_max: a triangle
        t_ramp = math.sqrt(distance_m / a_max)
        return t_ramp, a_max * t_ramp, 2.0 * t_ramp
    cruise = (distance_m - a_max * t_ramp * t_ramp) / v_max
    return t_ramp, v_max, 2.0 * t_ramp + cruise


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class Hold:
    """Stay at one point."""

    point_w_m: Vec3
    duration_s: float = 0.0

    def sample(self, t: float) -> Sample:
        return self.point_w_m, _ZERO, _ZERO


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class Line:
    """A straight rest-to-rest move with limited speed and acceleration (trapezoidal speed)."""

    start_w_m: Vec3
    end_w_m: Vec3
    v_max_m_s: float
    a_max_m_s2: float

    @property
    def length_m(self) -> float:
        return math.dist(self.start_w_m, self.end_w_m)

    @property
    def duration_s(self) -> float:
        return trapezoid(self.length_m, self.v_max_m_s, self.a_max_m_s2)[2]

    def sample(self, t: float) -> Sample:
        length = self.length_m
        if length <= 1e-9:
            return self.end_w_m, _ZERO, _ZERO
        t_ramp, v_peak, total = trapezoid(length, self.v_max_m_s, self.a_max_m_s2)
        a = self.a_max_m_s2 if v_peak >= self.v_max_m_s - 1e-12 else v_peak / t_ramp
        if t <= 0.0:
            s, v, acc = 0.0, 0.0, 0.0
        elif t < t_ramp:
            s, v, acc = 0.5 * a * t * t, a * t, a
        elif t < total - t_ramp:
            s, v, acc = 0.5 * a * t_ramp * t_ramp + v_peak * (t - t_ramp), v_peak, 0.0
        elif t < total:
            left = total - t
            s, v, acc = length - 0.5 * a * left * left, a * left, -a
        else:
            s, v, acc = length, 0.0, 0.0
        b, e = self.start_w_m, self.end_w_m
        ux, uy, uz = (e[0] - b[0]) / length, (e[1] - b[1]) / length, (e[2] - b[2]) / length
        return ((b[0] + s * ux, b[1] + s * uy, b[2] + s * uz),
                (ux * v, uy * v, uz * v), (ux * acc, uy * acc, uz * acc))


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class Arc:
    """A horizontal circle at constant angular rate ω, entered and left with a smooth speed change.

    Over the first and the last `ramp_s` the angular rate changes linearly between 0 and ω, so
    the vehicle leaves its start point at rest and stops at the end: φ(t) = φ₀ + ½ ω t² / T_r
    while speeding up, φ₀ + ω (t − T_r/2) on the circle. The angle flown is ω · laps · period.
    """

    centre_w_m: tuple[float, float]
    altitude_m: float
    radius_m: float
    period_s: float
    laps: float
    ccw: bool = True
    start_phase_rad: float = 0.0
    ramp_s: float = 1.0

    @property
    def duration_s(self) -> float:
        return self.laps * self.period_s + self.ramp_s

    @property
    def start_w_m(self) -> Vec3:
        return self._point(self.start_phase_rad)

    def _point(self, phase: float) -> Vec3:
        cx, cy = self.centre_w_m
        return (cx + self.radius_m * math.cos(phase), cy + self.radius_m * math.sin(phase), self.altitude_m)

    def sample(self, t: float) -> Sample:
        omega = 2.0 * math.pi / self.period_s * (1.0 if self.ccw else -1.0)
        ramp, total = self.ramp_s, self.duration_s
        end_phase = self.start_phase_rad + omega * (total - ramp)
        if t <= 0.0:
            phase, rate, rate_dot = self.start_phase_rad, 0.0, 0.0
        elif t < ramp:
            phase, rate, rate_dot = self.start_phase_rad + 0.5 * omega * t * t / ramp, omega * t / ramp, omega / ramp
        elif t < total - ramp:
            phase, rate, rate_dot = self.start_phase_rad + omega * (t - 0.5 * ramp), omega, 0.0
        elif t < total:
            left = total - t
            phase, rate, rate_dot = end_phase - 0.5 * omega * left * left / ramp, omega * left / ramp, -omega / ramp
        else:
            phase, rate, rate_dot = end_phase, 0.0, 0.0
        c, s = math.cos(phase), math.sin(phase)
        r = self.radius_m
        cx, cy = self.centre_w_m
        position = (cx + r * c, cy + r * s, self.altitude_m)  # _point(phase), with the cosine and sine at hand
        velocity = (-r * s * rate, r * c * rate, 0.0)
        accel = (-r * c * rate * rate - r * s * rate_dot, -r * s * rate * rate + r * c * rate_dot, 0.0)
        return position, velocity, accel
