"""Attitude: the desired attitude from a force and a heading, and the Euler-angle model.

ZYX Euler angles ζ = (φ, θ, ψ), R = R_z(ψ) R_y(θ) R_x(φ) rotates body vectors into the world
(world z up, body x forward, y left, z up). Body rates relate to Euler rates by ω = W(ζ) ζ̇
with

    W = [[1, 0, −sθ], [0, cφ, sφ cθ], [0, −sφ, cφ cθ]],

whose inverse is the paper's commented Q⁻¹. The rotational dynamics of eq. 7 in Euler
coordinates follow from J ω̇ + ω × Jω = τ^b (eq. 8) with ω = Wζ̇ and a premultiplication by Wᵀ:

    B(ζ) ζ̈ + C(ζ, ζ̇) ζ̇ = τ,   B = WᵀJW,   C = WᵀJẆ − WᵀS(JWζ̇)W,   τ = Wᵀ τ^b,

a Coriolis form in which Ḃ − 2C is skew-symmetric (DESIGN.md §6), as the adaptive law's
Lyapunov argument needs. 3×3 matrices are row-major 9-tuples of floats: these functions sit
on the 400 Hz path and avoid numpy.
"""

from __future__ import annotations

import math

from companion.messages import Vec3
from companion.quaternion import euler_to_quat, quat_to_euler, quat_to_matrix  # noqa: F401 - part of this module's API

Mat3 = tuple[float, float, float, float, float, float, float, float, float]

_TWO_PI = 2.0 * math.pi
#: |cos θ| never drops below this in W⁻¹ (θ = ±90° is the ZYX singularity).
COS_THETA_MIN = 0.05


def wrap_pi(angle: float) -> float:
    """Wrap an angle to [−π, π): the yaw error of eq. 13 must not see the ±π seam."""
    return (angle + math.pi) % _TWO_PI - math.pi


# --- quaternion, matrix and Euler conversions ------------------------------------------


def euler_to_matrix(phi: float, theta: float, psi: float) -> Mat3:
    """R = R_z(ψ) R_y(θ) R_x(φ), body → world."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
            sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
            -st, ct * sf, ct * cf)


# --- small matrix helpers (construction and tests; the hot path inlines them) ----------


def mat_mul(a: Mat3, b: Mat3) -> Mat3:
    """a · b for row-major 3×3 tuples."""
    return tuple(sum(a[3 * i + k] * b[3 * k + j] for k in range(3)) for i in range(3) for j in range(3))  # type: ignore[return-value]


def mat_t(a: Mat3) -> Mat3:
    """aᵀ."""
    return (a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8])


def mat_vec(a: Mat3, v: Vec3) -> Vec3:
    """a · v."""
    return (a[0] * v[0] + a[1] * v[1] + a[2] * v[2],
            a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
            a[6] * v[0] + a[7] * v[1] + a[8] * v[2])


def skew(v: Vec3) -> Mat3:
    """S(v), with S(v) u = v × u (the paper's S(·), §II-B)."""
    return (0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0)


# --- the Euler-angle model (eq. 7) -----------------------------------------------------


def euler_rate_matrix(phi: float, theta: float) -> Mat3:
    """W(ζ) with ω = W ζ̇ (ZYX)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return (1.0, 0.0, -st, 0.0, cf, sf * ct, 0.0, -sf, cf * ct)


def euler_rate_matrix_inv(phi: float, theta: float) -> Mat3:
    """W⁻¹ (the paper's commented Q⁻¹), ζ̇ = W⁻¹ ω; |cos θ| is kept ≥ COS_THETA_MIN."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    if abs(ct) < COS_THETA_MIN:
        ct = math.copysign(COS_THETA_MIN, ct)
    return (1.0, sf * st / ct, cf * st / ct, 0.0, cf, -sf, 0.0, sf / ct, cf / ct)


def euler_rate_matrix_dot(phi: float, theta: float, phi_dot: float, theta_dot: float) -> Mat3:
    """Ẇ = dW/dt along (φ̇, θ̇) (W does not depend on ψ)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return (0.0, 0.0, -ct * theta_dot,
            0.0, -sf * phi_dot, cf * ct * phi_dot - sf * st * theta_dot,
            0.0, -cf * phi_dot, -sf * ct * phi_dot - cf * st * theta_dot)


def euler_inertia(zeta: Vec3, inertia_diag: Vec3) -> Mat3:
    """B(ζ) = Wᵀ J W, the inertia in Euler coordinates (eq. 7)."""
    w = euler_rate_matrix(zeta[0], zeta[1])
    jw = (inertia_diag[0] * w[0], inertia_diag[0] * w[1], inertia_diag[0] * w[2],
          inertia_diag[1] * w[3], inertia_diag[1] * w[4], inertia_diag[1] * w[5],
          inertia_diag[2] * w[6], inertia_diag[2] * w[7], inertia_diag[2] * w[8])
    return mat_mul(mat_t(w), jw)


def euler_coriolis(zeta: Vec3, zeta_dot: Vec3, inertia_diag: Vec3) -> Mat3:
    """C(ζ, ζ̇) = WᵀJẆ − WᵀS(JWζ̇)W (eq. 7; DESIGN.md §6), so that Ḃ − 2C is skew."""
    w = euler_rate_matrix(zeta[0], zeta[1])
    wd = euler_rate_matrix_dot(zeta[0], zeta[1], zeta_dot[0], zeta_dot[1])
    j = (inertia_diag[0], 0.0, 0.0, 0.0, inertia_diag[1], 0.0, 0.0, 0.0, inertia_diag[2])
    omega = mat_vec(w, zeta_dot)
    h = (inertia_diag[0] * omega[0], inertia_diag[1] * omega[1], inertia_diag[2] * omega[2])
    wt = mat_t(w)
    first = mat_mul(wt, mat_mul(j, wd))
    second = mat_mul(wt, mat_mul(skew(h), w))
    return tuple(a - b for a, b in zip(first, second))  # type: ignore[return-value]


# --- desired attitude from the force (Lee 2010; the paper's commented text) -----------


def attitude_from_force(force_w: Vec3, yaw_rad: float, tilt_max_rad: float) -> tuple[Vec3, Vec3]:
    """ζ_d and z_b from the force f and ψ_d (the paper's §III-B closing text, Lee 2010).

    z_b = f/‖f‖, tilted back to `tilt_max_rad` from the vertical if f leans further (keeping
    its horizontal direction; a force with no horizontal part that points down gives a level
    z_b); y_tmp = (−sin ψ_d, cos ψ_d, 0); x_b = y_tmp × z_b / ‖y_tmp × z_b‖; y_b = z_b × x_b.
    R_d = [x_b y_b z_b], and ζ_d is its ZYX decomposition. x_b lies in the vertical plane of
    the heading, so the ZYX yaw of R_d is ψ_d exactly. Returns ((φ_d, θ_d, ψ_d), z_b).

    The collective thrust is left to the caller: the controllers use T = f · z_b of the
    *current* attitude (the least-squares realisation of f along the body z axis), which
    equals ‖f‖ once the attitude has converged.
    """
    fx, fy, fz = force_w
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm < 1e-9:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        zx, zy, zz = fx / norm, fy / norm, fz / norm
    cos_max = math.cos(tilt_max_rad)
    if zz < cos_max:
        horizontal = math.sqrt(zx * zx + zy * zy)
        if horizontal < 1e-9:
            zx, zy, zz = 0.0, 0.0, 1.0
        else:
            scale = math.sin(tilt_max_rad) / horizontal
            zx, zy, zz = zx * scale, zy * scale, cos_max
    s, c = math.sin(yaw_rad), math.cos(yaw_rad)
    # x_b = y_tmp × z_b with y_tmp = (−s, c, 0)
    xx, xy, xz = c * zz, s * zz, -s * zy - c * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    y_z = zx * xy - zy * xx  # z component of y_b = z_b × x_b
    xz = 1.0 if xz > 1.0 else (-1.0 if xz < -1.0 else xz)
    return (math.atan2(y_z, zz), -math.asin(xz), wrap_pi(yaw_rad)), (zx, zy, zz)
