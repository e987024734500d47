"""The flight core's settings: what a parameter (companion/params.py) or a config file can change.

`FlightConfig` is the flight core's own (controller, site, envelope, fold profile); `Settings` is
everything together (gains, flight and safety limits, the vehicle model), and `settings_problems`
the cross-field checks that make a set of settings unflyable. The flight core applies settings at
a tick boundary (`FlightCore.apply_settings`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING

from companion import vehicle as vm
from companion.control.gains import ControlGains
from companion.estimation import EstimatorConfig
from companion.messages import Vec3
from companion.safety import SafetyConfig

if TYPE_CHECKING:
    from _typeshed import DataclassInstance


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """The flight core's settings: controller, site and envelope."""

    controller: str = "asmc"
    geofence_min_w_m: Vec3 = (-3.0, -3.0, 0.0)
    geofence_max_w_m: Vec3 = (3.0, 3.0, 2.5)
    max_speed_m_s: float = 2.0
    max_accel_m_s2: float = 3.0
    max_vertical_speed_m_s: float = 1.0
    max_jerk_m_s3: float = 20.0  # the reference's jerk limit (companion/reference.py); ≈ 2 rad/s of tilt rate
    gap_margin_m: float = 0.03  # the least total clearance allowed through a gap
    fold_allowed: bool = True
    default_fold_rate_rad_s: float = math.radians(140.0)  # a morph without a rate: the whole fold in ~0.7 s
    fold_accel_rad_s2: float = math.radians(700.0)  # the fold command's acceleration limit
    max_yaw_rate_rad_s: float = math.radians(60.0)  # a heading step (a gap's normal) is turned into a ramp
    regulated_point_above_cog_m: float = 0.02  # see companion/cog_frame.py
    grasp_gap_m: float = 0.0175  # between the body's bottom and an object's top when the gripper closes
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)


@dataclass(frozen=True, slots=True)
class Settings:
    """Everything a parameter can change (companion/params.py): gains, flight and safety limits, the model."""

    gains: ControlGains
    flight: FlightConfig
    vehicle: vm.VehicleParams


def settings_problems(settings: Settings) -> tuple[str, ...]:
    """Cross-field problems that make a set of settings unflyable (each one a sentence)."""
    problems = []
    c, s = settings.flight, settings.flight.safety
    if not all(lo < hi for lo, hi in zip(c.geofence_min_w_m, c.geofence_max_w_m)):
        problems.append("the geofence's minimum corner must be below its maximum on every axis")
    if not s.battery_critical_v < s.battery_low_v < s.battery_arm_v:
        problems.append("battery thresholds must rise: critical < low < arming")
    values = [v for v in _numbers(settings)]
    if not all(math.isfinite(v) for v in values):
        problems.append("a parameter is not finite")
    return tuple(problems)


def _numbers(obj: DataclassInstance) -> list[float]:
    out: list[float] = []
    for f in fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, bool):
            continue
        if isinstance(v, (int, float)):
            out.append(float(v))
        elif isinstance(v, tuple):
            out.extend(float(x) for x in v if isinstance(x, (int, float)) and not isinstance(x, bool))
        elif hasattr(v, "__dataclass_fields__"):
            out.extend(_numbers(v))
    return out
