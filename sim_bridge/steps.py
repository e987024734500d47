"""The step suite: offboard position and heading steps from a hover, flown as a real client flies them.

Each case takes off as the experiments do (the pilot, companion/pilot.py: converge, Arm, and a
take-off mission with a hover at the case's start point, sim_bridge/scenarios.py `pre_roll_mission`), folds the arms
with SetFold when the case flies folded, then drives offboard as an offboard program does:
it streams OffboardSetpoint at 50 Hz (the core's offboard timeout is 0.5 s) holding the start
point, switches to offboard with SetOffboard(True), holds 1 s, and changes the streamed target
in one step. A case with a fold during the step sends SetFold 0.2 s after the step.

Start points (all at x = y = 0, heading 0): the x and y steps and the heading steps start from
a 1 m hover. The flyable height is 0–2.3 m (geofence ceiling 2.5 m less its 0.2 m margin), so
the z steps start where the step is flyable and meaningful:

    z +0.5: 1.0 → 1.5 m     z −0.5: 1.0 → 0.5 m
    z +1:   1.0 → 2.0 m     z −1:   1.5 → 0.5 m
    z +2:   0.3 → 2.1 m     z −2:   2.1 → 0.3 m   (clipped to 1.8 m: 0.3 m above the floor,
                                                  0.2 m below the flyable ceiling for overshoot)

Score (`StepResult.metrics`), from the truth of the simulated vehicle's centre frame:
- success: no contact (no touchdown once airborne), no failsafe above warn, no disarm in the
  air (terminate), and the flight ends within `ARRIVE_M` (5 cm) of the target (and, for a
  heading step, within `ARRIVE_YAW_DEG` of the heading);
- settle_s: from the step until the error stays within those tolerances (inf: never);
- max / rms error after settling: over the last `HOLD_S` of the flight (`STEP_WINDOW_S` after
  the step), when any sane step has long arrived;
- overshoot_pct: the farthest the vehicle went past the target along the step, % of the step;
- speed_excess_pct: how far the horizontal speed went over FlightConfig.max_speed_m_s, or the
  vertical speed over max_vertical_speed_m_s, % of the limit (0: within), while the motors ran;
- max_height_m, touchdown speeds and the worst failsafe with its reasons, to see what broke.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from companion import vehicle as vm
from companion.commands import OffboardSetpoint, SetFold, SetOffboard
from companion.control.gains import ControlGains
from companion.flight import FlightConfig, FlightCore, FlightInputs
from companion.messages import ActuatorCommand
from companion.pilot import Phase, Pilot, drive
from companion.safety import Action
from sim_bridge.config import PlantConfig
from sim_bridge.injector import FaultInjector
from sim_bridge.lockstep import LockstepSim, Observation
from sim_bridge.plant import Plant
from sim_bridge.scenarios import CONTROLLERS, FlightWatch, pre_roll_mission
from sim_bridge.world import World

Vec3 = tuple[float, float, float]

STREAM_PERIOD_S = 0.02  # the offboard program's setpoint rate: 50 Hz
SETTLE_S = 1.0  # hover at the start point after the take-off mission
FOLD_SETTLE_S = 1.5  # hover after a SetFold before the step
OFFBOARD_HOLD_S = 1.0  # in offboard, streaming the start point, before the step
FOLD_DURING_AFTER_S = 0.2  # a fold during a step starts this long after the step
STEP_WINDOW_S = 10.0  # flown after the step
HOLD_S = 3.0  # the last seconds of the window: the errors "after settling"
ARRIVE_M = 0.05
ARRIVE_YAW_DEG = 5.0
MAX_OVERSHOOT_PCT = 10.0  # the goals for the nominal airframe
MAX_SPEED_EXCESS_PCT = 10.0
FOLDS_DEG = (0.0, 70.0)


@dataclass(frozen=True, slots=True)
class StepCase:
    """One step: from a hover at `start_w_m` to `target_w_m` and a heading change of `yaw_step_deg`,
    flown at `fold_deg` (SetFold before the step) and, with `fold_during_deg`, folding to it during the step."""

    name: str
    start_w_m: Vec3
    target_w_m: Vec3
    yaw_step_deg: float = 0.0
    fold_deg: float = 0.0
    fold_during_deg: float | None = None
    note: str = ""

    @property
    def step_m(self) -> float:
        return math.dist(self.start_w_m, self.target_w_m)


_Z_STEPS = {  # commanded size → (start height, target height, note)
    0.5: (1.0, 1.5, ""), -0.5: (1.0, 0.5, ""), 1.0: (1.0, 2.0, ""), -1.0: (1.5, 0.5, "starts at 1.5 m"),
    2.0: (0.3, 2.1, "clipped to 1.8 m (flyable 0–2.3 m)"), -2.0: (2.1, 0.3, "clipped to 1.8 m (flyable 0–2.3 m)"),
}


def _fold_tag(case_fold: float, during: float | None) -> str:
    return f"@{case_fold:g}" + (f">{during:g}" if during is not None else "")


def _position_case(axis: str, size: float, fold: float, during: float | None = None) -> StepCase:
    name = f"{axis}{size:+g}{_fold_tag(fold, during)}"
    if axis == "z":
        z0, z1, note = _Z_STEPS[size]
        return StepCase(name, (0.0, 0.0, z0), (0.0, 0.0, z1), 0.0, fold, during, note)
    k = "xy".index(axis)
    target = [0.0, 0.0, 1.0]
    target[k] = size
    return StepCase(name, (0.0, 0.0, 1.0), tuple(target), 0.0, fold, during)  # type: ignore[arg-type]


def _yaw_case(degrees: float, fold: float, during: float | None = None) -> StepCase:
    return StepCase(f"yaw{degrees:+g}{_fold_tag(fold, during)}", (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), degrees, fold, during)


def step_suite(folds_deg: tuple[float, ...] = FOLDS_DEG) -> tuple[StepCase, ...]:
    """Position steps ±0.5 / ±1 / ±2 m on each axis and heading steps ±180°, at each fold; and
    four steps with a fold from 0° to 70° started during them."""
    cases = []
    for fold in folds_deg:
        for axis in "xyz":
            for size in (0.5, -0.5, 1.0, -1.0, 2.0, -2.0):
                cases.append(_position_case(axis, size, fold))
        cases.extend(_yaw_case(d, fold) for d in (180.0, -180.0))
    cases += [_position_case("x", 1.0, 0.0, 70.0), _position_case("z", 1.0, 0.0, 70.0),
              _position_case("z", -0.5, 0.0, 70.0), _yaw_case(180.0, 0.0, 70.0)]
    return tuple(cases)


STEP_CASES: dict[str, StepCase] = {case.name: case for case in step_suite()}


def step_case(name: str) -> StepCase:
    """The case of that name; a ValueError naming the cases for any other."""
    try:
        return STEP_CASES[name]
    except KeyError:
        raise ValueError(f"unknown step case '{name}'; choose one of {', '.join(STEP_CASES)}") from None


@dataclass(frozen=True, slots=True)
class StepResult:
    case: str
    controller: str
    seed: int
    sim_s: float
    wall_s: float
    metrics: dict
    time_s: np.ndarray  # from the step (t = 0), per tick
    position_w_m: np.ndarray  # truth, centre frame
    velocity_w_m_s: np.ndarray
    yaw_rad: np.ndarray

    @property
    def success(self) -> bool:
        return bool(self.metrics["success"])

    def summary(self) -> dict:
        return {"case": self.case, "controller": self.controller, "seed": self.seed, "sim_s": round(self.sim_s, 3),
                "wall_s": round(self.wall_s, 3), "metrics": self.metrics}


def _yaw(q) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class StepPhase(StrEnum):
    """The step program's phases, once the pilot has the vehicle hovering at the start point."""

    FOLD = "fold"  # SetFold sent: waiting for the fold, then FOLD_SETTLE_S
    STREAM = "stream"  # streaming the start point before switching to offboard
    OFFBOARD = "offboard"  # in offboard, holding the start point OFFBOARD_HOLD_S
    STEP = "step"  # the target changed: STEP_WINDOW_S flown


class _StepProgram:
    """The offboard program of one step case (the module docstring), flown in the pilot's FLY phase."""

    def __init__(self, case: StepCase, core: FlightCore) -> None:
        self.case, self.core = case, core
        self.phase: StepPhase | None = None  # None: not started
        self.fold = math.radians(case.fold_deg)
        self.t = math.inf
        self.next_sp = 0.0
        self.target, self.yaw = case.start_w_m, 0.0
        self.step_s = math.inf  # when the step was made
        self.fold_sent = False

    def _stream(self, now: float) -> None:
        if now + 1e-9 >= self.next_sp:
            self.core.command(now, OffboardSetpoint(now, self.target, yaw_rad=self.yaw))
            self.next_sp = now + STREAM_PERIOD_S

    def fly(self, now: float, tel, pilot: Pilot, started: bool) -> None:
        """One tick; `started` False on the tick the pilot hands the vehicle over."""
        core, case = self.core, self.case
        phase = self.phase
        if not started:
            if self.fold > 0.0:
                result = core.command(now, SetFold(self.fold))
                if not result.accepted:
                    pilot.fail(now, "SetFold refused: " + "; ".join(result.reasons), result.reasons)
                    return
                self.phase, self.t = StepPhase.FOLD, math.inf
            else:
                self.phase, self.t = StepPhase.STREAM, now
        elif phase == StepPhase.FOLD:
            if self.t == math.inf and abs(tel.fold_rad - self.fold) < 1e-6:
                self.t = now + FOLD_SETTLE_S
            elif now >= self.t:
                self.phase, self.t = StepPhase.STREAM, now
        if self.phase == StepPhase.STREAM:
            self._stream(now)
            if now >= self.t + 0.1:  # a few setpoints streamed, as PX4 requires before offboard
                result = core.command(now, SetOffboard(True))
                if not result.accepted:
                    pilot.fail(now, "SetOffboard refused: " + "; ".join(result.reasons), result.reasons)
                else:
                    self.phase, self.t = StepPhase.OFFBOARD, now + OFFBOARD_HOLD_S
        elif phase == StepPhase.OFFBOARD:
            if now >= self.t:
                self.phase, self.step_s, self.next_sp = StepPhase.STEP, now, now
                self.target, self.yaw = case.target_w_m, math.radians(case.yaw_step_deg)
            self._stream(now)
        elif phase == StepPhase.STEP:
            self._stream(now)
            if case.fold_during_deg is not None and not self.fold_sent and now >= self.step_s + FOLD_DURING_AFTER_S:
                self.fold_sent = True
                core.command(now, SetFold(math.radians(case.fold_during_deg)))
            if now >= self.step_s + STEP_WINDOW_S:
                pilot.finish(now)


def run_step(case: StepCase | str, controller: str = "asmc", seed: int = 0, *, plant_config: PlantConfig | None = None,
             params: vm.VehicleParams | None = None, gains: ControlGains | None = None,
             flight: FlightConfig | None = None) -> StepResult:
    """Fly one step case in lockstep and score it. Raises ValueError for unknown names."""
    if isinstance(case, str):
        case = step_case(case)
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller '{controller}'; choose one of {', '.join(CONTROLLERS)}")
    params = params or vm.VehicleParams()
    flight = dataclasses.replace(flight or FlightConfig(), controller=controller)
    core = FlightCore(params, gains, flight)
    ground = (case.start_w_m[0], case.start_w_m[1], 0.0)
    pre_roll = pre_roll_mission(ground, case.start_w_m, SETTLE_S)
    config = dataclasses.replace(plant_config or PlantConfig(), seed=seed)
    plant = Plant(params, config, World(), position_w_m=ground)
    program = _StepProgram(case, core)
    pilot = Pilot(take_off=pre_roll)  # converge, arm, the pre-roll; then the step program flies FLY
    watch = FlightWatch()
    rows: list[tuple] = []
    ground_z = plant.centre_position()[2]
    airborne = math.inf

    def fly(now: float, observation: Observation) -> ActuatorCommand:
        nonlocal airborne
        out = core.step(now, FlightInputs(observation.mocap, observation.imu, observation.links))
        tel = out.telemetry
        watch.update(tel, out.events)
        if airborne == math.inf and plant.centre_position()[2] > ground_z + 0.1:
            airborne = now
        up = pilot.phase == Phase.FLY
        drive(pilot, core, now, tel)
        if pilot.phase == Phase.FLY:
            program.fly(now, tel, pilot, started=up)
        if program.step_s < math.inf:
            rows.append((now - program.step_s, *plant.centre_position(), *plant.centre_velocity(), _yaw(plant.attitude_wxyz)))
        return out.actuators

    sim = LockstepSim(plant, fly, injector=FaultInjector((), plant))
    start = time.perf_counter()
    sim.run(90.0, until=lambda: pilot.phase in (Phase.DONE, Phase.FAILED))
    wall = time.perf_counter() - start
    data = np.array(rows) if rows else np.zeros((0, 8))
    where = program.phase if pilot.phase == Phase.FLY and program.phase is not None else pilot.phase
    metrics = score(case, data, plant, watch, flight, airborne, program.step_s,
                    pilot.problem or ("" if pilot.phase == Phase.DONE else f"did not finish (phase {where})"))
    return StepResult(case.name, controller, seed, float(plant.time_s), wall, metrics, data[:, 0], data[:, 1:4],
                      data[:, 4:7], data[:, 7])


def score(case: StepCase, data: np.ndarray, plant: Plant, watch: FlightWatch, flight: FlightConfig,
          airborne_s: float, step_s: float, problem: str = "") -> dict:
    """The step's figures (see the module docstring) from the rows (t, p, v, yaw) after the step."""
    touchdowns = [(t, v) for t, v in plant.touchdowns if t > airborne_s]
    metrics: dict = {"case": case.name, "step_m": case.step_m, "yaw_step_deg": case.yaw_step_deg,
                     "touchdowns": [[round(t - step_s, 3) if math.isfinite(step_s) else t, round(v, 3)] for t, v in touchdowns],
                     **watch.summary()}
    if math.isfinite(step_s) and metrics["failsafe_at_s"] is not None:
        metrics["failsafe_at_s"] = round(metrics["failsafe_at_s"] - step_s, 3)
    if metrics["disarmed_in_air_s"] is not None and math.isfinite(step_s):
        metrics["disarmed_in_air_s"] = round(metrics["disarmed_in_air_s"] - step_s, 3)
    if len(data) == 0:
        metrics.update(success=False, within_limits=False, problem=problem or "the step was never flown")
        return metrics
    t, p, v, yaw = data[:, 0], data[:, 1:4], data[:, 4:7], data[:, 7]
    target = np.asarray(case.target_w_m)
    err = np.linalg.norm(p - target, axis=1)
    yaw_target = math.radians(case.yaw_step_deg)
    yaw_err = np.degrees(np.abs(np.remainder(yaw - yaw_target + math.pi, 2.0 * math.pi) - math.pi))
    inside = (err <= ARRIVE_M) & (yaw_err <= ARRIVE_YAW_DEG)
    outside = np.nonzero(~inside)[0]
    settle = 0.0 if len(outside) == 0 else (math.inf if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1]))
    hold = t >= t[-1] - HOLD_S
    step = target - np.asarray(case.start_w_m)
    if case.step_m > 0.0:
        direction = step / np.linalg.norm(step)
        overshoot = max(0.0, float(((p - target) @ direction).max())) / case.step_m * 100.0
    else:
        # Heading: how far past the new heading the vehicle turned, along the turn it was asked for
        # (the heading unwrapped from the start, so a turn through ±180° is one continuous angle).
        turned = np.degrees(np.unwrap(yaw)) * math.copysign(1.0, case.yaw_step_deg)
        overshoot = max(0.0, float(turned.max()) - abs(case.yaw_step_deg)) / abs(case.yaw_step_deg) * 100.0
    powered = t < (metrics["disarmed_in_air_s"] if metrics["disarmed_in_air_s"] is not None else math.inf)
    powered[0] = True
    speed_xy = np.hypot(v[powered, 0], v[powered, 1])  # while the motors run (a fall after a terminate is not flown)
    speed_z = np.abs(v[powered, 2])
    excess = float(max(speed_xy.max() / flight.max_speed_m_s, speed_z.max() / flight.max_vertical_speed_m_s)) - 1.0
    final_err, final_yaw_err = float(err[-1]), float(yaw_err[-1])
    terminated = metrics["disarmed_in_air_s"] is not None
    contact = bool(touchdowns)
    failsafe_ok = Action[watch.failsafe.upper()] <= Action.WARN
    arrived = final_err <= ARRIVE_M and final_yaw_err <= ARRIVE_YAW_DEG
    success = not problem and not contact and failsafe_ok and not terminated and arrived
    metrics.update(
        success=bool(success), final_err_m=final_err, final_yaw_err_deg=final_yaw_err, settle_s=settle,
        max_err_hold_m=float(err[hold].max()), rms_err_hold_m=float(np.sqrt(np.mean(err[hold] ** 2))),
        overshoot_pct=overshoot, max_speed_xy_m_s=float(speed_xy.max()), max_speed_z_m_s=float(speed_z.max()),
        speed_excess_pct=max(0.0, excess * 100.0), max_height_m=float(p[:, 2].max()),
        contact=contact, terminated=terminated, problem=problem)
    metrics["within_limits"] = bool(success and overshoot <= MAX_OVERSHOOT_PCT and metrics["speed_excess_pct"] <= MAX_SPEED_EXCESS_PCT)
    metrics["failure"] = describe_failure(metrics)
    return metrics


def describe_failure(m: dict) -> str:
    """One line on what went wrong ('' for a clean step within the limits)."""
    parts = []
    if m.get("problem"):
        parts.append(m["problem"])
    if m.get("failsafe", "none") not in ("none", "warn"):
        reasons = "; ".join(m.get("failsafe_reasons") or ())
        parts.append(f"failsafe {m['failsafe']} at {m['failsafe_at_s']} s ({reasons})")
    if m.get("terminated"):
        parts.append(f"disarmed in the air at {m['disarmed_in_air_s']} s")
    if m.get("touchdowns"):
        parts.append("touchdown " + ", ".join(f"{v:.1f} m/s at {t} s" for t, v in m["touchdowns"]))
    if "final_err_m" in m:
        if m["final_err_m"] > ARRIVE_M or m["final_yaw_err_deg"] > ARRIVE_YAW_DEG:
            parts.append(f"ends {m['final_err_m'] * 100:.1f} cm / {m['final_yaw_err_deg']:.1f}° from the target")
        if m["overshoot_pct"] > MAX_OVERSHOOT_PCT:
            parts.append(f"overshoot {m['overshoot_pct']:.0f} %")
        if m["speed_excess_pct"] > MAX_SPEED_EXCESS_PCT:
            parts.append(f"speed {m['max_speed_xy_m_s']:.2f} m/s horizontal, {m['max_speed_z_m_s']:.2f} m/s vertical "
                         f"(+{m['speed_excess_pct']:.0f} % over the limit)")
        if parts:
            parts.append(f"max height {m['max_height_m']:.2f} m")
    return "; ".join(parts)
