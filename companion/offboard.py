"""An offboard program's setpoints (MAVLink SET_POSITION_TARGET_*, Zenoh offboard), as the flight
core takes and flies them.

Every setpoint is kept, in every mode, and flown in offboard mode through the reference generator
(`companion/reference.py`). A target outside the flyable volume (the geofence less the geofence
rule's margin and a tracking allowance) is clipped to it; a velocity beyond the vehicle's speed
limits is clipped to them; the client is told once each time, and once when its setpoints are
within again (PX4 answers a setpoint it cannot fly the same way: it flies what it can and says
so). Only a setpoint that is not finite is refused, and the last good one stands. A velocity
setpoint moves a target point (`target`), which a wall of the volume stops and which runs no
more than OFFBOARD_LEAD_M ahead of the reference.

Pure: `take(now, …)` and `target(dt, …)` take the time and data; what a client must hear goes to
`notify(severity, text, kind, subject)`, the flight core's event queue.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from mypy_extensions import mypyc_attr

from companion.commands import CommandResult, OffboardSetpoint, refused
from companion.control.types import Setpoint
from companion.messages import EventKind, Vec3
from companion.reference import BRAKE_FRACTION, ReferenceLimits, stopping_speed_m_s

OFFBOARD_LEAD_M = 0.5  # a velocity setpoint's target point runs at most this far ahead of the reference
WALL_NEAR_M = 0.5  # a velocity held back this near a wall of the volume is "stopped at the volume"

Notify = Callable[[str, str, str, str], None]


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class FlyableVolume:
    """Where offboard targets may be: the box [min_w_m, max_w_m], the geofence less `inset_m`; and
    the speeds an offboard velocity may ask for."""

    min_w_m: Vec3
    max_w_m: Vec3
    inset_m: float
    max_speed_m_s: float
    max_vertical_speed_m_s: float

    def clip(self, p: Vec3) -> Vec3:
        lo, hi = self.min_w_m, self.max_w_m
        return (min(max(p[0], lo[0]), hi[0]), min(max(p[1], lo[1]), hi[1]), min(max(p[2], lo[2]), hi[2]))


def _tell_once(told: bool, off: bool, notify: Notify, warning: Callable[[], str], back: str) -> bool:
    """Tell the client once when its setpoints go `off` the limits (a warning), and once when they are
    back within (`back`); returns whether it stands told."""
    if off and not told:
        notify("warning", warning(), "", "")
    elif told and not off:
        notify("info", back, "", "")
    return off


@mypyc_attr(serializable=True)
class Offboard:
    """The latest offboard setpoint (`setpoint`, taken at `time_s`) and what the client was told."""

    __slots__ = ("setpoint", "time_s", "_velocity", "_point", "_clipped", "_bad", "_fast")

    def __init__(self) -> None:
        self.setpoint: Setpoint | None = None
        self.time_s = -math.inf
        self._velocity: Vec3 | None = None  # a velocity setpoint's velocity (None: a position setpoint)
        self._point: Vec3 = (0.0, 0.0, 0.0)  # where a velocity setpoint's target point is
        self._clipped = False  # the client was told its target is outside the flyable volume
        self._bad = False  # the client was told its setpoints are not finite
        self._fast = False  # the client was told its velocities are beyond the limits

    def take(self, now: float, cmd: OffboardSetpoint, *, yaw_rad: float, reference_w_m: Vec3,
             volume: FlyableVolume, notify: Notify) -> CommandResult:
        """Keep `cmd` (its heading `yaw_rad` when it gives none); the result's reasons say what was clipped."""
        position = cmd.position_w_m
        values = (position or ()) + cmd.velocity_w_m_s + ((cmd.yaw_rad,) if cmd.yaw_rad is not None else ())
        if not all(math.isfinite(v) for v in values):
            if not self._bad:
                self._bad = True
                reason = "not finite: ignored (the last good one stands)"
                notify("warning", f"offboard setpoint refused: {reason}", EventKind.REFUSED, "offboard setpoint")
                return refused(reason)
            return refused("offboard setpoint not finite")
        self._bad = False
        yaw = yaw_rad if cmd.yaw_rad is None else cmd.yaw_rad
        velocity = self._clip_velocity(cmd.velocity_w_m_s, volume, notify)
        speed_note = ((f"offboard velocity ({cmd.velocity_w_m_s[0]:.3g}, {cmd.velocity_w_m_s[1]:.3g}, "
                       f"{cmd.velocity_w_m_s[2]:.3g}) m/s beyond the limits: clipped to ({velocity[0]:.2f}, "
                       f"{velocity[1]:.2f}, {velocity[2]:.2f})",) if velocity != cmd.velocity_w_m_s else ())
        self.time_s = now
        if position is None:  # a velocity setpoint: the target point moves with it (`target`)
            if self._velocity is None:
                self._point = reference_w_m
            self._velocity = velocity
            self.setpoint = Setpoint(self._point, velocity, yaw_rad=yaw)
            return CommandResult(True, speed_note)
        self._velocity = None
        inside = self._clip_position(position, volume, notify)
        note = ((f"offboard target {math.dist(inside, position):.2f} m outside the flyable volume (the geofence "
                 f"less {volume.inset_m:g} m): clipped to ({inside[0]:.2f}, {inside[1]:.2f}, {inside[2]:.2f})",)
                if inside != position else ())
        self.setpoint = Setpoint(inside, velocity, yaw_rad=yaw)
        return CommandResult(True, note + speed_note)

    def _clip_velocity(self, v: Vec3, volume: FlyableVolume, notify: Notify) -> Vec3:
        """``v`` within the horizontal speed (its direction kept) and the vertical speed; the client is
        told once when its velocities exceed them, and once when they are within again."""
        horizontal = math.hypot(v[0], v[1])
        v_max, vz_max = volume.max_speed_m_s, volume.max_vertical_speed_m_s
        scale = v_max / horizontal if horizontal > v_max else 1.0
        vz = min(max(v[2], -vz_max), vz_max)
        clipped: Vec3 = (v[0] * scale, v[1] * scale, vz) if scale != 1.0 or vz != v[2] else v
        self._fast = _tell_once(self._fast, clipped != v, notify, lambda: (
            f"offboard velocity {math.hypot(horizontal, v[2]):.3g} m/s beyond the limits (horizontal {v_max:g} m/s, "
            f"vertical {vz_max:g} m/s): clipped to ({clipped[0]:.2f}, {clipped[1]:.2f}, {clipped[2]:.2f}) m/s"),
            "offboard velocity within the limits again")
        return clipped

    def _clip_position(self, p: Vec3, volume: FlyableVolume, notify: Notify) -> Vec3:
        """`p` clipped into the flyable volume; the client is told once when its targets leave it, and
        once when they are back inside."""
        inside = volume.clip(p)
        self._clipped = _tell_once(self._clipped, inside != p, notify, lambda: (
            f"offboard target {math.dist(inside, p):.2f} m outside the flyable volume (the geofence less "
            f"{volume.inset_m:g} m): clipped to ({inside[0]:.2f}, {inside[1]:.2f}, {inside[2]:.2f})"),
            "offboard target inside the flyable volume again")
        return inside

    def target(self, dt: float, *, reference_w_m: Vec3, limits: ReferenceLimits, volume: FlyableVolume,
               notify: Notify) -> Setpoint:
        """This tick's offboard target. For a velocity setpoint the target point advances at the
        velocity on each axis where it may: inside the flyable volume (a wall stops it, and the
        velocity into the wall is dropped) and no more than OFFBOARD_LEAD_M ahead of the
        reference (so that a stop does not become a catch-up)."""
        sp = self.setpoint
        assert sp is not None
        velocity = self._velocity
        if velocity is None:
            return sp
        q, r = self._point, reference_w_m
        lo, hi = volume.min_w_m, volume.max_w_m
        point, held = list(q), [0.0, 0.0, 0.0]
        a_b, j_b = BRAKE_FRACTION * limits.max_accel_m_s2, BRAKE_FRACTION * limits.max_jerk_m_s3
        room = [(hi[k] - r[k]) if velocity[k] >= 0.0 else (r[k] - lo[k]) for k in range(3)]
        for k in range(3):
            # no faster toward a wall than the reference can still stop from before it
            v = math.copysign(min(abs(velocity[k]), stopping_speed_m_s(room[k], a_b, j_b)), velocity[k])
            nxt = q[k] + v * dt
            ahead = (nxt - r[k]) * (1.0 if velocity[k] >= 0.0 else -1.0)
            if lo[k] <= nxt <= hi[k] and ahead <= OFFBOARD_LEAD_M:
                point[k], held[k] = nxt, v
            elif not lo[k] <= nxt <= hi[k]:
                point[k] = min(max(nxt, lo[k]), hi[k])
        target: Vec3 = (point[0], point[1], point[2])
        walled = any(abs(held[k]) < abs(velocity[k]) - 1e-9 and room[k] < WALL_NEAR_M for k in range(3))
        if walled and not self._clipped:
            self._clipped = True
            notify("warning", f"offboard velocity stopped at the flyable volume (the geofence less {volume.inset_m:g} m)",
                   "", "")
        elif not walled and self._clipped and all(room[k] > WALL_NEAR_M or velocity[k] == 0.0 for k in range(3)):
            self._clipped = False
            notify("info", "offboard velocity inside the flyable volume again", "", "")
        self._point = target
        return Setpoint(target, (held[0], held[1], held[2]), yaw_rad=sp.yaw_rad)
