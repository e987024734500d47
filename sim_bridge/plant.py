"""The simulated airframe: a 6-DoF rigid body whose shape, mass properties and rotors change as it folds.

State: CoG position and velocity in the world, attitude quaternion (body → world), body
rates, four rotor speeds, the servo angle γ (and with it the fold angle α), and any payload
held. One `step` advances `dt_s` with fixed-step RK4 on the rigid body; rotors, servo, noise
and contacts advance once per step (zero-order hold of the wrench over the step).

Morphing is modelled, not approximated away:
- the body frame sits at the CoG (paper §II-B); as α changes the CoG moves in {F_c} (eq. 2),
  so the centre frame (where mocap markers and the IMU are) moves relative to the CoG;
- J(α) (eqs. 3–5) changes continuously, and Euler's equation carries the reaction of the
  moving arms, d(Jω)/dt = J ω̇ + J̇ ω = τ − ω × Jω. The arms' own relative angular momentum
  cancels between opposite arms (they fold in mirror image), so J̇ω is the whole reaction;
- the rotors move in and down, so roll/pitch authority, rotor–rotor interaction and ground
  effect all follow α.

Pure and seeded: no I/O, no clock, no threads; the same seed gives the same trajectory bit for bit.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from mypy_extensions import mypyc_attr

from companion import vehicle as vm
from companion.fold_table import FoldTable
from companion.messages import ActuatorCommand
from companion.quaternion import quat_rotate, quat_to_matrix
from companion.vehicle import VehicleParams
from sim_bridge import aero
from sim_bridge.config import Mismatch, PlantConfig
from sim_bridge.noise import NormalStream, streams
from sim_bridge.world import ContactLog, PayloadSpec, World

_FOLD_GRID = 701  # mass-property table: 0.1° steps over 0–70°
_CONTACT_GRID = 71  # contact-geometry table: 1° steps
# A touchdown is a landing: the vehicle had risen at least this far off the floor. The legs moving
# with the fold (the servo taking its first command, a fold on the ground, the emulated sketch's
# servo pulses jittering by 0.6 µs) lift or drop a resting vehicle by fractions of a millimetre;
# that is not a touchdown (mq-sim stack --firmware printed one at 0.02-0.03 m/s many times a second
# while the vehicle sat on the floor).
TOUCHDOWN_MIN_RISE_M = 0.005
_GE_PER_ROTOR_BELOW_M = 0.5  # ground effect per rotor below this height, one evaluation above
_MAX_ACCEL_M_S2 = 40.0  # bound on the vehicle's acceleration (thrust/weight < 4): for contact-check skipping
_MAX_SKIP_S = 0.05
_EXACT_CLEARANCE_M = 0.06  # clearances below this are measured every step
# The rigid body's derivatives at one RK4 stage: v̇ (3), q̇ (4), ω̇ (3).
_Rates = tuple[float, float, float, float, float, float, float, float, float, float]
# The wrench over the step: f_b / m (body), f_w / m (world, with gravity), τ (body).
_Wrench = tuple[float, float, float, float, float, float, float, float, float]
# A diagonal J's terms in Euler's equations (see `_rates`).
_Diagonal = tuple[float, float, float, float, float, float, float, float, float]


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class PlantTruth:
    """The true state at `time_s`, as the simulator knows it (for sensors, metrics and plots)."""

    time_s: float
    position_w_m: tuple[float, float, float]  # centre frame {F_c} origin: what mocap sees
    velocity_w_m_s: tuple[float, float, float]  # of the centre frame
    attitude_wxyz: tuple[float, float, float, float]
    rate_b_rad_s: tuple[float, float, float]
    cog_w_m: tuple[float, float, float]
    rotor_speed_rad_s: tuple[float, float, float, float]
    rotor_thrust_n: tuple[float, float, float, float]
    fold_rad: float
    servo_rad: float
    mass_kg: float
    payload: str | None
    on_ground: bool

    def __init__(
        self, time_s: float, position_w_m: tuple[float, float, float], velocity_w_m_s: tuple[float, float, float],
        attitude_wxyz: tuple[float, float, float, float], rate_b_rad_s: tuple[float, float, float],
        cog_w_m: tuple[float, float, float], rotor_speed_rad_s: tuple[float, float, float, float],
        rotor_thrust_n: tuple[float, float, float, float], fold_rad: float, servo_rad: float, mass_kg: float,
        payload: str | None, on_ground: bool,
    ) -> None:
        object.__setattr__(self, "time_s", time_s)
        object.__setattr__(self, "position_w_m", position_w_m)
        object.__setattr__(self, "velocity_w_m_s", velocity_w_m_s)
        object.__setattr__(self, "attitude_wxyz", attitude_wxyz)
        object.__setattr__(self, "rate_b_rad_s", rate_b_rad_s)
        object.__setattr__(self, "cog_w_m", cog_w_m)
        object.__setattr__(self, "rotor_speed_rad_s", rotor_speed_rad_s)
        object.__setattr__(self, "rotor_thrust_n", rotor_thrust_n)
        object.__setattr__(self, "fold_rad", fold_rad)
        object.__setattr__(self, "servo_rad", servo_rad)
        object.__setattr__(self, "mass_kg", mass_kg)
        object.__setattr__(self, "payload", payload)
        object.__setattr__(self, "on_ground", on_ground)


def _inv3(m: list[float]) -> list[float]:
    a, b, c, d, e, f, g, h, i = m
    co00, co01, co02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co00 + b * co01 + c * co02
    inv = 1.0 / det
    return [co00 * inv, (c * h - b * i) * inv, (b * f - c * e) * inv,
            co01 * inv, (a * i - c * g) * inv, (c * d - a * f) * inv,
            co02 * inv, (b * g - a * h) * inv, (a * e - b * d) * inv]


def _rates(qw: float, qx: float, qy: float, qz: float, wx: float, wy: float, wz: float, wrench: _Wrench,
           diagonal: _Diagonal | None, j: list[float], ji: list[float], jd: list[float] | None) -> _Rates:
    """The rigid body's derivatives at one RK4 stage (`Plant._integrate`): v̇ = R f_b / m + f_w / m,
    q̇ = ½ q ⊗ (0, ω), ω̇ = J⁻¹ (τ − ω × Jω − J̇ ω); per axis when J is diagonal (`diagonal`:
    J_yy − J_zz, J_zz − J_xx, J_xx − J_yy, J̇'s diagonal, 1 / J's diagonal), else with the full
    J (`j`), J⁻¹ (`ji`) and J̇ (`jd`, None while the arms are still), all row major."""
    fxm, fym, fzm, gxm, gym, gzm, tx, ty, tz = wrench
    ax = (1.0 - 2.0 * (qy * qy + qz * qz)) * fxm + 2.0 * (qx * qy - qw * qz) * fym + 2.0 * (qx * qz + qw * qy) * fzm + gxm
    ay = 2.0 * (qx * qy + qw * qz) * fxm + (1.0 - 2.0 * (qx * qx + qz * qz)) * fym + 2.0 * (qy * qz - qw * qx) * fzm + gym
    az = 2.0 * (qx * qz - qw * qy) * fxm + 2.0 * (qy * qz + qw * qx) * fym + (1.0 - 2.0 * (qx * qx + qy * qy)) * fzm + gzm
    dqw = -0.5 * (qx * wx + qy * wy + qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    if diagonal is not None:
        dyz, dzx, dxy, jdx, jdy, jdz, ix, iy, iz = diagonal
        return (ax, ay, az, dqw, dqx, dqy, dqz,
                (tx + dyz * wy * wz - jdx * wx) * ix, (ty + dzx * wz * wx - jdy * wy) * iy, (tz + dxy * wx * wy - jdz * wz) * iz)
    j0, j1, j2, j3, j4, j5, j6, j7, j8 = j
    hx = j0 * wx + j1 * wy + j2 * wz
    hy = j3 * wx + j4 * wy + j5 * wz
    hz = j6 * wx + j7 * wy + j8 * wz
    cx = tx - (wy * hz - wz * hy)
    cy = ty - (wz * hx - wx * hz)
    cz = tz - (wx * hy - wy * hx)
    if jd is not None:
        cx -= jd[0] * wx + jd[1] * wy + jd[2] * wz
        cy -= jd[3] * wx + jd[4] * wy + jd[5] * wz
        cz -= jd[6] * wx + jd[7] * wy + jd[8] * wz
    return (ax, ay, az, dqw, dqx, dqy, dqz,
            ji[0] * cx + ji[1] * cy + ji[2] * cz, ji[3] * cx + ji[4] * cy + ji[5] * cz, ji[6] * cx + ji[7] * cy + ji[8] * cz)


@functools.lru_cache(maxsize=16)
def _mass_table(params: VehicleParams, mismatch: Mismatch) -> FoldTable:
    """CoG (3), inertia (9, row major) and rotor hubs in {F_c} (12) in one row per node of the fold
    grid (eqs. 2–5), with the airframe's mismatch.

    Cached: the same airframe in the next run (a test suite flies hundreds) costs nothing.
    A plant reads it with `at` (no shared cache), and never writes into it.
    """
    cog, inertia, rotors = [], [], []
    for a in np.linspace(params.frame.fold_min_rad, params.frame.fold_max_rad, _FOLD_GRID):
        props = vm.mass_properties(params, float(a))
        cog.append([float(x) for x in props.cog_c_m + np.asarray(mismatch.cog_offset_c_m)])
        inertia.append([float(x) for x in (props.inertia_kgm2 * mismatch.mass_scale * mismatch.inertia_scale).ravel()])
        rotors.append([float(x) for x in vm.rotor_positions_c_m(params, float(a)).ravel()])
    frame = params.frame
    return FoldTable(frame.fold_min_rad, frame.fold_max_rad, [c + j + r for c, j, r in zip(cog, inertia, rotors)])


@functools.lru_cache(maxsize=16)
def _contact_points(params: VehicleParams) -> list[tuple[np.ndarray, np.ndarray]]:
    """Frame corners and propeller rims in {F_c} on the contact grid (cached, never written)."""
    frame = params.frame
    return [(np.asarray(vm.frame_points_c_m(params, a)), np.asarray(vm.prop_disc_points_c_m(params, a)))
            for a in np.linspace(frame.fold_min_rad, frame.fold_max_rad, _CONTACT_GRID)]


@functools.lru_cache(maxsize=16)
def _gripper_pads(params: VehicleParams) -> list[np.ndarray]:
    """The gripper pads' inner faces in {F_c} on the contact grid (cached, never written)."""
    frame = params.frame
    return [np.asarray(vm.gripper_pads_c_m(params, a)) for a in np.linspace(frame.fold_min_rad, frame.fold_max_rad, _CONTACT_GRID)]


@mypyc_attr(serializable=True)
class Plant:
    """The simulated vehicle. Drive it with `step(command)`; read it with `truth()`."""

    def __init__(self, params: VehicleParams, config: PlantConfig = PlantConfig(), world: World = World(),
                 position_w_m: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw_rad: float = 0.0,
                 fold_rad: float = 0.0, on_ground: bool | None = None, rotor_speed_rad_s: float = 0.0) -> None:
        self.params = params
        self.config = config
        self.world = world
        self.dt_s = config.dt_s
        mm = config.mismatch
        frame = params.frame
        self._fold_max = frame.fold_max_rad
        self._kf = params.rotor.thrust_coeff_n_s2 * mm.thrust_scale
        self._km = self._kf * params.rotor.torque_to_thrust_m
        self._vehicle_mass = params.mass_kg * mm.mass_scale
        self._table = _mass_table(params, config.mismatch)
        self._contact_points = _contact_points(params)
        self._contact_stacked = [np.vstack([pp, fp]) for fp, pp in self._contact_points]
        self._n_prop_points = len(self._contact_points[0][1])
        # No point of the vehicle is farther than this from the centre frame origin.
        self._reach = max(float(np.max(np.linalg.norm(np.vstack(pts), axis=1))) for pts in self._contact_points) + 0.01
        # No frame point is farther than this from the CoG: above it the floor cannot be touched.
        self._ground_reach = max(float(np.max(np.linalg.norm(fp, axis=1))) for fp, _ in self._contact_points) + 0.05
        self._pads = _gripper_pads(params)
        self._rotor_radius = frame.prop_diameter_m / 2.0
        self._noise = streams(config.seed, ("turbulence", "wind", "mocap", "imu", "misc", "esc", "loop"))
        spread = config.aero.interaction_spread
        misc = self._noise["misc"]
        self._rotor_severity = [1.0 + spread * (2.0 * misc.uniform() - 1.0) for _ in range(4)]
        self._turb = [0.0, 0.0, 0.0, 0.0]
        self._severity_key: tuple[float, float] | None = None
        self._severity = 0.0
        self._turb_a, self._turb_b = aero.gauss_markov_coefficients(self.dt_s, config.aero.interaction_corner_hz)
        self._gust = [0.0, 0.0, 0.0]
        self._gust_a, self._gust_b = aero.gauss_markov_coefficients(self.dt_s, config.aero.wind_gust_corner_hz)
        self._lag_up = 1.0 - math.exp(-self.dt_s / (params.rotor.tau_up_s * mm.motor_tau_scale))
        self._lag_down = 1.0 - math.exp(-self.dt_s / (params.rotor.tau_down_s * mm.motor_tau_scale))
        self._slew_step = params.servo.slew_rad_s * mm.servo_speed_scale * self.dt_s

        self.steps = 0
        self.time_s = 0.0
        self.command: ActuatorCommand | None = None  # what the last step was driven with (after the ESCs)
        self._servo = vm.servo_from_fold(params, fold_rad)
        self._fold = fold_rad
        self._omega = [rotor_speed_rad_s] * 4  # nonzero: start from a hover snapshot
        self._thrust = [0.0, 0.0, 0.0, 0.0]
        self._payload: PayloadSpec | None = None
        self._payload_c: tuple[float, float, float] = (0.0, 0.0, 0.0)  # payload centre in {F_c}
        self._released: dict[str, list[float]] = {}  # name → [x, y, z, vz] of dropped payloads
        self._lost: set[str] = set()  # slipped out of the closed gripper: not taken again until it opens
        self._lost_fold = 0.0
        self.contacts = ContactLog()
        self._next_payload_check = 0
        self._next_obstacle_check = 0
        obstacles = world.obstacles
        self._obstacle_arrays = (np.array([o.centre_w_m for o in obstacles]).reshape(-1, 3),
                                 np.array([o.half_extents_m for o in obstacles]).reshape(-1, 3),
                                 np.array([math.cos(o.yaw_rad) for o in obstacles]),
                                 np.array([math.sin(o.yaw_rad) for o in obstacles]))
        self.touchdowns: list[tuple[float, float]] = []  # (time_s, downward speed m/s) at each touchdown
        self._rise_m = 0.0  # the highest the lowest frame point has been above the floor since it left it
        # Hardware faults (sim_bridge/faults.py sets them): a stalled fold servo holds its angle
        # whatever it is commanded; a weak rotor (a damaged propeller) makes only this fraction
        # of its thrust and of its drag torque at a given speed.
        self.servo_stalled = False
        self.rotor_thrust_scale: tuple[float, float, float, float] | None = None
        # A force on the CoG (world frame, N) added to the wrench of every step; None: none. The
        # loop-margin tool (sim_bridge/margins.py) injects through it where tilt becomes force.
        self.external_force_w_n: tuple[float, float, float] | None = None
        self.events: list[tuple[float, str]] = []
        half_yaw = 0.5 * yaw_rad
        self._q = (math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw))
        self._w = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._jdot: list[float] | None = None  # J̇ (row major) while the arms move
        self._cog_rate = (0.0, 0.0, 0.0)
        self._update_mass_properties()
        cog = self._cog
        # Place the vehicle so that its centre frame is at `position_w_m` (then settle on the floor).
        self._p = [position_w_m[0] + cog[0], position_w_m[1] + cog[1], position_w_m[2] + cog[2]]
        self.on_ground = False
        if config.ground and (on_ground if on_ground is not None else position_w_m[2] <= 0.3):
            self._resolve_ground(force_rest=True)
        self._v_c = self.centre_velocity()
        self._accel_c = [0.0, 0.0, 0.0]

    # --- mass properties ----------------------------------------------------------------

    def _update_mass_properties(self) -> None:
        """Mass, CoG, inertia and rotor lever arms at the current fold, with any payload held."""
        fold = self._fold
        row = self._table.at(fold)  # one interpolation for all 24 numbers
        cog, inertia, hubs = row[0:3], row[3:12], row[12:24]
        mass = self._vehicle_mass
        if self._payload is not None:
            total = vm.combine([
                (mass, np.asarray(cog), np.asarray(inertia).reshape(3, 3)),
                (self._payload.mass_kg, np.asarray(self._payload_c), self._payload.inertia_kgm2()),
            ])
            mass, cog, inertia = total.mass_kg, [float(x) for x in total.cog_c_m], [float(x) for x in total.inertia_kgm2.ravel()]
        self._mass = mass
        self._cog = (cog[0], cog[1], cog[2])  # a tuple, as companion/quaternion.py's functions take it
        self._inertia = inertia
        self._inertia_inv = _inv3(inertia)
        off = max(abs(inertia[1]), abs(inertia[2]), abs(inertia[3]), abs(inertia[5]), abs(inertia[6]), abs(inertia[7]))
        self._inertia_diagonal = off <= 1e-12 * max(inertia[0], inertia[4], inertia[8])
        self._rotor_c = hubs
        self._rotor_b = [hubs[k] - cog[k % 3] for k in range(12)]
        # Rotor-disc tip gap to the neighbours: adjacent hubs are one frame side apart.
        side = math.hypot(hubs[0] - hubs[3], hubs[1] - hubs[4])
        self._side_m = side
        self._tip_gap = side - 2.0 * self._rotor_radius

    # --- reading the state ----------------------------------------------------------------

    def noise(self, name: str) -> NormalStream:
        """One of the plant's seeded streams ("mocap", "imu", …) for the sensors that go with it."""
        return self._noise[name]

    @property
    def fold_rad(self) -> float:
        return self._fold

    @property
    def mass_kg(self) -> float:
        return self._mass

    @property
    def vehicle_mass_kg(self) -> float:
        """The airframe's true mass without payload (nominal times `Mismatch.mass_scale`)."""
        return self._vehicle_mass

    @property
    def cog_c_m(self) -> tuple[float, float, float]:
        return (self._cog[0], self._cog[1], self._cog[2])

    @property
    def inertia_kgm2(self) -> np.ndarray:
        return np.asarray(self._inertia).reshape(3, 3)

    @property
    def payload(self) -> PayloadSpec | None:
        return self._payload

    def rotation(self) -> np.ndarray:
        return np.array(quat_to_matrix(self._q)).reshape(3, 3)

    def centre_position(self) -> tuple[float, float, float]:
        """The centre frame origin in the world: p_c = p_CoG − R r_CoG."""
        r = quat_rotate(self._q, self._cog)
        return (self._p[0] - r[0], self._p[1] - r[1], self._p[2] - r[2])

    def centre_velocity(self) -> tuple[float, float, float]:
        """Velocity of the centre frame origin: v_CoG − R (ω × r_CoG + ṙ_CoG).

        ṙ_CoG is the CoG's drift in {F_c} while the arms fold (over the last step).
        """
        wx, wy, wz = self._w
        cx, cy, cz = self._cog
        dx, dy, dz = self._cog_rate
        r = quat_rotate(self._q, (wy * cz - wz * cy + dx, wz * cx - wx * cz + dy, wx * cy - wy * cx + dz))
        return (self._v[0] - r[0], self._v[1] - r[1], self._v[2] - r[2])

    @property
    def attitude_wxyz(self) -> tuple[float, float, float, float]:
        return (self._q[0], self._q[1], self._q[2], self._q[3])

    @property
    def rate_b_rad_s(self) -> tuple[float, float, float]:
        return (self._w[0], self._w[1], self._w[2])

    def specific_force_b(self) -> tuple[float, float, float]:
        """What an accelerometer at the centre frame origin reads: Rᵀ (a_c + g e_z)."""
        a = self._accel_c
        qw, qx, qy, qz = self._q
        return quat_rotate((qw, -qx, -qy, -qz), (a[0], a[1], a[2] + vm.GRAVITY_M_S2))  # Rᵀ v: the conjugate

    def truth(self) -> PlantTruth:
        p = self.centre_position()
        v = self._v_c
        return PlantTruth(
            time_s=self.time_s, position_w_m=p, velocity_w_m_s=v,
            attitude_wxyz=(self._q[0], self._q[1], self._q[2], self._q[3]),
            rate_b_rad_s=(self._w[0], self._w[1], self._w[2]),
            cog_w_m=(self._p[0], self._p[1], self._p[2]),
            rotor_speed_rad_s=(self._omega[0], self._omega[1], self._omega[2], self._omega[3]),
            rotor_thrust_n=(self._thrust[0], self._thrust[1], self._thrust[2], self._thrust[3]),
            fold_rad=self._fold, servo_rad=self._servo, mass_kg=self._mass,
            payload=self._payload.name if self._payload else None, on_ground=self.on_ground)

    def payload_positions(self) -> dict[str, tuple[float, float, float]]:
        """Where every payload's base centre is now (held, dropped, or where it was placed)."""
        result = {spec.name: spec.position_w_m for spec in self.world.payloads}
        for name, (x, y, z, _) in self._released.items():
            result[name] = (x, y, z)
        if self._payload is not None:
            centre = np.asarray(self.centre_position()) + self.rotation() @ np.asarray(self._payload_c)
            result[self._payload.name] = (float(centre[0]), float(centre[1]), float(centre[2] - self._payload.size_m[2] / 2.0))
        return result

    @property
    def servo_rad(self) -> float:
        """The fold servo's true angle γ (what its potentiometer reads)."""
        return self._servo

    @property
    def rotor_speeds_rad_s(self) -> tuple[float, float, float, float]:
        return (self._omega[0], self._omega[1], self._omega[2], self._omega[3])

    def rotor_shaft_power_w(self) -> float:
        """Σ τ_i ω_i = k_m Σ ω_i³: the power the four rotors take from their motors (the battery's load)."""
        w0, w1, w2, w3 = self._omega
        weak = self.rotor_thrust_scale
        if weak is None:
            return self._km * (w0 * w0 * w0 + w1 * w1 * w1 + w2 * w2 * w2 + w3 * w3 * w3)
        return self._km * (weak[0] * w0 * w0 * w0 + weak[1] * w1 * w1 * w1 + weak[2] * w2 * w2 * w2 + weak[3] * w3 * w3 * w3)

    # --- what the simulator may be told from outside -----------------------------------

    def drop_payload(self) -> bool:
        """The held payload slips out of the gripper now (a fault); False if nothing is held.

        The closed pads still surround where it was, so it is not taken again until the
        gripper opens and closes on it anew.
        """
        if self._payload is None:
            return False
        name = self._payload.name
        self._detach()
        self._lost.add(name)
        self._lost_fold = self._fold
        self._next_payload_check = self.steps  # it falls from the next step on
        self.events[-1] = (self.time_s, f"dropped {name}")
        return True

    def set_state(self, position_w_m: Sequence[float] | None = None, velocity_w_m_s: Sequence[float] | None = None,
                  attitude_wxyz: Sequence[float] | None = None, rate_b_rad_s: Sequence[float] | None = None) -> None:
        """Overwrite parts of the rigid-body state (CoG position), e.g. for physics tests."""
        if position_w_m is not None:
            self._p = [float(x) for x in position_w_m]
        if velocity_w_m_s is not None:
            self._v = [float(x) for x in velocity_w_m_s]
        if attitude_wxyz is not None:
            qw, qx, qy, qz = (float(x) for x in attitude_wxyz)
            n = math.sqrt(sum(x * x for x in attitude_wxyz))
            self._q = (qw / n, qx / n, qy / n, qz / n)
        if rate_b_rad_s is not None:
            self._w = [float(x) for x in rate_b_rad_s]
        self.on_ground = False
        self._v_c = self.centre_velocity()

    # --- stepping ----------------------------------------------------------------------

    def step(self, command: ActuatorCommand) -> None:
        """Advance one fixed step `dt_s` under `command` (held for the step)."""
        self.command = command
        dt = self.dt_s
        cfg = self.config
        ae = cfg.aero
        rotor = self.params.rotor

        # Fold servo: slew-limited toward the command; α follows γ (§II-B.1).
        target = min(max(command.fold_servo_rad, 0.0), self.params.servo.servo_max_rad)
        servo = self._servo
        if servo != target and not self.servo_stalled:
            delta = target - servo
            step = self._slew_step
            servo = target if -step <= delta <= step else servo + (step if delta > 0.0 else -step)
            self._servo = servo
            old_inertia, old_cog = self._inertia, self._cog
            self._fold = servo * self._fold_max / self.params.servo.servo_max_rad
            self._update_mass_properties()
            self._jdot = [(b - a) / dt for a, b in zip(old_inertia, self._inertia)]
            self._cog_rate = ((self._cog[0] - old_cog[0]) / dt, (self._cog[1] - old_cog[1]) / dt, (self._cog[2] - old_cog[2]) / dt)
        elif self._jdot is not None:
            self._jdot = None
            self._cog_rate = (0.0, 0.0, 0.0)

        # Rotors: first-order lag with different time constants up and down, saturated.
        omega = self._omega
        if command.armed:
            idle, top = rotor.omega_idle_rad_s, rotor.omega_max_rad_s
            cmds = [min(max(c, idle), top) for c in command.rotor_speed_rad_s]
        else:
            cmds = [0.0, 0.0, 0.0, 0.0]
        lag_up, lag_down = self._lag_up, self._lag_down
        for i in range(4):
            d = cmds[i] - omega[i]
            omega[i] += d * (lag_up if d > 0.0 else lag_down)

        qw, qx, qy, qz = self._q
        # Third row of R (body → world): the world height of body-frame offsets.
        r20, r21, r22 = 2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)

        # Thrust of each rotor with the effects the controller does not model.
        kf = self._kf
        thrust = self._thrust
        rb = self._rotor_b
        gap = self._tip_gap
        if ae.interaction:
            if self._severity_key != (gap, ae.interaction_decay_diameters):
                self._severity_key = (gap, ae.interaction_decay_diameters)
                self._severity = aero.interaction_severity(gap, 2.0 * self._rotor_radius, ae.interaction_decay_diameters)
            severity = self._severity
            loss = ae.interaction_loss_at_contact * severity
            turb_rms = ae.interaction_turbulence_at_contact * severity
            ta, tb = self._turb_a, self._turb_b
            turbulence = self._noise["turbulence"]
            turb = self._turb
        ground_z = None
        ge_all = 1.0
        if ae.ground_effect and cfg.ground:
            ground_z = self._p[2]
            body_distance = math.hypot(rb[0], rb[1])
            if ground_z - self._reach > _GE_PER_ROTOR_BELOW_M:
                # All rotors high: their heights differ by millimetres, one evaluation serves
                # all four (relative error < 1e-4 above 0.5 m).
                ge_all = aero.ground_effect_multirotor(ground_z + r22 * rb[2], self._rotor_radius,
                                                       self._side_m, body_distance, ae.ground_body_coefficient)
                ground_z = None
        for i in range(4):
            t = kf * omega[i] * omega[i]
            if ae.interaction:
                s = self._rotor_severity[i]
                turb[i] = ta * turb[i] + tb * turbulence.next()
                t *= (1.0 - loss * s) * (1.0 + turb_rms * s * turb[i])
            if ground_z is not None:
                height = ground_z + r20 * rb[3 * i] + r21 * rb[3 * i + 1] + r22 * rb[3 * i + 2]
                t *= aero.ground_effect_multirotor(height, self._rotor_radius, self._side_m, body_distance, ae.ground_body_coefficient)
            thrust[i] = t * ge_all
        if self.rotor_thrust_scale is not None:
            for i in range(4):
                thrust[i] *= self.rotor_thrust_scale[i]

        # Body-frame wrench about the CoG.
        fx = fy = 0.0
        fz = thrust[0] + thrust[1] + thrust[2] + thrust[3]
        tx = rb[1] * thrust[0] + rb[4] * thrust[1] + rb[7] * thrust[2] + rb[10] * thrust[3]
        ty = -(rb[0] * thrust[0] + rb[3] * thrust[1] + rb[6] * thrust[2] + rb[9] * thrust[3])
        km = self._km
        weak = self.rotor_thrust_scale
        if weak is None:
            tz = km * (omega[0] * omega[0] - omega[1] * omega[1] + omega[2] * omega[2] - omega[3] * omega[3])
        else:  # a damaged propeller loses drag torque with its thrust
            tz = km * (weak[0] * omega[0] * omega[0] - weak[1] * omega[1] * omega[1]
                       + weak[2] * omega[2] * omega[2] - weak[3] * omega[3] * omega[3])

        # Air-relative velocity (world), with wind.
        vx, vy, vz = self._v
        wind_x, wind_y, wind_z = ae.wind_mean_w_m_s
        if ae.wind_gust_std_m_s > 0.0:
            g = self._gust
            wind = self._noise["wind"]
            for k in range(3):
                g[k] = self._gust_a * g[k] + self._gust_b * wind.next()
            sg = ae.wind_gust_std_m_s
            wind_x += sg * g[0]
            wind_y += sg * g[1]
            wind_z += sg * g[2]
        ax, ay, az = vx - wind_x, vy - wind_y, vz - wind_z
        fwx = fwy = fwz = 0.0
        if ae.body_drag_area_m2 > 0.0:
            speed = math.sqrt(ax * ax + ay * ay + az * az)
            drag = -0.5 * ae.air_density_kg_m3 * ae.body_drag_area_m2 * speed
            fwx, fwy, fwz = drag * ax, drag * ay, drag * az
        if ae.rotor_drag:
            # Rotor (blade-flapping / induced) drag: F_i = −k_d ω_i v_⊥ in the rotor plane
            # (Kai, Allibert, Hua & Hamel 2017; Faessler, Franchi & Scaramuzza 2018, RA-L).
            # Body-frame air velocity: Rᵀ v_air.
            r00, r01 = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz)
            r10, r11 = 2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz)
            bx = r00 * ax + r10 * ay + r20 * az
            by = r01 * ax + r11 * ay + r21 * az
            kd = ae.rotor_drag_coeff_n_per_rad_m
            w0, w1, w2, w3 = omega
            wsum = w0 + w1 + w2 + w3
            fx -= kd * wsum * bx
            fy -= kd * wsum * by
            # τ = Σ r_i × F_i with F_i = −k_d ω_i (bx, by, 0): only Σ ω_i r_i is needed.
            mx = w0 * rb[0] + w1 * rb[3] + w2 * rb[6] + w3 * rb[9]
            my = w0 * rb[1] + w1 * rb[4] + w2 * rb[7] + w3 * rb[10]
            mz = w0 * rb[2] + w1 * rb[5] + w2 * rb[8] + w3 * rb[11]
            tx += kd * mz * by
            ty -= kd * mz * bx
            tz -= kd * (mx * by - my * bx)

        ext = self.external_force_w_n
        if ext is not None:
            fwx, fwy, fwz = fwx + ext[0], fwy + ext[1], fwz + ext[2]
        self._integrate(fx, fy, fz, fwx, fwy, fwz - self._mass * vm.GRAVITY_M_S2, tx, ty, tz)
        self.steps += 1
        self.time_s = self.steps * dt  # k·dt, never a running sum: no drift over long runs

        if cfg.ground and self._p[2] < self._ground_reach:
            self._resolve_ground()
        else:
            self.on_ground = False
        if self.world.payloads and (self.steps >= self._next_payload_check or self._jdot is not None):
            self._update_payloads()
        if self.world.obstacles and self.steps >= self._next_obstacle_check:
            self._check_obstacles()

        # The centre frame's acceleration for the IMU, by a finite difference over the step
        # (it includes the floor's push and the grasp's jolt, which no force term shows).
        v_c = self.centre_velocity()
        pv = self._v_c
        self._accel_c = [(v_c[0] - pv[0]) / dt, (v_c[1] - pv[1]) / dt, (v_c[2] - pv[2]) / dt]
        self._v_c = v_c

    def _integrate(self, fx: float, fy: float, fz: float, gx: float, gy: float, gz: float,
                   tx: float, ty: float, tz: float) -> None:
        """One RK4 step of the rigid body under a wrench held over the step.

        ṗ = v, v̇ = (R f_b + f_w) / m, q̇ = ½ q ⊗ (0, ω), J ω̇ = τ − ω × Jω − J̇ ω.
        The translational stages only need each stage's acceleration, so p and v take the
        exact RK4 combination p⁺ = p + h v + h²/6 (a₁ + a₂ + a₃), v⁺ = v + h/6 (a₁ + 2a₂ + 2a₃ + a₄).
        """
        h = self.dt_s
        inv_m = 1.0 / self._mass
        j = self._inertia
        jd = self._jdot
        wrench = (fx * inv_m, fy * inv_m, fz * inv_m, gx * inv_m, gy * inv_m, gz * inv_m, tx, ty, tz)
        diagonal: _Diagonal | None = None
        if self._inertia_diagonal:
            # The symmetric airframe (and a payload centred by the gripper) has a diagonal J:
            # Euler's equations per axis, (J_yy − J_zz) ω_y ω_z and so on; the same law, fewer products.
            jdx, jdy, jdz = (jd[0], jd[4], jd[8]) if jd is not None else (0.0, 0.0, 0.0)
            diagonal = (j[4] - j[8], j[8] - j[0], j[0] - j[4], jdx, jdy, jdz, 1.0 / j[0], 1.0 / j[4], 1.0 / j[8])
        ji = self._inertia_inv

        qw, qx, qy, qz = self._q
        wx, wy, wz = self._w
        h2 = 0.5 * h
        k1 = _rates(qw, qx, qy, qz, wx, wy, wz, wrench, diagonal, j, ji, jd)
        k2 = _rates(qw + h2 * k1[3], qx + h2 * k1[4], qy + h2 * k1[5], qz + h2 * k1[6],
                    wx + h2 * k1[7], wy + h2 * k1[8], wz + h2 * k1[9], wrench, diagonal, j, ji, jd)
        k3 = _rates(qw + h2 * k2[3], qx + h2 * k2[4], qy + h2 * k2[5], qz + h2 * k2[6],
                    wx + h2 * k2[7], wy + h2 * k2[8], wz + h2 * k2[9], wrench, diagonal, j, ji, jd)
        k4 = _rates(qw + h * k3[3], qx + h * k3[4], qy + h * k3[5], qz + h * k3[6],
                    wx + h * k3[7], wy + h * k3[8], wz + h * k3[9], wrench, diagonal, j, ji, jd)
        h6 = h / 6.0
        hh6 = h * h / 6.0
        p, v = self._p, self._v
        # Written out per axis: a loop would index the stages' tuples with a variable, which a
        # compiled build can only do on boxed copies of them.
        p[0] += h * v[0] + hh6 * (k1[0] + k2[0] + k3[0])
        p[1] += h * v[1] + hh6 * (k1[1] + k2[1] + k3[1])
        p[2] += h * v[2] + hh6 * (k1[2] + k2[2] + k3[2])
        v[0] += h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        v[1] += h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        v[2] += h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        qw += h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        qx += h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
        qy += h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
        qz += h6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6])
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self._q = (qw * n, qx * n, qy * n, qz * n)
        self._w = [wx + h6 * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]),
                   wy + h6 * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8]),
                   wz + h6 * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9])]

    # --- contacts ----------------------------------------------------------------------

    def _contact_index(self) -> int:
        frame = self.params.frame
        x = (self._fold - frame.fold_min_rad) / (frame.fold_max_rad - frame.fold_min_rad) * (_CONTACT_GRID - 1)
        return int(round(min(max(x, 0.0), _CONTACT_GRID - 1.0)))

    def _points_w(self, points_c: np.ndarray) -> np.ndarray:
        points: np.ndarray = np.asarray(self.centre_position()) + points_c @ self.rotation().T
        return points

    def _resolve_ground(self, force_rest: bool = False) -> None:
        """The floor at z = 0: an inelastic, level landing (the vehicle sits on its lowest points).

        When any frame point is below the floor the vehicle is lifted onto it, its
        downward velocity is recorded as a touchdown and removed, and it rests level
        (yaw kept, rates zeroed) — a landing-gear model, not a tumbling one.
        """
        frame_points, _ = self._contact_points[self._contact_index()]
        lowest = float(np.min(self._points_w(frame_points)[:, 2]))
        if lowest > 0.0 and not force_rest:
            self.on_ground = False
            self._rise_m = max(self._rise_m, lowest)
            return
        if not self.on_ground and self._v[2] < 0.0 and not force_rest and self._rise_m >= TOUCHDOWN_MIN_RISE_M:
            self.touchdowns.append((self.time_s, -self._v[2]))
        self._rise_m = 0.0
        qw, qx, qy, qz = self._q
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        self._q = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        self._w = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, max(self._v[2], 0.0) if not force_rest else 0.0]
        lowest = float(np.min(self._points_w(frame_points)[:, 2]))
        self._p[2] -= lowest
        self.on_ground = True

    def _steps_to_cover(self, distance_m: float) -> int:
        """Steps in which no point of the vehicle can travel `distance_m`.

        A point moves at most |v| + |ω| · reach now, and the acceleration is bounded by the
        rotors (_MAX_ACCEL_M_S2, angular terms folded into it); at most _MAX_SKIP_S ahead.
        """
        v, w = self._v, self._w
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) + math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) * self._reach
        t = (-speed + math.sqrt(speed * speed + 2.0 * _MAX_ACCEL_M_S2 * distance_m)) / _MAX_ACCEL_M_S2
        return int(min(t, _MAX_SKIP_S) / self.dt_s)

    def _check_obstacles(self) -> None:
        """Clearance of the propeller discs and the frame to every wall within reach.

        Exact (every step) while anything is within _EXACT_CLEARANCE_M; farther away the next
        look is put off until the vehicle could have closed the distance to that band, so no
        contact is missed and every clearance below the band is the true one.
        """
        cx, cy, cz = self.centre_position()
        reach = self._reach
        near = []
        nearest = math.inf
        for k, obstacle in enumerate(self.world.obstacles):
            far = obstacle.point_distance(cx, cy, cz) - reach
            if far > 0.0:
                nearest = min(nearest, far)
            else:
                near.append(k)
        if near:
            points = self._points_w(self._contact_stacked[self._contact_index()])
            distances = self._obstacle_distances(points, near)  # (len(near), N)
            n_prop = self._n_prop_points
            for row, k in enumerate(near):
                name = self.world.obstacles[k].name
                prop, body = float(distances[row, :n_prop].min()), float(distances[row, n_prop:].min())
                self.contacts.record(self.time_s, name, "prop", prop)
                self.contacts.record(self.time_s, name, "frame", body)
                nearest = min(nearest, prop, body)
        band = nearest - _EXACT_CLEARANCE_M
        self._next_obstacle_check = self.steps + (self._steps_to_cover(band) if band > 0.0 else 0)

    def _obstacle_distances(self, points_w: np.ndarray, which: list[int]) -> np.ndarray:
        """Signed distances of points (N, 3) to the chosen obstacles' boxes, all in one pass."""
        centres, halves, cos, sin = (a[which] for a in self._obstacle_arrays)
        rel = points_w[None, :, :] - centres[:, None, :]
        lx = cos[:, None] * rel[:, :, 0] + sin[:, None] * rel[:, :, 1]
        ly = -sin[:, None] * rel[:, :, 0] + cos[:, None] * rel[:, :, 1]
        q = np.abs(np.stack([lx, ly, rel[:, :, 2]], axis=2)) - halves[:, None, :]
        outside = np.sqrt((np.maximum(q, 0.0) ** 2).sum(axis=2))
        distances: np.ndarray = outside + np.minimum(q.max(axis=2), 0.0)
        return distances

    def _update_payloads(self) -> None:
        """Attach a payload when all four gripper pads close on it; drop it when they open.

        The pads close on the object when each is inside its footprint, or within
        `gripper_capture_m` of it: closing pads push a slightly off-centre object to the middle.
        """
        pads_c = self._pads[self._contact_index()]
        self._next_payload_check = self.steps  # check again next step, unless everything is far
        if self._payload is None:
            skip: int | None = None  # steps until the nearest payload could be reached
            near = False
            if self._lost and self._fold < self._lost_fold - math.radians(10.0):
                self._lost.clear()  # the gripper has opened: it can close on the object again
            for spec in self.world.payloads:
                if spec.name in self._released and self._released[spec.name][2] > 0.0:
                    self._fall(spec)
                    near = True
                    continue
                if spec.name in self._lost:
                    near = True
                    continue
                base = self._released.get(spec.name, spec.position_w_m)
                cx, cy, _ = self.centre_position()
                far = math.hypot(base[0] - cx, base[1] - cy) - 0.3
                if far > 0.0:
                    steps = self._steps_to_cover(far)
                    skip = steps if skip is None else min(skip, steps)
                    continue
                near = True
                centre = np.array([base[0], base[1], base[2] + spec.size_m[2] / 2.0])
                pads_w = self._points_w(pads_c)
                half = np.asarray(spec.size_m) / 2.0
                capture = np.array([self.config.gripper_capture_m, self.config.gripper_capture_m, 0.0])
                if np.all(np.abs(pads_w - centre) <= half + capture):
                    self._attach(spec, centre)
                    return
            if not near and skip is not None:
                self._next_payload_check = self.steps + skip
        else:
            spec = self._payload
            half = np.asarray(spec.size_m) / 2.0
            capture = np.array([self.config.gripper_capture_m, self.config.gripper_capture_m, 0.0])
            # The payload is fixed in the body; the pads are in {F_c}, the payload centre too.
            if not np.all(np.abs(pads_c - np.asarray(self._payload_c)) <= half + capture + 1e-9):
                self._detach()
            else:
                self._next_payload_check = self.steps + 1_000_000_000  # the pads move only when folding

    def _attach(self, spec: PayloadSpec, centre_w: np.ndarray) -> None:
        rot = self.rotation()
        centre_c = rot.T @ (centre_w - np.asarray(self.centre_position()))
        centre_c[:2] = 0.0  # the closing pads have centred it under the body
        centre_w = np.asarray(self.centre_position()) + rot @ centre_c
        m_v = self._mass
        p_before = np.asarray(self._p)
        self._payload = spec
        self._payload_c = (float(centre_c[0]), float(centre_c[1]), float(centre_c[2]))
        self._update_mass_properties()
        # The object was at rest: momentum is shared (an inelastic grasp); the CoG moves toward it.
        self._p = [float(x) for x in (m_v * p_before + spec.mass_kg * centre_w) / self._mass]
        self._v = [x * m_v / self._mass for x in self._v]
        self._released.pop(spec.name, None)
        self._v_c = self.centre_velocity()
        self.events.append((self.time_s, f"grasped {spec.name}"))

    def _detach(self) -> None:
        spec = self._payload
        assert spec is not None
        centre_w = np.asarray(self.centre_position()) + self.rotation() @ np.asarray(self._payload_c)
        m_total = self._mass
        p_before = np.asarray(self._p)
        self._payload = None
        self._update_mass_properties()
        self._p = [float(x) for x in (m_total * p_before - spec.mass_kg * centre_w) / self._mass]
        base_z = max(0.0, float(centre_w[2] - spec.size_m[2] / 2.0))
        self._released[spec.name] = [float(centre_w[0]), float(centre_w[1]), base_z, self._v[2]]
        self._v_c = self.centre_velocity()
        self.events.append((self.time_s, f"released {spec.name}"))

    def _fall(self, spec: PayloadSpec) -> None:
        """A dropped payload falls freely to the floor."""
        state = self._released[spec.name]
        state[3] -= vm.GRAVITY_M_S2 * self.dt_s
        state[2] = max(0.0, state[2] + state[3] * self.dt_s)
        if state[2] == 0.0:
            state[3] = 0.0
