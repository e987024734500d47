"""Loop margins of the flying vehicle around hover: `mq-sim margins` (issue 11, point 3).

What is measured. For each loop — attitude roll, pitch, yaw; position x, y, z — at a fold
angle, the loop transfer L(jω) is measured with that one loop broken and every other loop
closed, and its margins are read off it: gain margin (dB), phase margin (°), delay margin
(ms) and the crossover frequency (Hz). The goal (issue 11): GM ≥ 6 dB, PM ≥ 45°, DM ≥ 20 ms.

Method: frequency response by simulation, with the real code in the loop.
- The vehicle is the real FlightCore (estimator, controller from `make_controller`, mixer)
  flying the real plant (`sim_bridge/plant.py`: RK4 rigid body at 1 kHz, rotor lag 30 ms up /
  45 ms down, ground effect, rotor drag, rotor–rotor thrust loss) through the real sensors
  (IMU at 400 Hz, motion capture at 100 Hz with its 10 ms latency), with sensor noise, bias and
  turbulence off (they would only blur the measurement). It takes off and settles in hold
  at the fold angle with its own commands (Arm, Takeoff, SetFold), so the trim is the one
  the vehicle really flies; that state is then copied for every experiment.
- Between the flight core and the rotors sit the loop delay (the command of tick k reaches
  the ESCs at tick k + 1: computation and serial transport) and the ESC refresh: the ESCs
  latch the newest command only every 1/`esc_hz` (the shipped sketch's Servo library
  refreshes at 50 Hz; the firmware work makes it 400–490 Hz).
- Breaking a loop. Loop-at-a-time analysis (Skogestad & Postlethwaite, *Multivariable
  Feedback Control*, 2nd ed., §9.3 loop-at-a-time margins; the "broken-loop" measurement of
  flight-test practice, Tischler & Remple, *Aircraft and Rotorcraft System Identification*,
  2nd ed., ch. 3): a small excitation d is added at the break point, u = c + d, where c is
  what the loop itself delivers there; with the loop closed, L(jω) = −C(jω)/U(jω). The
  attitude loops and z are broken at the actuator input of their axis: the rotor speeds the
  flight core commands are turned into the wrench (T, τx, τy, τz) with the vehicle model's
  allocation A(α) and k_f, d is added to that axis, and the result goes back to rotor speeds.
  x and y have no actuator of their own (they act through roll and pitch), so they are broken
  where tilt becomes horizontal force: c = the horizontal component of the rotors' thrust
  vector, and d enters the plant as a world-frame force on the CoG (`Plant.external_force_w_n`);
  the accelerometer feels it, as it would feel the real force. Only the x (y) loop passes
  there; the attitude loops stay closed inside it.
- Excitation: a Schroeder-phased multisine (Schroeder 1970, IEEE Trans. Inf. Theory 16(1))
  of period `period_s` on log-spaced harmonic lines below min(0.45·esc_hz, 45 Hz), ramped in
  over the first period; one steady period is transformed (DFT, the lines exactly on bins).
  A run without excitation from the same copied state is subtracted, so whatever the trim
  still does (a slow settle) cancels. Every line lies below half of the ESC, mocap and tick
  periods' rates, so what those sampled parts alias stays off the excited lines.
- Small signal. The amplitudes are small enough that every sliding variable stays well inside
  its boundary layer, where sat(s/σ) = s/σ and the controller is linear (paper eqs. 18–19):
  these are the margins of the law as it regulates hover (inside the layer Δ = 0, so K_p1 and
  K_ζ1 do not act; the stiffness is K_p2/σ1 and K_ζ2/σ2). The rotors' up/down lag is
  piecewise linear and positively homogeneous, so its describing function does not depend on
  the amplitude either; what is measured is what a sine sweep on the vehicle would measure.

Why not a state-space linearisation (finite-difference Jacobians of one tick): it needs the
controller's and the estimator's internal state as a vector, and they are being rewritten
(bounded errors, anti-windup, a reference generator). This measurement only uses the flight
core's public interface (commands in, rotor speeds out), so it keeps measuring the truth when
the law changes, for any controller (`asmc`, `asmc-nodob`, `pid`). numpy only (no scipy).

Margins from L(jω) at the measured lines (`margins_from_response`): gain crossovers where
|L| = 1 (interpolated in log f, log |L|); phase margin 180° + ∠L there; delay margin
PM / ω_c (phase in [0, 360°)), the smallest over the crossovers (a pure delay τ rotates L by
−ωτ); gain margin −20 log|L| where ∠L = −180° (mod 360°) with |L| < 1 (the smallest), and the
lower gain margin where |L| > 1 (a gain *reduction* that destabilises; −inf when there is none).
A margin outside the measured band is reported as inf.

Validation (tests/test_margins.py): the margin arithmetic on loops with a hand-computed
answer; a delay added at the break point lowers the measured delay margin by that delay; and
a closed-loop flight with the predicted delay margin of extra delay in one loop is at the
edge of instability (`instability_delay_ms`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from companion import vehicle as vm
from companion.commands import Arm, SetFold, Takeoff
from companion.control.gains import ControlGains
from companion.flight import HOLD, FlightConfig, FlightCore, FlightInputs
from companion.messages import ActuatorCommand, LinkStatus
from sim_bridge.config import AeroConfig, ImuConfig, MocapConfig, PlantConfig
from sim_bridge.plant import Plant
from sim_bridge.sensors import Imu, Mocap

LOOPS = ("roll", "pitch", "yaw", "x", "y", "z")
FOLDS_DEG = (0.0, 35.0, 70.0)
GOAL_GAIN_MARGIN_DB = 6.0
GOAL_PHASE_MARGIN_DEG = 45.0
GOAL_DELAY_MARGIN_MS = 20.0

_WRENCH_AXIS = {"z": 0, "roll": 1, "pitch": 2, "yaw": 3}  # row of A(α): [T, τx, τy, τz]
_FORCE_AXIS = {"x": 0, "y": 1}  # world axis of the tilt force
# Peak excitation per loop (N for z, x, y; N m for the torques): small against the boundary
# layers (σ1 = 0.03 m/s, σ2 = 0.05 rad/s shipped), large against rounding.
_AMPLITUDE = {"roll": 5e-5, "pitch": 5e-5, "yaw": 5e-5, "x": 5e-3, "y": 5e-3, "z": 5e-3}
_LINKS = LinkStatus(battery_v=12.4)  # a healthy link and a charged pack (as sim_bridge/scenarios.py)
_EPS = 1e-12


@dataclass(frozen=True, slots=True)
class MarginSetup:
    """How the margins are measured: the loop around the flight core, and the excitation."""

    esc_hz: float = 400.0  # ESC refresh: the ESCs latch the newest command this often
    loop_delay_ticks: int = 1  # the command of tick k reaches the ESCs at tick k + this
    controller: str = "asmc"
    controller_rate_hz: float = 400.0  # the flight core ticks on each IMU sample
    hover_height_m: float = 1.0
    period_s: float = 4.0  # multisine period: the lowest line is 1/period_s
    settle_periods: int = 1  # ramp-in periods before the measured one
    lines: int = 48  # excited harmonic lines (log-spaced)
    settle_s: float = 3.0  # hold at the fold angle before the trim is taken

    def __post_init__(self) -> None:
        if not (math.isfinite(self.esc_hz) and 0.0 < self.esc_hz <= 1000.0):
            raise ValueError(f"ESC refresh must be in (0, 1000] Hz (the plant steps at 1 kHz), got {self.esc_hz}")
        if self.loop_delay_ticks < 0:
            raise ValueError(f"loop delay must be ≥ 0 ticks, got {self.loop_delay_ticks}")
        if self.period_s <= 0.0 or self.settle_periods < 1 or self.lines < 4:
            raise ValueError("the excitation needs a positive period, ≥ 1 settle period and ≥ 4 lines")

    @property
    def max_line_hz(self) -> float:
        """Highest excited line: below half the slowest sampled rate in the loop (ESC, mocap, tick pattern)."""
        return min(0.45 * self.esc_hz, 45.0)


@dataclass(frozen=True, slots=True)
class Margins:
    """Stability margins of one loop transfer L(jω)."""

    gain_margin_db: float  # −20 log|L| at the phase crossover with |L| < 1 (inf: none in band)
    gain_margin_low_db: float  # the same where |L| > 1: a gain reduction that destabilises (−inf: none)
    phase_margin_deg: float  # 180° + ∠L at the gain crossover (inf: no crossover in band)
    delay_margin_ms: float  # the least extra delay that destabilises, PM / ω_c
    crossover_hz: float  # the gain crossover that sets the phase margin (nan: none)

    def meets_goals(self) -> bool:
        return bool(self.gain_margin_db >= GOAL_GAIN_MARGIN_DB and self.phase_margin_deg >= GOAL_PHASE_MARGIN_DEG
                and self.delay_margin_ms >= GOAL_DELAY_MARGIN_MS)


@dataclass(frozen=True, slots=True)
class LoopResult:
    """One loop at one fold angle: its measured L(jω) and margins."""

    loop: str
    fold_deg: float
    esc_hz: float
    margins: Margins
    frequency_hz: np.ndarray
    loop_transfer: np.ndarray  # complex L(j 2π f)

    def row(self) -> dict:
        m = self.margins

        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else round(x, 3)

        return {"loop": self.loop, "fold_deg": self.fold_deg, "esc_hz": self.esc_hz,
                "gain_margin_db": num(m.gain_margin_db), "gain_margin_low_db": num(m.gain_margin_low_db),
                "phase_margin_deg": num(m.phase_margin_deg), "delay_margin_ms": num(m.delay_margin_ms),
                "crossover_hz": num(m.crossover_hz), "meets_goals": m.meets_goals()}


# --- margins from a frequency response ------------------------------------------------------


def margins_from_response(frequency_hz: np.ndarray, loop_transfer: np.ndarray) -> Margins:
    """Gain, phase and delay margins of L(j 2π f) sampled at increasing `frequency_hz`.

    The phase is unwrapped along frequency from its principal value at the first line, so
    the lines must be dense enough that ∠L moves less than 180° between neighbours.
    """
    f = np.asarray(frequency_hz, dtype=float)
    L = np.asarray(loop_transfer, dtype=complex)
    if f.ndim != 1 or f.shape != L.shape or len(f) < 2 or np.any(np.diff(f) <= 0.0):
        raise ValueError("need ≥ 2 increasing frequencies and one L per frequency")
    logf, logm = np.log(f), np.log(np.abs(L))
    phase = np.unwrap(np.angle(L))
    pm_deg, dm_s, fc = math.inf, math.inf, math.nan
    for i in range(len(f) - 1):
        a, b = logm[i], logm[i + 1]
        if a == 0.0 or a * b < 0.0:
            t = 0.0 if a == 0.0 else a / (a - b)
            w = 2.0 * math.pi * math.exp(logf[i] + t * (logf[i + 1] - logf[i]))
            margin = math.remainder(phase[i] + t * (phase[i + 1] - phase[i]) + math.pi, 2.0 * math.pi)
            delay = (margin % (2.0 * math.pi)) / w
            if math.degrees(margin) < pm_deg:
                pm_deg, fc = math.degrees(margin), w / (2.0 * math.pi)
            dm_s = min(dm_s, delay)
    gm_up, gm_low = math.inf, -math.inf
    turns = np.floor((phase + math.pi) / (2.0 * math.pi))  # ∠L = −180° + 360° k at each integer crossing
    for i in range(len(f) - 1):
        lo, hi = sorted((turns[i], turns[i + 1]))
        for k in range(int(lo) + 1, int(hi) + 1):
            level = 2.0 * math.pi * k - math.pi
            t = (level - phase[i]) / (phase[i + 1] - phase[i])
            gain_db = -20.0 * (logm[i] + t * (logm[i + 1] - logm[i])) / math.log(10.0)
            if gain_db > 0.0:
                gm_up = min(gm_up, gain_db)
            else:
                gm_low = max(gm_low, gain_db)
    return Margins(float(gm_up), float(gm_low), float(pm_deg), 1000.0 * float(dm_s), float(fc))


# --- the vehicle in hover, with the loop around the flight core ------------------------------


def quiet_plant_config() -> PlantConfig:
    """The nominal airframe with every random effect off: no sensor noise or bias, no turbulence, no wind."""
    return PlantConfig(
        aero=AeroConfig(interaction_turbulence_at_contact=0.0),
        mocap=MocapConfig(position_noise_m=0.0, attitude_noise_rad=0.0),
        imu=ImuConfig(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_walk=0.0, accel_bias_walk=0.0,
                      gyro_bias_initial_std=0.0, accel_bias_initial_std=0.0))


class _Hover:
    """Plant, sensors and flight core, and what sits between the core and the rotors."""

    def __init__(self, params: vm.VehicleParams, gains: ControlGains, setup: MarginSetup,
                 plant_config: PlantConfig) -> None:
        self.setup = setup
        self.plant = Plant(params, plant_config, position_w_m=(0.0, 0.0, 0.0))
        self.mocap = Mocap(plant_config.mocap, self.plant.noise("mocap"))
        self.imu = Imu(plant_config.imu, self.plant.noise("imu"))
        # the flight core is told the ESC rate it flies (its actuation prediction, `rotor.esc_refresh_hz`)
        core_params = dataclasses.replace(params, rotor=dataclasses.replace(params.rotor, esc_refresh_hz=setup.esc_hz))
        self.core = FlightCore(core_params, gains, FlightConfig(controller=setup.controller))
        self._kf = params.rotor.thrust_coeff_n_s2
        self._fold = math.nan
        self.set_fold(params.frame.fold_min_rad)
        self._tick_period = 1.0 / setup.controller_rate_hz
        self._esc_period = 1.0 / setup.esc_hz
        self._next_tick = 0.0
        self._next_esc = 0.0
        self._queue: deque = deque()  # (release time, wrench, servo, armed): the loop delay
        self._released = ((0.0, 0.0, 0.0, 0.0), 0.0, False)
        self._latched = ActuatorCommand((0.0, 0.0, 0.0, 0.0), 0.0, False)
        self._mocap_buf: list = []
        self._imu_buf: list = []
        self.telemetry = None

    def set_fold(self, fold_rad: float) -> None:
        """The allocation A(α) that turns rotor speeds into the wrench at the break point."""
        if fold_rad != self._fold:
            a = vm.allocation_matrix(self.plant.params, fold_rad)
            self._a = tuple(tuple(float(x) for x in row) for row in a)
            self._a_inv = tuple(tuple(float(x) for x in row) for row in np.linalg.inv(a))
            self._fold = fold_rad

    def _wrench(self, speeds) -> list[float]:
        kf, a = self._kf, self._a
        t = [kf * w * w for w in speeds]
        return [r[0] * t[0] + r[1] * t[1] + r[2] * t[2] + r[3] * t[3] for r in a]

    def _speeds(self, wrench) -> tuple[float, float, float, float]:
        inv, kf = self._a_inv, self._kf
        out = []
        for r in inv:
            t = r[0] * wrench[0] + r[1] * wrench[1] + r[2] * wrench[2] + r[3] * wrench[3]
            out.append(math.sqrt(t / kf) if t > 0.0 else 0.0)
        return (out[0], out[1], out[2], out[3])

    def advance(self, steps: int, loop: str | None = None, excitation: np.ndarray | None = None,
                extra_delay_s: float = 0.0, record: tuple[str, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
        """Fly `steps` plant steps; with `loop`, add `excitation[n]` at its break point at step n and
        delay what crosses the break point by `extra_delay_s` more.

        Returns (c, u), each (steps, len(record)): what each recorded loop delivers at its break
        point (held between ticks) and what crosses it (u = c + d for `loop`, u = c for the others).
        """
        plant, mocap, imu, core = self.plant, self.mocap, self.imu, self.core
        axis = _WRENCH_AXIS.get(loop, -1) if loop else -1
        force_axis = _FORCE_AXIS.get(loop, -1) if loop else -1
        want_tilt = force_axis >= 0 or "x" in record or "y" in record
        picks = [LOOPS.index(name) for name in record]
        mine = LOOPS.index(loop) if loop in record else -1
        c_rows: list[list[float]] = []
        u_rows: list[list[float]] = []
        history: deque = deque()  # (time, value) of the broken signal, for the extra delay
        c_tick = [0.0] * 4
        u_tick = 0.0
        tilt = (0.0, 0.0)
        delay_ticks = self.setup.loop_delay_ticks
        for n in range(steps):
            now = plant.time_s
            poses = mocap.poll(plant)
            samples = imu.poll(plant)
            if poses:
                self._mocap_buf.extend(poses)
            if samples:
                self._imu_buf.extend(samples)
            if now + _EPS >= self._next_tick:
                out = core.step(now, FlightInputs(tuple(self._mocap_buf), tuple(self._imu_buf), _LINKS))
                self._mocap_buf.clear()
                self._imu_buf.clear()
                self.telemetry = out.telemetry
                act = out.actuators
                wrench = self._wrench(act.rotor_speed_rad_s)
                c_tick = wrench[:]
                if axis >= 0:
                    if excitation is not None:
                        wrench[axis] += excitation[n]
                    u_tick = wrench[axis]
                self._queue.append((self._next_tick + delay_ticks * self._tick_period, wrench,
                                    act.fold_servo_rad, act.armed))
                self._next_tick += self._tick_period
            queue = self._queue
            while queue and queue[0][0] <= now + _EPS:
                _, wrench, servo, armed = queue.popleft()
                self._released = (wrench, servo, armed)
            wrench, servo, armed = self._released
            if axis >= 0 and extra_delay_s > 0.0:
                history.append((now, wrench[axis]))
                while len(history) > 1 and history[1][0] <= now - extra_delay_s + _EPS:
                    history.popleft()
                wrench = list(wrench)
                wrench[axis] = history[0][1]
            if now + _EPS >= self._next_esc:
                self._latched = ActuatorCommand(self._speeds(wrench), servo, armed)
                self._next_esc += self._esc_period
            if want_tilt:
                truth = plant.truth()
                total = sum(truth.rotor_thrust_n)
                qw, qx, qy, qz = truth.attitude_wxyz
                tilt = (total * 2.0 * (qx * qz + qw * qy), total * 2.0 * (qy * qz - qw * qx))
            if picks:
                every = (c_tick[1], c_tick[2], c_tick[3], tilt[0], tilt[1], c_tick[0])
                row = [every[i] for i in picks]
                c_rows.append(row)
                u_rows.append(row)
            if force_axis >= 0:
                d = excitation[n] if excitation is not None else 0.0
                push = d
                if extra_delay_s > 0.0:
                    history.append((now, tilt[force_axis] + d))
                    while len(history) > 1 and history[1][0] <= now - extra_delay_s + _EPS:
                        history.popleft()
                    push = history[0][1] - tilt[force_axis]
                if mine >= 0:
                    u_rows[-1] = row[:]
                    u_rows[-1][record.index(loop)] = tilt[force_axis] + d
                plant.external_force_w_n = (push, 0.0, 0.0) if force_axis == 0 else (0.0, push, 0.0)
            elif axis >= 0 and mine >= 0:
                u_rows[-1] = row[:]
                u_rows[-1][record.index(loop)] = u_tick
            plant.step(self._latched)
        plant.external_force_w_n = None
        if not record:
            return np.zeros((steps, 0)), np.zeros((steps, 0))
        return np.array(c_rows), np.array(u_rows)

    def advance_until(self, condition, limit_s: float, what: str) -> None:
        """Fly in steps of 10 ms until `condition(self)`; RuntimeError after `limit_s`."""
        steps = int(round(0.01 / self.plant.dt_s))
        start = self.plant.time_s
        while not condition(self):
            if self.plant.time_s - start > limit_s:
                raise RuntimeError(f"the vehicle did not {what} within {limit_s:g} s")
            self.advance(steps)


def outside_layer_gains(gains: ControlGains) -> ControlGains:
    """Gains whose boundary-layer slopes equal the ASMC's slopes outside the layers.

    For |s| > σ eq. 20 gives f ∋ −K_p1 (s − σ1 sgn s) − K_p2 sgn s, whose slope in s is K_p1;
    inside, K_p2/σ1 (eqs. 18, 20; likewise K_ζ1 and K_ζ2/σ2 in eqs. 19, 21). Measuring with
    K_p2 = K_p1 σ1 and K_ζ2 = K_ζ1 σ2 gives the incremental loops of errors beyond the layers
    (`mq-sim margins --outside-boundary-layer`): what holds the vehicle after a large upset.
    """
    a = gains.asmc
    return dataclasses.replace(gains, asmc=dataclasses.replace(
        a, k_p2=tuple(k * a.sigma1 for k in a.k_p1), k_zeta2=tuple(k * a.sigma2 for k in a.k_zeta1)))


def hover_trim(params: vm.VehicleParams, gains: ControlGains, setup: MarginSetup = MarginSetup(),
               plant_config: PlantConfig | None = None) -> _Hover:
    """Take off stretched with the flight core's own commands (Arm, Takeoff) and settle in hold."""
    hover = _Hover(params, gains, setup, plant_config or quiet_plant_config())
    hover.advance_until(lambda h: h.telemetry is not None and h.telemetry.estimate.converged, 5.0, "converge")
    now = hover.plant.time_s
    for cmd in (Arm(), Takeoff(setup.hover_height_m)):
        result = hover.core.command(now, cmd)
        if not result.accepted:
            raise RuntimeError(f"{type(cmd).__name__} refused: {'; '.join(result.reasons)}")
    hover.advance_until(lambda h: h.core.mode == HOLD, 20.0, "reach the hover height")
    hover.advance(int(round(setup.settle_s / hover.plant.dt_s)))
    return hover


def fold_trim(trim: _Hover, fold_deg: float) -> _Hover:
    """A copy of `trim` folded to `fold_deg` in hold (SetFold) and settled: the state every experiment copies."""
    frame = trim.plant.params.frame
    fold = math.radians(fold_deg)
    if not (math.isfinite(fold) and frame.fold_min_rad - 1e-9 <= fold <= frame.fold_max_rad + 1e-9):
        raise ValueError(f"fold {fold_deg:g}° is outside the fold range "
                         f"{math.degrees(frame.fold_min_rad):.0f}–{math.degrees(frame.fold_max_rad):.0f}°")
    hover = copy.deepcopy(trim)
    if abs(hover.plant.fold_rad - fold) > 1e-9:
        result = hover.core.command(hover.plant.time_s, SetFold(fold))
        if not result.accepted:
            raise RuntimeError(f"fold refused: {'; '.join(result.reasons)}")
        hover.advance_until(lambda h: abs(h.telemetry.fold_rad - fold) < 1e-6 and abs(h.plant.fold_rad - fold) < 1e-6,
                            5.0, "fold")
        hover.advance(int(round(hover.setup.settle_s / hover.plant.dt_s)))
    hover.set_fold(hover.plant.fold_rad)
    return hover


def _multisine(setup: MarginSetup, dt_s: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Odd harmonic line numbers and a unit-peak Schroeder multisine over `steps`, ramped in over the first period.

    Odd lines only: the rotors' up/down lag is ω̇ = e/τ̄ + δ|e| (e = command − speed), and the
    even term |e| makes products of an even number of lines, which all fall on even harmonics.
    """
    k_max = int(setup.max_line_hz * setup.period_s)
    k = np.unique(2 * np.round((np.logspace(0.0, math.log10(k_max), setup.lines) - 1.0) / 2.0).astype(int) + 1)
    t = np.arange(steps) * dt_s
    phases = -math.pi * np.arange(len(k)) * (np.arange(len(k)) - 1) / len(k)
    x = np.cos(2.0 * math.pi * np.outer(t, k / setup.period_s) + phases).sum(axis=1)
    x /= np.max(np.abs(x))
    ramp = np.clip(t / setup.period_s, 0.0, 1.0)
    return k, x * 0.5 * (1.0 - np.cos(math.pi * ramp))


def _run_steps(trim: _Hover) -> tuple[int, int]:
    period = int(round(trim.setup.period_s / trim.plant.dt_s))
    return period, period * (trim.setup.settle_periods + 1)


def baseline_run(trim: _Hover) -> np.ndarray:
    """c of every loop (columns in LOOPS order) over one measurement's length, without excitation."""
    return copy.deepcopy(trim).advance(_run_steps(trim)[1], record=LOOPS)[0]


def measure_loop(trim: _Hover, loop: str, extra_delay_s: float = 0.0, baseline: np.ndarray | None = None,
                 amplitude_scale: float = 1.0) -> LoopResult:
    """L(jω) and margins of `loop` broken at its break point, from a copy of the trimmed state.

    `baseline`: `baseline_run(trim)` (computed when None); `extra_delay_s`: more delay at the break point.
    """
    if loop not in LOOPS:
        raise ValueError(f"unknown loop {loop!r}; choose one of: {', '.join(LOOPS)}")
    setup = trim.setup
    period, steps = _run_steps(trim)
    k, unit = _multisine(setup, trim.plant.dt_s, steps)
    if baseline is None:
        baseline = baseline_run(trim)
    c, u = copy.deepcopy(trim).advance(steps, loop, _AMPLITUDE[loop] * amplitude_scale * unit, extra_delay_s,
                                       record=(loop,))
    base = baseline[-period:, LOOPS.index(loop)]
    transfer = -np.fft.rfft(c[-period:, 0] - base)[k] / np.fft.rfft(u[-period:, 0] - base)[k]
    freq = k / setup.period_s
    return LoopResult(loop, round(math.degrees(trim.plant.fold_rad), 6), setup.esc_hz,
                      margins_from_response(freq, transfer), freq, transfer)


def margins_table(params: vm.VehicleParams, gains: ControlGains, folds_deg=FOLDS_DEG, loops=LOOPS,
                  setup: MarginSetup = MarginSetup()) -> tuple[LoopResult, ...]:
    """Every loop at every fold angle: one take-off, then per fold one fold, one baseline and one run per loop."""
    for loop in loops:
        if loop not in LOOPS:
            raise ValueError(f"unknown loop {loop!r}; choose one of: {', '.join(LOOPS)}")
    stretched = hover_trim(params, gains, setup)
    results = []
    for fold in folds_deg:
        trim = fold_trim(stretched, fold)
        base = baseline_run(trim)
        results.extend(measure_loop(trim, loop, baseline=base) for loop in loops)
    return tuple(results)


# --- the cross-check: does the predicted delay margin destabilise the closed loop? ----------


def is_unstable(trim: _Hover, loop: str, extra_delay_s: float, duration_s: float = 8.0) -> bool:
    """Closed-loop flight with `extra_delay_s` more delay at `loop`'s break point after a small kick
    there: True when the response grows — its envelope over the last 1.5 s exceeds that over
    0.5–2 s (slow growth, near the margin), or it reaches 20 times the kick's first response (fast
    growth, which the saturation of the layers can turn into a limit cycle before those windows)."""
    dt = trim.plant.dt_s
    steps = int(round(duration_s / dt))
    kick = np.zeros(steps)
    kick[: int(round(0.02 / dt))] = 10.0 * _AMPLITUDE[loop]
    c, _ = copy.deepcopy(trim).advance(steps, loop, kick, extra_delay_s, record=(loop,))
    x = np.abs(c[:, 0] - c[0, 0])
    first = np.max(x[: int(round((0.12 + extra_delay_s) / dt))])
    early = np.max(x[int(round(0.5 / dt)): int(round(2.0 / dt))])
    late = np.max(x[-int(round(1.5 / dt)):])
    return bool(late > early or np.max(x) > 20.0 * first)


def instability_delay_ms(trim: _Hover, loop: str, upper_ms: float, duration_s: float = 8.0) -> float:
    """The least extra delay (1 ms steps) at `loop`'s break point that makes the closed loop unstable,
    by bisection below `upper_ms` (which must destabilise; ValueError otherwise)."""
    lo, hi = 0, int(math.ceil(upper_ms))
    if not is_unstable(trim, loop, hi / 1000.0, duration_s):
        raise ValueError(f"{loop}: still stable with {hi} ms of extra delay")
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if is_unstable(trim, loop, mid / 1000.0, duration_s):
            hi = mid
        else:
            lo = mid
    return float(hi)


# --- output ------------------------------------------------------------------------------------


def _fmt(x: float, digits: int = 1) -> str:
    if math.isinf(x):
        return "  > band" if x > 0 else "     —"
    if math.isnan(x):
        return "     —"
    return f"{x:8.{digits}f}"


def format_table(results: tuple[LoopResult, ...]) -> str:
    """The margins as a fixed-width table, one row per loop and fold, goals marked."""
    lines = [f"goals: GM ≥ {GOAL_GAIN_MARGIN_DB:g} dB, PM ≥ {GOAL_PHASE_MARGIN_DEG:g}°, DM ≥ {GOAL_DELAY_MARGIN_MS:g} ms",
             f"{'ESC Hz':>6} {'fold°':>5} {'loop':>5} {'GM dB':>8} {'PM °':>8} {'DM ms':>8} {'fc Hz':>8}  goals"]
    for r in results:
        m = r.margins
        lines.append(f"{r.esc_hz:6g} {r.fold_deg:5g} {r.loop:>5} {_fmt(m.gain_margin_db)} {_fmt(m.phase_margin_deg)} "
                     f"{_fmt(m.delay_margin_ms)} {_fmt(m.crossover_hz, 2)}  {'ok' if m.meets_goals() else 'MISS'}")
    return "\n".join(lines)
