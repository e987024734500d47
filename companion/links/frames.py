"""The one place where our frames meet MAVLink's (DESIGN.md §4), converted the way MAVROS does.

Inside the software the world frame w is ENU-like (x, y horizontal, z up) and the body frame b
is FLU (x forward, y left, z up); an attitude is the unit quaternion (w, x, y, z) that rotates
body vectors into the world, q_enu_flu. MAVLink's local frames are NED (x north, y east, z down)
and its body frame is FRD (x forward, y right, z down); its quaternions are q_ned_frd, FRD body
vectors into NED. Here "ENU" means our world frame w: its x axis is MAVLink's y axis (east) and
its y axis is MAVLink's x axis (north), whatever the lab's mocap calls them.

Both changes of frame are half turns, hence their own inverses:

- ENU ↔ NED: (x, y, z) ↦ (y, x, −z), the half turn about (1, 1, 0)/√2,
  ``Q_NED_ENU = (0, √½, √½, 0)`` (MAVROS's ``NED_ENU_Q``, rpy (π, 0, π/2));
- FLU ↔ FRD: (x, y, z) ↦ (x, −y, −z), the half turn about x,
  ``Q_FLU_FRD = (0, 1, 0, 0)`` (MAVROS's ``AIRCRAFT_BASELINK_Q``, rpy (π, 0, 0)).

An attitude changes as q_ned_frd = Q_NED_ENU ⊗ q_enu_flu ⊗ Q_FLU_FRD and back as
q_enu_flu = Q_ENU_NED ⊗ q_ned_frd ⊗ Q_FRD_FLU. Position and velocity are world vectors; body
rates, accelerations and forces are body vectors. Euler angles are ZYX (R = R_z(yaw) R_y(pitch)
R_x(roll)), as in MAVLink's ATTITUDE and VISION_POSITION_ESTIMATE: in NED/FRD, yaw is clockwise
from north and a positive pitch raises the nose.

Pure functions on tuples of floats (no numpy): they sit on the 100-200 Hz mocap path.
"""

from __future__ import annotations

import math

from companion.messages import Quat, Vec3
from companion.quaternion import euler_to_quat, quat_multiply, quat_to_euler  # noqa: F401 - quat_multiply is part of this API

SQRT1_2 = math.sqrt(0.5)

Q_NED_ENU: Quat = (0.0, SQRT1_2, SQRT1_2, 0.0)
"""Rotates ENU vectors into NED: the half turn about (1, 1, 0)/√2. Its inverse is ±itself."""
Q_FLU_FRD: Quat = (0.0, 1.0, 0.0, 0.0)
"""Rotates FRD vectors into FLU: the half turn about x. Its inverse is ±itself."""


# --- vectors -------------------------------------------------------------------------------


def enu_to_ned(v_enu: Vec3) -> Vec3:
    """A world vector (position in m, velocity in m/s, ...) from our ENU world into NED:
    (x, y, z) ↦ (y, x, −z)."""
    return (v_enu[1], v_enu[0], -v_enu[2])


def ned_to_enu(v_ned: Vec3) -> Vec3:
    """A world vector from MAVLink's NED into our ENU world: (x, y, z) ↦ (y, x, −z)."""
    return (v_ned[1], v_ned[0], -v_ned[2])


def flu_to_frd(v_flu: Vec3) -> Vec3:
    """A body vector (angular rate in rad/s, acceleration in m/s², ...) from our FLU body frame
    into FRD: (x, y, z) ↦ (x, −y, −z)."""
    return (v_flu[0], -v_flu[1], -v_flu[2])


def frd_to_flu(v_frd: Vec3) -> Vec3:
    """A body vector from MAVLink's FRD into our FLU body frame: (x, y, z) ↦ (x, −y, −z)."""
    return (v_frd[0], -v_frd[1], -v_frd[2])


# --- attitudes -----------------------------------------------------------------------------


def enu_flu_to_ned_frd(q_enu_flu: Quat) -> Quat:
    """Our attitude q_enu_flu (FLU body → ENU world) as MAVLink's q_ned_frd (FRD → NED).

    Q_NED_ENU ⊗ q ⊗ Q_FLU_FRD written out is −√½ (w + z, x + y, x − y, w − z); the sign is
    dropped (q and −q are the same rotation) so that a level vehicle facing east, (1, 0, 0, 0),
    maps to a quaternion with w > 0. The map is its own inverse.
    """
    w, x, y, z = q_enu_flu
    return (SQRT1_2 * (w + z), SQRT1_2 * (x + y), SQRT1_2 * (x - y), SQRT1_2 * (w - z))


def ned_frd_to_enu_flu(q_ned_frd: Quat) -> Quat:
    """MAVLink's attitude q_ned_frd (FRD body → NED) as ours, q_enu_flu (FLU body → ENU).

    Q_ENU_NED ⊗ q ⊗ Q_FRD_FLU; both constants are half turns, so this is the same map as
    ``enu_flu_to_ned_frd`` (which is its own inverse, exactly in real arithmetic).
    """
    return enu_flu_to_ned_frd(q_ned_frd)


# --- Euler angles --------------------------------------------------------------------------


#: ZYX Euler angles (roll, pitch, yaw) of a quaternion, frame-agnostic (companion/quaternion.py).
euler_zyx_from_quat = quat_to_euler
#: The quaternion (w ≥ 0) of R_z(yaw) R_y(pitch) R_x(roll), frame-agnostic (companion/quaternion.py).
quat_from_euler_zyx = euler_to_quat


def euler_ned_frd_from_attitude(q_enu_flu: Quat) -> Vec3:
    """MAVLink's (roll, pitch, yaw) in rad (FRD body relative to NED, ZYX, yaw clockwise from
    north) of our attitude q_enu_flu: what ATTITUDE carries."""
    return euler_zyx_from_quat(enu_flu_to_ned_frd(q_enu_flu))


def attitude_from_euler_ned_frd(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Our attitude q_enu_flu from MAVLink's ZYX (roll, pitch, yaw) in rad of FRD relative to
    NED: what VISION_POSITION_ESTIMATE carries."""
    return ned_frd_to_enu_flu(quat_from_euler_zyx(roll_rad, pitch_rad, yaw_rad))
