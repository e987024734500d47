"""The world around the simulated vehicle: walls and gaps as geometry, and payloads to grasp.

Walls are oriented boxes (a centre, half extents and a yaw). The simulator reports every
contact of a propeller disc or the frame with them, and the smallest clearance it saw; it
does not bounce the vehicle off (a contact is a failed run, not a physics problem to solve).
Payloads rest on the floor until the gripper closes around them (sim_bridge/plant.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A solid oriented box: `centre_w_m`, `half_extents_m` along its own axes, rotated by `yaw_rad`."""

    name: str
    centre_w_m: Vec3
    half_extents_m: Vec3
    yaw_rad: float = 0.0

    def point_distance(self, x: float, y: float, z: float) -> float:
        """Distance from one point to the box (0 inside), in plain floats for the broad phase."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        rx, ry, rz = x - self.centre_w_m[0], y - self.centre_w_m[1], z - self.centre_w_m[2]
        hx, hy, hz = self.half_extents_m
        dx = max(abs(c * rx + s * ry) - hx, 0.0)
        dy = max(abs(-s * rx + c * ry) - hy, 0.0)
        dz = max(abs(rz) - hz, 0.0)
        return math.sqrt(dx * dx + dy * dy + dz * dz)

    def signed_distance(self, points_w: np.ndarray) -> np.ndarray:
        """Signed distance of each point (N, 3) to the box surface: negative inside."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        rel = points_w - np.asarray(self.centre_w_m)
        local = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]])
        q = np.abs(local) - np.asarray(self.half_extents_m)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(np.max(q, axis=1), 0.0)
        return outside + inside


def wall_with_gap(name: str, centre_w_m: Vec3, gap_width_m: float, normal_yaw_rad: float = 0.0,
                  thickness_m: float = 0.05, wall_width_m: float = 3.0, wall_height_m: float = 2.5,
                  gap_height_m: float | None = None) -> tuple[Obstacle, ...]:
    """A wall across the passage direction `normal_yaw_rad`, with a vertical slot of `gap_width_m`.

    `centre_w_m` is the centre of the gap. The wall stands on the floor; with `gap_height_m`
    the slot is closed above and below (a window), otherwise it runs floor to top.
    """
    cx, cy, cz = centre_w_m
    # The wall's own x axis is the passage direction; its y axis runs along the wall.
    along = (-math.sin(normal_yaw_rad), math.cos(normal_yaw_rad))
    side_width = (wall_width_m - gap_width_m) / 2.0
    offset = gap_width_m / 2.0 + side_width / 2.0
    half = (thickness_m / 2.0, side_width / 2.0, wall_height_m / 2.0)
    parts = [
        Obstacle(f"{name}.left", (cx + along[0] * offset, cy + along[1] * offset, wall_height_m / 2.0), half, normal_yaw_rad),
        Obstacle(f"{name}.right", (cx - along[0] * offset, cy - along[1] * offset, wall_height_m / 2.0), half, normal_yaw_rad),
    ]
    if gap_height_m is not None:
        bottom = cz - gap_height_m / 2.0
        top = cz + gap_height_m / 2.0
        if bottom > 0.0:
            parts.append(Obstacle(f"{name}.below", (cx, cy, bottom / 2.0), (thickness_m / 2.0, gap_width_m / 2.0, bottom / 2.0), normal_yaw_rad))
        if top < wall_height_m:
            parts.append(Obstacle(f"{name}.above", (cx, cy, (top + wall_height_m) / 2.0),
                                  (thickness_m / 2.0, gap_width_m / 2.0, (wall_height_m - top) / 2.0), normal_yaw_rad))
    return tuple(parts)


@dataclass(frozen=True, slots=True)
class PayloadSpec:
    """An object on the floor: base centre `position_w_m`, box `size_m`, and a mass the controller never sees."""

    name: str
    position_w_m: Vec3
    size_m: Vec3
    mass_kg: float

    def inertia_kgm2(self) -> np.ndarray:
        sx, sy, sz = self.size_m
        return self.mass_kg / 12.0 * np.diag([sy * sy + sz * sz, sx * sx + sz * sz, sx * sx + sy * sy])


@dataclass(frozen=True, slots=True)
class World:
    """Obstacles and payloads of one scenario."""

    obstacles: tuple[Obstacle, ...] = ()
    payloads: tuple[PayloadSpec, ...] = ()


@dataclass(slots=True)
class ContactLog:
    """What touched what, and how close things came. Filled by the plant."""

    contacts: list[tuple[float, str, str]] = field(default_factory=list)  # (time_s, obstacle, "prop"|"frame")
    min_clearance_m: float = math.inf
    in_contact: set[str] = field(default_factory=set)

    def record(self, time_s: float, obstacle: str, what: str, distance_m: float) -> None:
        """Count a contact once when it starts; keep the smallest clearance."""
        self.min_clearance_m = min(self.min_clearance_m, distance_m)
        key = f"{obstacle}/{what}"
        if distance_m <= 0.0:
            if key not in self.in_contact:
                self.in_contact.add(key)
                self.contacts.append((time_s, obstacle, what))
        else:
            self.in_contact.discard(key)
