"""The morphing quadrotor's model: parameters, and geometry and mass properties against fold angle.

Paper §II-B (Yeh, Xu, Han: "Design and Control of an Actively Morphing Quadrotor with
Vertically Foldable Arms") is the specification. The four arms fold *down* by the fold
angle α (0 = stretched, 70° = folded); a parallelogram keeps each motor base level, so
every thrust stays along body z. Folding pulls the rotors in (eq. 1), lowers them by
l_a·sin α and moves the centre of gravity (eq. 2); the inertia follows eqs. 3–5.

Frames (DESIGN.md §4): the centre frame {F_c} sits at the geometric centre of the central
body, x forward, y left, z up; the body frame {F_b} has the same axes with its origin at
the CoG. Arms are in an X: rotor 0 front-left, 1 rear-left, 2 rear-right, 3 front-right.

Every number that is not in the paper is an assumption, stated once in `deploy/vehicle.toml`
with its reason; the defaults below are the same values. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.config_file import TomlDocument, bind, load_toml_file

GRAVITY_M_S2 = 9.80665

#: Azimuth of each arm in the body frame (X layout), radians.
ROTOR_AZIMUTH_RAD = (math.radians(45.0), math.radians(135.0), math.radians(-135.0), math.radians(-45.0))
#: Spin of each rotor seen from above: +1 counter-clockwise, -1 clockwise (PX4 quad-X pattern).
#: A counter-clockwise rotor pushes the body clockwise: yaw torque −spin·(k_m/k_f)·thrust.
ROTOR_SPIN = (-1, +1, -1, +1)


@dataclass(frozen=True, slots=True)
class FrameGeometry:
    """Lengths of the frame (metres) and the fold range."""

    body_length_m: float = 0.122  # l_b, paper §IV-A
    arm_length_m: float = 0.09  # l_a, paper §IV-A
    motor_base_length_m: float = 0.04  # l_m, paper §IV-A
    fold_min_rad: float = 0.0  # paper §II-A: 0–70° folding range
    fold_max_rad: float = math.radians(70.0)
    prop_diameter_m: float = 0.14  # 41 cm / 32 cm overall widths minus the 27 / 18 cm sides (§IV-D)
    body_height_m: float = 0.045  # assumption: h_b of the body box (battery, Pi, servo stack)
    hinge_height_m: float = 0.0  # assumption: connection a at mid-height of the body box
    arm_width_m: float = 0.012  # assumption: box enclosing the two parallel links
    arm_height_m: float = 0.02  # assumption: vertical spacing of the two links
    motor_base_width_m: float = 0.025  # assumption
    motor_base_height_m: float = 0.012  # assumption
    motor_radius_m: float = 0.014  # assumption: r_r, a 22xx-class motor can
    motor_height_m: float = 0.025  # assumption: h_r
    gripper_reach_m: float = 0.012  # assumption: pads reach this far inward of joint b
    gripper_depth_m: float = 0.03  # assumption: pads reach this far below the motor base


@dataclass(frozen=True, slots=True)
class MassSplit:
    """Masses of the parts (kg); the paper gives only the 0.805 kg total (§IV-A)."""

    body_kg: float = 0.505  # assumption: body, battery, Raspberry Pi, servo, gear and racks
    arm_kg: float = 0.015  # assumption: one arm (two links), each
    motor_base_kg: float = 0.025  # assumption: one motor base with gripper pad, each
    rotor_kg: float = 0.035  # assumption: one motor with propeller, each


@dataclass(frozen=True, slots=True)
class Propulsion:
    """Rotors: thrust = k_f ω², drag torque = k_m ω² (DESIGN.md §5 assumptions)."""

    thrust_coeff_n_s2: float = 1.2e-6  # k_f, N/(rad/s)^2
    torque_to_thrust_m: float = 0.016  # k_m / k_f
    omega_max_rad_s: float = 2500.0
    omega_idle_rad_s: float = 150.0  # assumption: ESC idle when armed
    tau_up_s: float = 0.030  # first-order lag spinning up
    tau_down_s: float = 0.045  # spinning down is slower (no active braking)
    esc_refresh_hz: float = 400.0  # the ESCs take a new command this often (the shipped sketch: 400 Hz; Servo library: 50)


@dataclass(frozen=True, slots=True)
class FoldServo:
    """The central servo: α is proportional to the servo angle γ (paper §II-B)."""

    servo_max_rad: float = math.radians(50.0)  # the experiments' 0–50° command spans the fold (§IV-B)
    slew_rad_s: float = math.radians(60.0) / 0.15  # servo shaft speed, 0.15 s per 60° (datasheet class)


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Everything the model needs. Load from `deploy/vehicle.toml` with `load_vehicle_params`."""

    frame: FrameGeometry = field(default_factory=FrameGeometry)
    mass: MassSplit = field(default_factory=MassSplit)
    rotor: Propulsion = field(default_factory=Propulsion)
    servo: FoldServo = field(default_factory=FoldServo)

    @property
    def mass_kg(self) -> float:
        """Total mass, m_b + 4 (m_a + m_m + m_r) (denominator of eq. 2)."""
        m = self.mass
        return m.body_kg + 4.0 * (m.arm_kg + m.motor_base_kg + m.rotor_kg)


def load_vehicle_params(path: str) -> VehicleParams:
    """Load and check a vehicle TOML file; errors name file, line and key."""
    doc = load_toml_file(path)
    return vehicle_params_from_doc(doc)


def vehicle_params_from_doc(doc: TomlDocument) -> VehicleParams:
    """Bind a parsed TOML document onto VehicleParams and check it is physical."""
    params = bind(VehicleParams, doc.data, doc)
    checks = [
        ("frame.fold_max_deg", params.frame.fold_max_rad > params.frame.fold_min_rad, "must exceed fold_min_deg"),
        ("frame.fold_max_deg", params.frame.fold_max_rad < math.pi / 2, "must be below 90°"),
        ("rotor.omega_max_rad_s", params.rotor.omega_max_rad_s > params.rotor.omega_idle_rad_s, "must exceed omega_idle_rad_s"),
        ("servo.servo_max_deg", params.servo.servo_max_rad > 0.0, "must be positive"),
    ]
    for section in (params.frame, params.mass, params.rotor, params.servo):
        for name in section.__dataclass_fields__:
            value = getattr(section, name)
            if name not in ("fold_min_rad", "hinge_height_m") and value <= 0.0:
                section_name = {FrameGeometry: "frame", MassSplit: "mass", Propulsion: "rotor", FoldServo: "servo"}[type(section)]
                raise doc.error(doc.spelling(f"{section_name}.{name}"), f"must be positive, got {value}")
    for key, ok, message in checks:
        if not ok:
            raise doc.error(key, message)
    from companion.params import check_file_ranges  # here: params imports the control package, which imports this

    check_file_ranges(doc, params, "vehicle")
    return params


# --- fold and servo -------------------------------------------------------------------


def fold_from_servo(params: VehicleParams, servo_rad: float) -> float:
    """α = γ · α_max / γ_max: the fold angle is proportional to the servo angle (§II-B.1)."""
    return servo_rad * params.frame.fold_max_rad / params.servo.servo_max_rad


def servo_from_fold(params: VehicleParams, fold_rad: float) -> float:
    """Inverse of `fold_from_servo`."""
    return fold_rad * params.servo.servo_max_rad / params.frame.fold_max_rad


def fold_rate_max_rad_s(params: VehicleParams) -> float:
    """Fastest fold rate the servo allows."""
    return fold_from_servo(params, params.servo.slew_rad_s)


# --- lengths --------------------------------------------------------------------------


def tip_to_tip_m(params: VehicleParams, fold_rad: float) -> float:
    """Eq. 1: L = l_b + 2 l_a cos α + 2 l_m, the diagonal from motor base tip to tip."""
    f = params.frame
    return f.body_length_m + 2.0 * f.arm_length_m * math.cos(fold_rad) + 2.0 * f.motor_base_length_m


def frame_side_m(params: VehicleParams, fold_rad: float) -> float:
    """Distance between adjacent motor bases (the paper's "frame length"): L/√2 in an X frame."""
    return tip_to_tip_m(params, fold_rad) / math.sqrt(2.0)


def overall_width_m(params: VehicleParams, fold_rad: float) -> float:
    """Width across the propellers: the frame side plus one propeller diameter (§IV-D)."""
    return frame_side_m(params, fold_rad) + params.frame.prop_diameter_m


# --- parts and mass properties (eqs. 2–5) ---------------------------------------------


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def box_inertia(mass_kg: float, length_x_m: float, width_y_m: float, height_z_m: float) -> np.ndarray:
    """Inertia of a solid box about its centre, axes along its edges (eq. 3 pattern)."""
    lx2, wy2, hz2 = length_x_m**2, width_y_m**2, height_z_m**2
    return mass_kg / 12.0 * np.diag([wy2 + hz2, lx2 + hz2, lx2 + wy2])


def cylinder_inertia(mass_kg: float, radius_m: float, height_m: float) -> np.ndarray:
    """Inertia of a solid cylinder with its axis along z, about its centre (eq. 3, J_r).

    The paper prints the axial term as 6 h_r²; a cylinder's axial moment is m r²/2 =
    m/12 · 6 r², which is what is used here.
    """
    r2, h2 = radius_m**2, height_m**2
    return mass_kg / 12.0 * np.diag([3.0 * r2 + h2, 3.0 * r2 + h2, 6.0 * r2])


@dataclass(frozen=True, slots=True)
class Part:
    """One rigid part: its mass, its centre in {F_c}, its orientation and its shape."""

    name: str
    mass_kg: float
    centre_c_m: np.ndarray  # (3,)
    rotation_c: np.ndarray  # (3, 3) from the part's own axes to {F_c}
    shape: str  # "box" or "cylinder"
    size_m: tuple[float, float, float]  # box (x, y, z) edges; cylinder (radius, radius, height)

    def inertia_own_kgm2(self) -> np.ndarray:
        """Inertia about the part's centre, in {F_c} axes (eq. 4: R J R^T for the arms)."""
        if self.shape == "box":
            local = box_inertia(self.mass_kg, *self.size_m)
        else:
            local = cylinder_inertia(self.mass_kg, self.size_m[0], self.size_m[2])
        own: np.ndarray = self.rotation_c @ local @ self.rotation_c.T
        return own


def _joint_b_c_m(params: VehicleParams, fold_rad: float, arm: int) -> np.ndarray:
    """Connection b (arm to motor base) of arm `arm` in {F_c}."""
    f = params.frame
    radial = f.body_length_m / 2.0 + f.arm_length_m * math.cos(fold_rad)
    az = ROTOR_AZIMUTH_RAD[arm]
    return np.array([radial * math.cos(az), radial * math.sin(az), f.hinge_height_m - f.arm_length_m * math.sin(fold_rad)])


def parts(params: VehicleParams, fold_rad: float) -> list[Part]:
    """The vehicle as 13 solids (body box, 4 arm boxes, 4 motor-base boxes, 4 rotor cylinders).

    Arm i hinges at connection a (radius l_b/2, height `hinge_height_m`) and points down
    by α: its box is rotated by R_ai(α) = R_z(azimuth_i) R_y(α) (eq. 4). Motor bases stay
    level (the parallelogram) and extend l_m outward from connection b; the rotor sits
    on top of the motor base's outer end, so that the rotors span eq. 1's L.
    """
    f, m = params.frame, params.mass
    result = [Part("body", m.body_kg, np.zeros(3), np.eye(3), "box", (f.body_length_m, f.body_length_m, f.body_height_m))]
    for i, az in enumerate(ROTOR_AZIMUTH_RAD):
        rz = _rot_z(az)
        radial_dir = rz[:, 0]
        hinge = np.array([0.0, 0.0, f.hinge_height_m]) + radial_dir * (f.body_length_m / 2.0)
        arm_rot = rz @ _rot_y(fold_rad)
        arm_centre = hinge + arm_rot[:, 0] * (f.arm_length_m / 2.0)
        result.append(Part(f"arm{i}", m.arm_kg, arm_centre, arm_rot, "box", (f.arm_length_m, f.arm_width_m, f.arm_height_m)))
        joint_b = _joint_b_c_m(params, fold_rad, i)
        base_centre = joint_b + radial_dir * (f.motor_base_length_m / 2.0)
        result.append(Part(f"motor_base{i}", m.motor_base_kg, base_centre, rz, "box",
                           (f.motor_base_length_m, f.motor_base_width_m, f.motor_base_height_m)))
        rotor_centre = joint_b + radial_dir * f.motor_base_length_m + np.array([0.0, 0.0, (f.motor_base_height_m + f.motor_height_m) / 2.0])
        result.append(Part(f"rotor{i}", m.rotor_kg, rotor_centre, rz, "cylinder", (f.motor_radius_m, f.motor_radius_m, f.motor_height_m)))
    return result


@dataclass(frozen=True, slots=True)
class MassProperties:
    """Mass, CoG in {F_c} (eq. 2) and inertia about the CoG in body axes (eq. 5)."""

    mass_kg: float
    cog_c_m: np.ndarray  # (3,)
    inertia_kgm2: np.ndarray  # (3, 3)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def combine(items: list[tuple[float, np.ndarray, np.ndarray]]) -> MassProperties:
    """Combine (mass, centre, own inertia) triples: eq. 2 for the CoG, eq. 5 for J.

    J = Σ J_k − m_k S(r_k − r_CoG)², the parallel-axis theorem in the paper's form.
    """
    mass = sum(mk for mk, _, _ in items)
    cog = sum((mk * rk for mk, rk, _ in items), np.zeros(3)) / mass
    inertia = np.zeros((3, 3))
    for mk, rk, jk in items:
        s = _skew(rk - cog)
        inertia += jk - mk * (s @ s)
    return MassProperties(mass, cog, inertia)


def mass_properties(params: VehicleParams, fold_rad: float) -> MassProperties:
    """Mass properties of the bare vehicle at fold angle α (eqs. 2–5)."""
    return combine([(p.mass_kg, p.centre_c_m, p.inertia_own_kgm2()) for p in parts(params, fold_rad)])


# --- rotors and allocation ------------------------------------------------------------


def rotor_positions_c_m(params: VehicleParams, fold_rad: float) -> np.ndarray:
    """Propeller hubs in {F_c}, (4, 3): on the motor's top, l_m outward of connection b."""
    f = params.frame
    rows = []
    for i, az in enumerate(ROTOR_AZIMUTH_RAD):
        joint_b = _joint_b_c_m(params, fold_rad, i)
        rows.append(joint_b + np.array([math.cos(az), math.sin(az), 0.0]) * f.motor_base_length_m
                    + np.array([0.0, 0.0, f.motor_base_height_m / 2.0 + f.motor_height_m]))
    return np.array(rows)


def rotor_positions_b_m(params: VehicleParams, fold_rad: float) -> np.ndarray:
    """Propeller hubs relative to the CoG, body axes, (4, 3)."""
    rotors: np.ndarray = rotor_positions_c_m(params, fold_rad) - mass_properties(params, fold_rad).cog_c_m
    return rotors


def allocation_from_positions(rotor_b_m: np.ndarray, torque_to_thrust_m: float) -> np.ndarray:
    """(4, 4) matrix A with [T, τx, τy, τz] = A · [T_0..T_3] for thrusts along body z.

    τ = Σ r_i × (0, 0, T_i) gives τx = Σ y_i T_i, τy = −Σ x_i T_i; the yaw row is the
    rotors' drag torque −spin_i (k_m/k_f) T_i.
    """
    a = np.zeros((4, 4))
    for i in range(4):
        a[0, i] = 1.0
        a[1, i] = rotor_b_m[i, 1]
        a[2, i] = -rotor_b_m[i, 0]
        a[3, i] = -ROTOR_SPIN[i] * torque_to_thrust_m
    return a


def allocation_matrix(params: VehicleParams, fold_rad: float) -> np.ndarray:
    """The mixer's model at fold α: the roll/pitch arm shrinks as the arms fold."""
    return allocation_from_positions(rotor_positions_b_m(params, fold_rad), params.rotor.torque_to_thrust_m)


def hover_rotor_speed_rad_s(params: VehicleParams, total_mass_kg: float | None = None) -> float:
    """Rotor speed at which four equal thrusts carry the weight: ω = √(m g / 4 k_f)."""
    mass = params.mass_kg if total_mass_kg is None else total_mass_kg
    return math.sqrt(mass * GRAVITY_M_S2 / (4.0 * params.rotor.thrust_coeff_n_s2))


# --- points that can touch the world ----------------------------------------------------


def gripper_pads_c_m(params: VehicleParams, fold_rad: float) -> np.ndarray:
    """Inner faces of the four gripper pads in {F_c}, (4, 3), at mid-depth of the pads."""
    f = params.frame
    rows = []
    for i, az in enumerate(ROTOR_AZIMUTH_RAD):
        joint_b = _joint_b_c_m(params, fold_rad, i)
        rows.append(joint_b - np.array([math.cos(az), math.sin(az), 0.0]) * f.gripper_reach_m
                    - np.array([0.0, 0.0, f.motor_base_height_m / 2.0 + f.gripper_depth_m / 2.0]))
    return np.array(rows)


def _box_corners(centre: np.ndarray, rotation: np.ndarray, size: tuple[float, float, float]) -> np.ndarray:
    half = np.array(size) / 2.0
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    corners: np.ndarray = centre + (signs * half) @ rotation.T
    return corners


def frame_points_c_m(params: VehicleParams, fold_rad: float) -> np.ndarray:
    """Corners of every box of the frame (body, arms, motor bases, pads) in {F_c}, (N, 3).

    Used for ground contact and, with the propeller discs, for wall contact.
    """
    f = params.frame
    points = []
    for part in parts(params, fold_rad):
        if part.shape == "box":
            points.append(_box_corners(part.centre_c_m, part.rotation_c, part.size_m))
    for i, pad in enumerate(gripper_pads_c_m(params, fold_rad)):
        rz = _rot_z(ROTOR_AZIMUTH_RAD[i])
        points.append(_box_corners(pad, rz, (0.004, f.motor_base_width_m, f.gripper_depth_m)))
    return np.vstack(points)


def prop_disc_points_c_m(params: VehicleParams, fold_rad: float, samples: int = 16) -> np.ndarray:
    """Points on the four propeller rims (and hubs) in {F_c}, (4 (samples + 1), 3)."""
    radius = params.frame.prop_diameter_m / 2.0
    angles = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
    rim = np.column_stack([radius * np.cos(angles), radius * np.sin(angles), np.zeros(samples)])
    hubs = rotor_positions_c_m(params, fold_rad)
    return np.vstack([np.vstack([hub, hub + rim]) for hub in hubs])


# --- the ESC's view of a rotor speed ------------------------------------------------------


def throttle_from_speed(params: VehicleParams, omega_rad_s: float) -> float:
    """ESC throttle (0..1) for a rotor speed: linear, full throttle at ω_max.

    An assumption (a speed-controlled ESC, or a calibrated throttle curve); the Arduino maps
    0..1 to 1000..2000 µs (deploy/arduino/PROTOCOL.md) and the simulator maps it back.
    """
    return min(max(omega_rad_s / params.rotor.omega_max_rad_s, 0.0), 1.0)


def speed_from_throttle(params: VehicleParams, throttle: float) -> float:
    """Inverse of `throttle_from_speed`."""
    return min(max(throttle, 0.0), 1.0) * params.rotor.omega_max_rad_s
