"""The planned path of a mission, drawn in the 3D view before Start (pure).

``planned_path(mission, start_w_m, takeoff_altitude_m)`` follows the steps as the executor flies
them, roughly (the same legs as run.py's ETA): the take-off the panel adds for a vehicle on the
ground, straight legs for goto/hover/grasp approaches/gap traverses/landing, the circle's full lap
(laps repeat it). It returns world points (N, 3) in flying order; ``path_segments`` makes line
segments of them for Viser. The vehicle flies its own reference; this is a picture of the plan.
"""

from __future__ import annotations

import math

import numpy as np

from companion.mission.schema import Circle, Direction, Goto, Grasp, Hover, Land, Mission, Takeoff, TraverseGap
from groundstation.run import GAP_STANDOFF_M

CIRCLE_POINTS = 72


def planned_path(mission: Mission, start_w_m, takeoff_altitude_m: float | None = None) -> np.ndarray:
    """World points (N, 3) of the plan from ``start_w_m``; ``takeoff_altitude_m``: the panel's
    take-off first (a vehicle on the ground whose mission does not begin with one)."""
    here = tuple(float(x) for x in start_w_m)
    pts = [here]

    def go(p) -> None:
        nonlocal here
        here = tuple(float(x) for x in p)
        pts.append(here)

    if takeoff_altitude_m is not None and (not mission.steps or mission.steps[0].kind != "takeoff"):
        go((here[0], here[1], takeoff_altitude_m))
    for step in mission.steps:
        if isinstance(step, Takeoff):
            go((here[0], here[1], step.altitude_m))
        elif isinstance(step, Goto):
            go(step.position_w_m)
        elif isinstance(step, Hover) and step.position_w_m is not None:
            go(step.position_w_m)
        elif isinstance(step, Circle):
            cx, cy = step.centre_w_m
            sign = -1.0 if step.direction == Direction.CW else 1.0
            for k in range(CIRCLE_POINTS + 1):
                a = step.start_phase_rad + sign * 2.0 * math.pi * k / CIRCLE_POINTS
                go((cx + step.radius_m * math.cos(a), cy + step.radius_m * math.sin(a), step.altitude_m))
        elif isinstance(step, Grasp):
            obj = mission.object_named(step.object_name)
            if obj is not None:
                top = obj.top_w_m
                above = (top[0], top[1], top[2] + 0.04 + step.approach_height_m)
                go(above)
                go((top[0], top[1], top[2] + 0.04))
                go(above)
        elif isinstance(step, TraverseGap):
            gap = mission.gap_named(step.gap_name)
            if gap is not None:
                c, n = gap.centre_w_m, (math.cos(gap.normal_rad), math.sin(gap.normal_rad))
                off = GAP_STANDOFF_M + gap.wall_thickness_m / 2.0
                go((c[0] - n[0] * off, c[1] - n[1] * off, c[2]))
                go((c[0] + n[0] * off, c[1] + n[1] * off, c[2]))
        elif isinstance(step, Land):
            go((here[0], here[1], 0.0))
    return np.array(pts, dtype=np.float64)


def path_segments(points: np.ndarray) -> np.ndarray:
    """(N, 3) points → (N − 1, 2, 3) float32 segments (at least one, so Viser has a shape)."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if len(p) < 2:
        p = np.vstack([p, p]) if len(p) else np.zeros((2, 3), dtype=np.float32)
    return np.stack([p[:-1], p[1:]], axis=1)
