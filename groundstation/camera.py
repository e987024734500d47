"""Where the 3D view's camera goes, per browser (pure): follow a vehicle, frame a mission, or free.

``follow_pose(target)`` keeps the camera behind and above the target at a fixed offset (the
view turns with nothing but the target's position, so it does not swing as the vehicle yaws).
``frame_pose(points, fov)`` backs off along the same direction until a sphere around every point
fits the vertical field of view. Both return (position, look_at) in world ENU metres.
"""

from __future__ import annotations

import math

import numpy as np

CAMERA_MODES = ("follow selected vehicle", "frame the mission", "free")
FOLLOW_OFFSET_W_M = (-1.9, -2.3, 1.4)  # behind-left and above, looking along +x like the start view
MIN_FRAME_RADIUS_M = 0.8


def follow_pose(target_w_m, offset_w_m=FOLLOW_OFFSET_W_M) -> tuple[tuple[float, ...], tuple[float, ...]]:
    t = np.asarray(target_w_m, dtype=float)
    return tuple((t + np.asarray(offset_w_m)).tolist()), tuple(t.tolist())


def frame_pose(points_w_m, fov_rad: float = math.radians(50.0),
               direction_w=FOLLOW_OFFSET_W_M) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A camera that sees every point: the bounding sphere's centre, from far enough along ``direction_w``."""
    p = np.asarray(points_w_m, dtype=float).reshape(-1, 3)
    if len(p) == 0:
        p = np.zeros((1, 3))
    lo, hi = p.min(axis=0), p.max(axis=0)
    centre = (lo + hi) / 2.0
    radius = max(MIN_FRAME_RADIUS_M, float(np.linalg.norm(hi - lo)) / 2.0)
    d = np.asarray(direction_w, dtype=float)
    d = d / np.linalg.norm(d)
    distance = radius / math.sin(max(0.1, fov_rad) / 2.0) * 1.1
    return tuple((centre + d * distance).tolist()), tuple(centre.tolist())
