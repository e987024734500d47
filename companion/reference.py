"""The reference generator: every position setpoint the controller sees passes through here.

Whatever asks for a position — a mission step, take-off, land, hold, an offboard client
streaming a target that jumps 1 m, the geofence's hold point, a failsafe — the controller
receives a reference that respects the vehicle's limits: horizontal and vertical speed,
acceleration and jerk (`ReferenceLimits`, parameters `MQ_VEL_MAX`, `MQ_VZ_MAX`, `MQ_ACC_MAX`,
`MQ_JERK_MAX`). A target that already respects them (the executor's shaped trajectories) comes
out unchanged; a target that jumps is reached along a jerk-limited path without overshoot.

The shape follows PX4's position smoothing (FlightTaskAutoLineSmoothVel / PositionSmoothing:
a position error becomes a velocity command no faster than the vehicle can still stop from,
and the velocity is tracked by a jerk-limited acceleration), written here as a cascade on the
error between the generator's state (p, v, a) and the target (p_t, v_t, a_t):

    v* = v_t + ê · min(V(‖e‖), k_p ‖e‖)          e = p_t − p, V(d) the speed that stops in d   (1)
    v* scaled into the speed limits                 (horizontal ‖·‖ ≤ v_xy, |·| ≤ v_z, one scale)
    a* = a_t + ê_v · min(√(2 j_b ‖e_v‖), k_v ‖e_v‖)  e_v = v* − v, ‖a*‖ ≤ a_max               (2)
    j  = (a* − a)/Δt with ‖j‖ ≤ j_max; (p, v, a) integrated exactly over Δt at constant j      (3)

V(d) is the highest speed from which a jerk-limited stop (accel ≤ a_b, jerk ≤ j_b) covers no
more than d: d = v²/(2 a_b) + v a_b/(2 j_b) once a_b is reached, d = v √(v/j_b) before (the
time-optimal stop, solved for v). a_b, j_b are fractions of the limits (`BRAKE_FRACTION`) so
that the lag of stage (2) behind stage (1) never turns into an overshoot. With k_v = 4 k_p
the small-error dynamics are critically damped. When the target is feasible and the state is
on it, e = e_v = 0, a* = a_t and the output is the target itself.

Pure: `update(dt, target)` takes the tick's Δt and returns the reference; no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mypy_extensions import mypyc_attr

from companion.control.types import Setpoint
from companion.messages import Vec3

BRAKE_FRACTION = 0.7  # the stop that V(d) plans uses this much of the acceleration and jerk limits
POSITION_GAIN_1_S = 2.0  # k_p: small errors close at 2 /s
VELOCITY_GAIN_1_S = 4.0 * POSITION_GAIN_1_S  # k_v = 4 k_p: critically damped
_ZERO: Vec3 = (0.0, 0.0, 0.0)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class ReferenceLimits:
    """The vehicle's limits on its reference (FlightConfig: MQ_VEL_MAX, MQ_VZ_MAX, MQ_ACC_MAX, MQ_JERK_MAX)."""

    max_speed_m_s: float  # horizontal
    max_vertical_speed_m_s: float
    max_accel_m_s2: float
    max_jerk_m_s3: float


def stopping_speed_m_s(distance_m: float, accel_m_s2: float, jerk_m_s3: float) -> float:
    """V(d): the fastest speed from which a rest-to-rest jerk-limited stop needs at most `distance_m`."""
    if distance_m <= 0.0:
        return 0.0
    a, j = accel_m_s2, jerk_m_s3
    v_corner = a * a / j  # below this speed the stop never reaches a (a triangle of jerk)
    if distance_m <= v_corner * math.sqrt(v_corner / j):
        speed: float = (distance_m * distance_m * j) ** (1.0 / 3.0)  # d = v^{3/2} / √j (float ** float is Any to mypy)
        return speed
    # d = v²/(2a) + v a/(2j): the positive root of v² + (a²/j) v − 2 a d = 0
    b = a * a / j
    return 0.5 * (-b + math.sqrt(b * b + 8.0 * a * distance_m))


def _stopping_speed_slope(distance_m: float, accel_m_s2: float, jerk_m_s3: float) -> float:
    """dV/dd of `stopping_speed_m_s` (1/s)."""
    a, j = accel_m_s2, jerk_m_s3
    v_corner = a * a / j
    if distance_m <= v_corner * math.sqrt(v_corner / j):
        slope: float = (2.0 / 3.0) * (j / distance_m) ** (1.0 / 3.0)
        return slope
    b = a * a / j
    return 2.0 * a / math.sqrt(b * b + 8.0 * a * distance_m)


def stopping_distance_m(speed_m_s: float, accel_m_s2: float, jerk_m_s3: float) -> float:
    """The inverse of `stopping_speed_m_s`: how far a jerk-limited stop from `speed_m_s` travels."""
    v, a, j = abs(speed_m_s), accel_m_s2, jerk_m_s3
    if v * j <= a * a:
        return v * math.sqrt(v / j)
    return v * v / (2.0 * a) + v * a / (2.0 * j)


def _scale_into(vx: float, vy: float, vz: float, h_max: float, z_max: float) -> tuple[float, float, float]:
    """(vx, vy, vz) shortened (direction kept) until ‖(vx, vy)‖ ≤ h_max and |vz| ≤ z_max."""
    scale = 1.0
    h2 = vx * vx + vy * vy
    if h2 > h_max * h_max:
        scale = h_max / math.sqrt(h2)
    if abs(vz) * scale > z_max:
        scale = z_max / abs(vz)
    return (vx * scale, vy * scale, vz * scale) if scale < 1.0 else (vx, vy, vz)


@mypyc_attr(serializable=True)
class ReferenceGenerator:
    """The jerk-limited reference of the module docstring; one per flight core."""

    __slots__ = ("limits", "_p", "_v", "_a")

    def __init__(self, limits: ReferenceLimits, position_w_m: Vec3 = _ZERO) -> None:
        self.limits = limits
        self.reset(position_w_m)

    def reset(self, position_w_m: Vec3, velocity_w_m_s: Vec3 = _ZERO) -> None:
        """Start from `position_w_m` (at rest unless a velocity is given), e.g. on the ground."""
        lim = self.limits
        self._p = position_w_m
        self._v = _scale_into(*velocity_w_m_s, lim.max_speed_m_s, lim.max_vertical_speed_m_s)
        self._a = _ZERO

    @property
    def position_w_m(self) -> Vec3:
        return self._p

    @property
    def velocity_w_m_s(self) -> Vec3:
        return self._v

    def stopping_point_w_m(self) -> Vec3:
        """Where the reference comes to rest if it brakes now along its velocity (a hold point that
        does not make the vehicle turn back)."""
        vx, vy, vz = self._v
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if speed < 1e-9:
            return self._p
        lim = self.limits
        d = stopping_distance_m(speed, BRAKE_FRACTION * lim.max_accel_m_s2, BRAKE_FRACTION * lim.max_jerk_m_s3)
        k = d / speed
        p = self._p
        return (p[0] + k * vx, p[1] + k * vy, p[2] + k * vz)

    def update(self, dt: float, target: Setpoint) -> Setpoint:
        """One tick: the reference toward `target` (position, velocity and acceleration feed-forward,
        heading passed through). dt ≤ 0 returns the current state without moving."""
        if dt <= 0.0:
            return Setpoint(self._p, self._v, self._a, target.yaw_rad, target.yaw_rate_rad_s)
        lim = self.limits
        a_max, j_max = lim.max_accel_m_s2, lim.max_jerk_m_s3
        a_brake, j_brake = BRAKE_FRACTION * a_max, BRAKE_FRACTION * j_max
        px, py, pz = self._p
        vx, vy, vz = self._v
        ax, ay, az = self._a
        tpx, tpy, tpz = target.position_w_m
        tvx, tvy, tvz = _scale_into(*target.velocity_w_m_s, lim.max_speed_m_s, lim.max_vertical_speed_m_s)
        tax, tay, taz = target.accel_w_m_s2
        ta = math.sqrt(tax * tax + tay * tay + taz * taz)
        if ta > a_max:
            tax, tay, taz = tax * a_max / ta, tay * a_max / ta, taz * a_max / ta
        # The target is for the end of this tick: it is compared with the state carried there at
        # the present acceleration. Compared with the state now, a target moving at v looked v Δt
        # ahead, and the reference settled one tick ahead of a feasible circle (2 mm at 0.75 m/s).
        h, h2 = dt, 0.5 * dt * dt
        qx, qy, qz = px + vx * h + ax * h2, py + vy * h + ay * h2, pz + vz * h + az * h2
        ux, uy, uz = vx + ax * h, vy + ay * h, vz + az * h
        # (1) position error → velocity command
        ex, ey, ez = tpx - qx, tpy - qy, tpz - qz
        e = math.sqrt(ex * ex + ey * ey + ez * ez)
        if e > 1e-12:
            # While the acceleration toward the target unwinds (at j_b, over t = a_e/j_b) the
            # reference still travels v_e t + a_e t²/2: the stop must fit in what is left.
            a_e = (ax * ex + ay * ey + az * ez) / e
            reach = e
            if a_e > 0.0:
                t = a_e / j_brake
                reach -= ((ux * ex + uy * ey + uz * ez) / e) * t + 0.5 * a_e * t * t
            brake = stopping_speed_m_s(reach, a_brake, j_brake)
            closing_speed = POSITION_GAIN_1_S * e
            # min(brake, closing_speed), as a conditional: a builtin min of two floats costs ~1 300
            # instructions, the comparison ~130 (every tick)
            speed = (closing_speed if closing_speed < brake else brake) / e
            cvx, cvy, cvz = _scale_into(tvx + ex * speed, tvy + ey * speed, tvz + ez * speed,
                                        lim.max_speed_m_s, lim.max_vertical_speed_m_s)
            if brake < closing_speed and reach > 0.0:
                # On the braking curve the command falls at dV/dd · ḋ: fed forward to stage (2),
                # so the velocity does not lag the curve into an overshoot.
                closing = (ux * ex + uy * ey + uz * ez) / e - (tvx * ex + tvy * ey + tvz * ez) / e
                if closing > 0.0:
                    slope = _stopping_speed_slope(reach, a_brake, j_brake) * closing / e
                    tax, tay, taz = tax - ex * slope, tay - ey * slope, taz - ez * slope
        else:
            cvx, cvy, cvz = tvx, tvy, tvz
        # (2) velocity error → acceleration command
        wx, wy, wz = cvx - ux, cvy - uy, cvz - uz
        w = math.sqrt(wx * wx + wy * wy + wz * wz)
        if w > 1e-12:
            braking, linear = math.sqrt(2.0 * j_brake * w), VELOCITY_GAIN_1_S * w
            gain = (linear if linear < braking else braking) / w  # min(braking, linear)
            cax, cay, caz = tax + wx * gain, tay + wy * gain, taz + wz * gain
        else:
            cax, cay, caz = tax, tay, taz
        c = math.sqrt(cax * cax + cay * cay + caz * caz)
        if c > a_max:
            cax, cay, caz = cax * a_max / c, cay * a_max / c, caz * a_max / c
        # (3) jerk-limited acceleration, integrated exactly at constant jerk
        jx, jy, jz = (cax - ax) / dt, (cay - ay) / dt, (caz - az) / dt
        jn = math.sqrt(jx * jx + jy * jy + jz * jz)
        if jn > j_max:
            jx, jy, jz = jx * j_max / jn, jy * j_max / jn, jz * j_max / jn
        h3 = dt * dt * dt / 6.0
        self._p = (px + vx * h + ax * h2 + jx * h3, py + vy * h + ay * h2 + jy * h3, pz + vz * h + az * h2 + jz * h3)
        self._v = (vx + ax * h + jx * h2, vy + ay * h + jy * h2, vz + az * h + jz * h2)
        self._a = (ax + jx * h, ay + jy * h, az + jz * h)
        return Setpoint(self._p, self._v, self._a, target.yaw_rad, target.yaw_rate_rad_s)
