"""Geometry for the 3D view (pure): quaternions (w, x, y, z), the model's arm boxes, walls, boxes."""

from __future__ import annotations

import math

import numpy as np


def quat_z(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2.0), 0.0, 0.0, math.sin(angle / 2.0))


def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def arm_pose(joint_a, joint_b, azimuth: float):
    """Centre and orientation of an arm box from its two hinges: R = R_z(azimuth) R_y(α) (eq. 4)."""
    d = np.subtract(joint_b, joint_a)
    alpha = math.atan2(-d[2], math.hypot(d[0], d[1]))  # R_y(α) turns the arm's x axis down by α
    q = quat_mul(quat_z(azimuth), (math.cos(alpha / 2.0), 0.0, math.sin(alpha / 2.0), 0.0))
    return tuple((np.add(joint_a, joint_b) / 2.0).tolist()), q, float(np.linalg.norm(d))


def wall_panels(gap) -> list[tuple[tuple, tuple, float]]:
    """Boxes (centre, size, yaw) of a wall around a mission's gap: 1 m either side, floor to 2.5 m."""
    cx, cy, cz = gap.centre_w_m
    yaw = gap.normal_rad
    along = (-math.sin(yaw), math.cos(yaw))
    side, height = 1.0, 2.5
    off = gap.width_m / 2.0 + side / 2.0
    panels = [((cx + along[0] * off, cy + along[1] * off, height / 2.0), (gap.wall_thickness_m, side, height), yaw),
              ((cx - along[0] * off, cy - along[1] * off, height / 2.0), (gap.wall_thickness_m, side, height), yaw)]
    bottom, top = cz - gap.height_m / 2.0, cz + gap.height_m / 2.0
    if bottom > 0.01:
        panels.append(((cx, cy, bottom / 2.0), (gap.wall_thickness_m, gap.width_m, bottom), yaw))
    if top < height - 0.01:
        panels.append(((cx, cy, (top + height) / 2.0), (gap.wall_thickness_m, gap.width_m, height - top), yaw))
    return panels


def box_edges(lo, hi) -> np.ndarray:
    """The 12 edges of an axis-aligned box as (12, 2, 3) segments."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    c = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    pairs = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.array([[c[a], c[b]] for a, b in pairs], dtype=np.float32)
