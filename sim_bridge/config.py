"""Settings of the simulated vehicle: what the plant knows that the controller does not.

Every default is stated with its reason or source. Every random effect draws from its own
seeded stream (sim_bridge/noise.py), so switching one effect off does not change another's
noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Mismatch:
    """How the simulated airframe differs from the nominal model the controller uses."""

    mass_scale: float = 1.0  # every part's mass times this
    thrust_scale: float = 1.0  # true k_f = nominal k_f times this
    inertia_scale: float = 1.0  # true J = nominal J times this
    cog_offset_c_m: Vec3 = (0.0, 0.0, 0.0)  # extra CoG offset in {F_c}, e.g. a battery mounted off centre
    motor_tau_scale: float = 1.0  # true rotor time constants (up and down) = nominal times this
    servo_speed_scale: float = 1.0  # true fold-servo slew rate = nominal times this (0.5: a servo at half speed)


@dataclass(frozen=True, slots=True)
class AeroConfig:
    """Aerodynamic effects (formulas and sources in sim_bridge/aero.py)."""

    ground_effect: bool = True
    ground_body_coefficient: float = 2.0  # K_b of Sanchez-Cuevas et al. 2017; assumption for this body
    interaction: bool = True
    interaction_decay_diameters: float = 0.3  # λ: severity e^{-(gap/D)/λ}; assumption
    interaction_loss_at_contact: float = 0.08  # mean thrust loss at touching tips; assumption (few % at small gaps)
    interaction_turbulence_at_contact: float = 0.06  # RMS thrust fluctuation at touching tips; assumption
    interaction_corner_hz: float = 15.0  # band limit of the wake turbulence; assumption
    interaction_spread: float = 0.25  # per-rotor severity drawn in 1 ± spread (no two rotors alike)
    rotor_drag: bool = True
    rotor_drag_coeff_n_per_rad_m: float = 6.0e-5  # k_d: F = −k_d ω v_⊥ per rotor (Kai et al. 2017); ~0.3 kg/s total at hover
    wind_mean_w_m_s: Vec3 = (0.0, 0.0, 0.0)
    wind_gust_std_m_s: float = 0.0
    wind_gust_corner_hz: float = 0.5
    body_drag_area_m2: float = 0.01  # C_d·A of the body for wind and motion (quadratic); assumption
    air_density_kg_m3: float = 1.204  # sea level, 20 °C


@dataclass(frozen=True, slots=True)
class MocapConfig:
    """Motion capture (a Vicon-class system in the lab, paper §IV-A)."""

    rate_hz: float = 100.0
    latency_s: float = 0.010  # capture to the Pi, through the network
    position_noise_m: float = 0.0005
    attitude_noise_rad: float = 0.002
    dropout_probability: float = 0.0  # per frame, start of a dropout
    dropout_duration_s: float = 0.05  # frames lost once a dropout starts


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """An MPU-6050-class IMU on the Arduino (datasheet noise densities)."""

    rate_hz: float = 400.0  # the sketch's rate: the daemon's loop ticks on each sample
    gyro_noise_density: float = 8.7e-5  # rad/s/√Hz (0.005 °/s/√Hz)
    accel_noise_density: float = 3.9e-3  # m/s²/√Hz (400 µg/√Hz)
    gyro_bias_walk: float = 2.0e-5  # rad/s²/√Hz; assumption
    accel_bias_walk: float = 2.0e-4  # m/s³/√Hz; assumption
    gyro_bias_initial_std: float = 0.005  # rad/s, after the start-up calibration
    accel_bias_initial_std: float = 0.05  # m/s²


@dataclass(frozen=True, slots=True)
class EscConfig:
    """How the board's ESC outputs carry the rotor command to the motors (sim_bridge/actuation.py).

    The defaults are the ideal board of every existing figure: the command reaches the rotors
    at every plant step, exactly. The shipped sketch is close to that: each command starts an
    ESC frame at once (at most 0.45 ms later, when the previous frame began under 2.05 ms ago),
    400–488 Hz, widths in 0.5 µs steps (deploy/arduino/PROTOCOL.md §6, measured at the emulated
    pins); the emulated firmware itself is `mq-sim sitl --firmware`. `refresh_hz` = 50 with
    `pulse_step_us` = 1 is the Servo-library sketch before it (one pulse every 20 ms, whole
    microseconds), which the robustness campaign still draws.
    """

    refresh_hz: float = 0.0  # ESC update rate (sample-and-hold with a seeded random phase); 0: every plant step
    pulse_step_us: float = 0.0  # pulse-width resolution on the 1000–2000 µs range; 0: exact


@dataclass(frozen=True, slots=True)
class LoopStall:
    """The flight computer's loop does not run for `duration_s` from `at_s` (simulated seconds)."""

    at_s: float
    duration_s: float


@dataclass(frozen=True, slots=True)
class LoopTiming:
    """When the flight computer's loop runs in lockstep (sim_bridge/lockstep.py).

    Defaults: every tick exactly on its period. A tick may run late by a seeded uniform draw in
    [0, `late_max_s`) (at most one period: jitter, not a slower loop). During a stall the
    controller is not called; the board holds the last command (and its 75 ms motor watchdog
    applies); the first tick after it gets every sample that queued up, and the loop goes on
    at its next period.
    """

    late_max_s: float = 0.0
    stalls: tuple[LoopStall, ...] = ()


@dataclass(frozen=True, slots=True)
class PlantConfig:
    """The simulated vehicle: step, seed, and everything the controller is not told."""

    dt_s: float = 0.001  # fixed-step RK4 at 1 kHz
    seed: int = 0
    mismatch: Mismatch = field(default_factory=Mismatch)
    aero: AeroConfig = field(default_factory=AeroConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    esc: EscConfig = field(default_factory=EscConfig)
    loop: LoopTiming = field(default_factory=LoopTiming)
    ground: bool = True  # a floor at z = 0
    gripper_capture_m: float = 0.015  # the closing pads centre an object that is off by up to this much

    @staticmethod
    def ideal(dt_s: float = 0.001, seed: int = 0) -> "PlantConfig":
        """No disturbances and no ground: the textbook rigid body, for physics checks."""
        return PlantConfig(dt_s=dt_s, seed=seed, ground=False,
                           aero=AeroConfig(ground_effect=False, interaction=False, rotor_drag=False, body_drag_area_m2=0.0))
