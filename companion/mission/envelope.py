"""Can this vehicle fly this mission here? Checks a ``Mission`` against an ``Envelope``.

The caller builds the ``Envelope`` from the vehicle model and the site (geofence); this module
knows neither. The checks are deliberately simple: every commanded point, the bounding box of
every circle, every commanded speed, acceleration, fold angle and fold rate, and every gap
against the vehicle's widths. Messages speak the file's language (degrees for angles) and
carry the numbers involved; each error points at the line and field where the value was
written (a value inherited from ``defaults:`` is reported once, at the default).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .limits import check_limits
from .loader import parse_mission
from .schema import (
    Circle,
    Goto,
    Grasp,
    Hover,
    Land,
    Mission,
    MissionError,
    MissionRejected,
    Morph,
    Takeoff,
    TraverseGap,
    Vec3,
)

_AXES = "xyz"
_EPS_M = 1e-9  # widths that fit exactly must not fail on float rounding (0.41 + 0.03 > 0.44)


@dataclass(frozen=True, slots=True)
class Envelope:
    """What the vehicle and the site allow. World frame, z up; SI units.

    ``gap_margin_m`` is the smallest clearance allowed on each pass through a gap (total, not per
    side); ``fold_allowed`` False forbids any fold beyond ``fold_min_rad`` (vehicle or site rule).
    """

    geofence_min_w_m: Vec3
    geofence_max_w_m: Vec3
    max_speed_m_s: float
    max_accel_m_s2: float
    max_vertical_speed_m_s: float
    fold_min_rad: float
    fold_max_rad: float
    servo_max_rad: float
    max_fold_rate_rad_s: float
    width_stretched_m: float
    width_folded_m: float
    gap_margin_m: float
    min_altitude_m: float
    fold_allowed: bool = True

    def fold_from_servo_rad(self, servo_rad: float) -> float:
        """Fold angle alpha for servo angle gamma (linear map: alpha = gamma * fold_max / servo_max)."""
        return servo_rad * self.fold_max_rad / self.servo_max_rad


def validate(mission: Mission, envelope: Envelope) -> list[MissionError]:
    """Every way ``mission`` leaves ``envelope``; an empty list means it fits."""
    check = _Check(mission, envelope)
    check.errors.extend(check_limits(mission))
    for k, step in enumerate(mission.steps):
        check.step(f"steps[{k}]", step)
    unique = list(dict.fromkeys(check.errors))  # a shared default is reported once
    return sorted(unique, key=lambda e: e.line or 0)


def load_and_validate(text: str, filename: str, envelope: Envelope) -> Mission:
    """Load and check a mission; raise ``MissionRejected`` with format and envelope errors together."""
    mission, errors = parse_mission(text, filename)
    if mission is not None:
        errors = errors + tuple(validate(mission, envelope))
    if errors or mission is None:
        raise MissionRejected(tuple(sorted(errors, key=lambda e: e.line or 0)))
    return mission


def _num(value: float, other: float | None = None, digits: int = 2) -> str:
    """``value`` with enough decimals to differ visibly from ``other``."""
    if other is not None and value != other:
        while digits < 6 and f"{value:.{digits}f}" == f"{other:.{digits}f}":
            digits += 1
    return f"{value:.{digits}f}"


def _deg(value_rad: float, other_rad: float | None = None) -> str:
    other = None if other_rad is None else math.degrees(other_rad)
    return f"{_num(math.degrees(value_rad), other, 1)} deg"


class _Check:
    """Accumulates envelope violations of one mission."""

    def __init__(self, mission: Mission, envelope: Envelope) -> None:
        self.mission, self.env = mission, envelope
        self.errors: list[MissionError] = []

    def add(self, path: str, message: str) -> None:
        """Record a violation of the value at mission path ``path``."""
        ref = self.mission.source.ref(path)
        if ref.implicit:
            message += " (a built-in default: set it in the step or in 'defaults:')"
        self.errors.append(MissionError(self.mission.source.file, ref.line, ref.field, message))

    # ---------------------------------------------------------------- generic checks

    def limit(self, path: str, value: float, maximum: float, what: str, unit: str) -> None:
        """``value`` must not exceed ``maximum``."""
        if value > maximum:
            self.add(path, f"{what} {_num(value, maximum)} {unit} is above the maximum {what} "
                     f"{_num(maximum, value)} {unit}")

    def axis(self, path: str, axis: int, value: float, what: str, detail: str = "") -> None:
        """One coordinate of a commanded point must lie in the geofence (and z above the minimum altitude)."""
        lo, hi = self.env.geofence_min_w_m[axis], self.env.geofence_max_w_m[axis]
        name = _AXES[axis]
        if value < lo:
            self.add(path, f"{what} {name} = {_num(value, lo)} m{detail} is outside the geofence: below its "
                     f"minimum {name} = {_num(lo, value)} m")
        elif value > hi:
            self.add(path, f"{what} {name} = {_num(value, hi)} m{detail} is outside the geofence: above its "
                     f"maximum {name} = {_num(hi, value)} m")
        if axis == 2 and value < self.env.min_altitude_m:
            self.add(path, f"{what} z = {_num(value, self.env.min_altitude_m)} m{detail} is below the minimum "
                     f"altitude {_num(self.env.min_altitude_m, value)} m")

    def point(self, path: str, p: tuple[float, ...], what: str) -> None:
        """Every coordinate of a commanded point."""
        for i, value in enumerate(p):
            self.axis(f"{path}[{i}]", i, value, what)

    # ---------------------------------------------------------------- per step

    def step(self, path: str, step: object) -> None:
        """Dispatch on the step's type."""
        env = self.env
        if isinstance(step, Takeoff):
            self.axis(f"{path}.altitude_m", 2, step.altitude_m, "takeoff altitude")
            self.limit(f"{path}.speed_m_s", step.speed_m_s, env.max_vertical_speed_m_s, "vertical speed", "m/s")
        elif isinstance(step, Goto):
            self.point(f"{path}.position_m", step.position_w_m, "waypoint")
            self.limit(f"{path}.speed_m_s", step.speed_m_s, env.max_speed_m_s, "speed", "m/s")
            self.limit(f"{path}.accel_m_s2", step.accel_m_s2, env.max_accel_m_s2, "acceleration", "m/s^2")
        elif isinstance(step, Hover) and step.position_w_m is not None:
            self.point(f"{path}.position_m", step.position_w_m, "hover point")
        elif isinstance(step, Morph):
            self.morph(path, step)
        elif isinstance(step, Circle):
            self.circle(path, step)
        elif isinstance(step, Grasp):
            self.grasp(path, step)
        elif isinstance(step, TraverseGap):
            self.traverse_gap(path, step)
        elif isinstance(step, Land):
            self.limit(f"{path}.speed_m_s", step.speed_m_s, env.max_vertical_speed_m_s, "vertical speed", "m/s")

    def morph(self, path: str, step: Morph) -> None:
        """Fold target within range (servo angle within range), rate within limit, folding allowed."""
        env = self.env
        target = step.target_fold_rad(env.fold_min_rad, env.fold_max_rad, env.servo_max_rad)
        field = f"{path}.servo_deg" if step.servo_rad is not None else f"{path}.fold_deg"
        if step.servo_rad is not None and not 0.0 <= step.servo_rad <= env.servo_max_rad:
            self.add(field, f"servo angle {_deg(step.servo_rad)} is outside the servo range "
                     f"0.0 to {_deg(env.servo_max_rad)}")
        elif not env.fold_min_rad <= target <= env.fold_max_rad:
            bound = env.fold_min_rad if target < env.fold_min_rad else env.fold_max_rad
            self.add(field, f"fold angle {_deg(target, bound)} is outside the fold range "
                     f"{_num(math.degrees(env.fold_min_rad), digits=1)} to {_deg(env.fold_max_rad)}")
        if not env.fold_allowed and target > env.fold_min_rad:
            self.add(field, f"folding is not allowed on this vehicle or site, and this step folds the arms "
                     f"to {_deg(target)}")
        if step.rate_rad_s is not None and step.rate_rad_s > env.max_fold_rate_rad_s:
            self.add(f"{path}.rate_deg_s", f"fold rate {_deg(step.rate_rad_s, env.max_fold_rate_rad_s)}/s is above "
                     f"the maximum fold rate {_deg(env.max_fold_rate_rad_s, step.rate_rad_s)}/s")

    def circle(self, path: str, step: Circle) -> None:
        """Bounding box in the geofence; tangential speed and centripetal acceleration within limits."""
        r = step.radius_m
        for i, c in enumerate(step.centre_w_m):
            for sign in (-1.0, 1.0):
                detail = f" (centre {_num(c)} {'-+'[sign > 0]} radius {_num(r)})"
                self.axis(f"{path}.centre_m[{i}]", i, c + sign * r, "circle edge", detail)
        self.axis(f"{path}.altitude_m", 2, step.altitude_m, "circle altitude")
        v, a = step.speed_m_s, step.centripetal_accel_m_s2
        if v > self.env.max_speed_m_s:
            self.add(f"{path}.period_s", f"circle needs speed 2*pi*{_num(r)} m / {_num(step.period_s)} s = "
                     f"{_num(v, self.env.max_speed_m_s)} m/s, above the maximum speed "
                     f"{_num(self.env.max_speed_m_s, v)} m/s")
        if a > self.env.max_accel_m_s2:
            self.add(f"{path}.period_s", f"circle needs centripetal acceleration (2*pi / {_num(step.period_s)} s)^2 "
                     f"* {_num(r)} m = {_num(a, self.env.max_accel_m_s2)} m/s^2, above the maximum acceleration "
                     f"{_num(self.env.max_accel_m_s2, a)} m/s^2")

    def grasp(self, path: str, step: Grasp) -> None:
        """Object and approach point inside the geofence, descent speed within limit, folding allowed."""
        obj = self.mission.object_named(step.object_name)
        if obj is None:
            self.add(f"{path}.object", f"undefined object {step.object_name!r}")
            return
        where = f"objects.{obj.name}.position_m"
        for i in (0, 1):
            self.axis(f"{where}[{i}]", i, obj.position_w_m[i], f"object {obj.name!r} at")
        top = obj.top_w_m[2]
        approach = top + step.approach_height_m
        if approach > self.env.geofence_max_w_m[2]:
            self.add(f"{path}.approach_height_m", f"approach point z = {_num(top)} m (object top) + "
                     f"{_num(step.approach_height_m)} m = {_num(approach, self.env.geofence_max_w_m[2])} m is outside "
                     f"the geofence: above its maximum z = {_num(self.env.geofence_max_w_m[2], approach)} m")
        self.limit(f"{path}.descend_speed_m_s", step.descend_speed_m_s, self.env.max_vertical_speed_m_s,
                   "vertical speed", "m/s")
        if not self.env.fold_allowed:
            self.add(path, f"grasping {obj.name!r} closes the gripper by folding the arms, and folding is not "
                     "allowed on this vehicle or site")

    def traverse_gap(self, path: str, step: TraverseGap) -> None:
        """The gap is wide enough for the folded vehicle, and for the stretched one if folding is forbidden."""
        env = self.env
        gap = self.mission.gap_named(step.gap_name)
        if gap is None:
            self.add(f"{path}.gap", f"undefined gap {step.gap_name!r}")
            return
        margin = env.gap_margin_m
        if step.margin_m is not None:
            if step.margin_m < env.gap_margin_m:
                self.add(f"{path}.margin_m", f"margin {_num(step.margin_m, env.gap_margin_m)} m is below the "
                         f"smallest gap margin allowed, {_num(env.gap_margin_m, step.margin_m)} m")
            margin = max(step.margin_m, env.gap_margin_m)
        self.point(f"gaps.{gap.name}.centre_m", gap.centre_w_m, f"gap {gap.name!r} centre")
        width = gap.width_m
        if env.width_folded_m + margin > width + _EPS_M:
            self.add(f"{path}.gap", f"gap {gap.name!r} is {_num(width, env.width_folded_m + margin)} m wide; the "
                     f"folded vehicle needs {_num(env.width_folded_m)} m + {_num(margin)} m margin")
        elif env.width_stretched_m + margin > width + _EPS_M and not env.fold_allowed:
            self.add(f"{path}.gap", f"gap {gap.name!r} is {_num(width, env.width_stretched_m + margin)} m wide; "
                     f"the stretched vehicle needs {_num(env.width_stretched_m)} m + {_num(margin)} m margin, and "
                     f"folding to {_num(env.width_folded_m)} m is not allowed on this vehicle or site")
