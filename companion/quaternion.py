"""Unit quaternions (w, x, y, z) in plain floats: the one implementation the core shares.

Convention (DESIGN.md §4): q rotates body vectors into the world, R(a ⊗ b) = R(a) R(b); Euler
angles are ZYX, R = R_z(ψ) R_y(θ) R_x(φ). Plain floats, not numpy: these run every tick.
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product a ⊗ b: R(a ⊗ b) = R(a) R(b)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_normalize(q: Quat) -> Quat:
    n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] * n, q[1] * n, q[2] * n, q[3] * n)


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """R(q) v, as v + 2w (u × v) + 2 u × (u × v) with u the vector part."""
    qw, qx, qy, qz = q
    x, y, z = v
    cx, cy, cz = qy * z - qz * y, qz * x - qx * z, qx * y - qy * x
    return (x + 2.0 * (qw * cx + qy * cz - qz * cy),
            y + 2.0 * (qw * cy + qz * cx - qx * cz),
            z + 2.0 * (qw * cz + qx * cy - qy * cx))


def quat_to_matrix(q: Quat) -> tuple[float, ...]:
    """Rotation matrix (body → world) of a unit quaternion, row major as a 9-tuple."""
    w, x, y, z = q
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


def quat_from_rotation_vector(rx: float, ry: float, rz: float) -> Quat:
    """exp(½ r): the rotation by |r| about r/|r| (first order below 1e-12 rad)."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return (1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), rx * s, ry * s, rz * s)


def quat_to_euler(q: Quat) -> Vec3:
    """ZYX Euler angles (φ, θ, ψ) of a unit quaternion; θ in [−π/2, π/2], φ and ψ in [−π, π]."""
    w, x, y, z = q
    sin_theta = 2.0 * (w * y - x * z)
    sin_theta = 1.0 if sin_theta > 1.0 else (-1.0 if sin_theta < -1.0 else sin_theta)
    return (math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)),
            math.asin(sin_theta),
            math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z)))


def euler_to_quat(phi: float, theta: float, psi: float) -> Quat:
    """Unit quaternion of R_z(ψ) R_y(θ) R_x(φ), with w ≥ 0."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])
