"""The paper's four experiments (§IV), flown in lockstep by the real FlightCore.

A scenario is a shipped mission (`deploy/missions/NAME.yaml`, what the vehicle is told) and a
world (`deploy/worlds/NAME.toml`, what the simulator knows: payload masses, walls, where the
vehicle starts). The vehicle starts on the floor and the pilot (companion/pilot.py) flies it: it arms once its estimate has converged,
takes off and settles at the experiment's start point, and then the experiment's mission
starts; its time 0 is the paper's time 0. The controller is never told a payload's mass.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion import vehicle as vm
from companion.control.gains import ControlGains
from companion.flight import FlightConfig, FlightCore, FlightInputs
from companion.messages import ActuatorCommand, EventKind, LinkStatus, Mode
from companion.mission import Mission, load_mission
from companion.mission.schema import Goto, Hover, Takeoff
from companion.pilot import Phase, Pilot, drive
from companion.safety import Action
from sim_bridge.config import PlantConfig
from sim_bridge.injector import FaultInjector
from sim_bridge.lockstep import LockstepSim, Observation
from sim_bridge.plant import Plant
from sim_bridge.worldfile import WorldFile, load_world

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
SCENARIOS = ("hover-morph", "circle-morph", "grasp", "traverse-gap")
CONTROLLERS = ("asmc", "asmc-nodob", "pid")
SETTLE_S = 3.0  # hover at the start point before the experiment begins


@dataclass(frozen=True, slots=True)
class ScenarioLog:
    """Per tick, from the experiment's start (t ≥ 0) and the pre-roll before it (t < 0)."""

    time_s: np.ndarray
    position_w_m: np.ndarray  # truth, centre frame
    estimate_w_m: np.ndarray  # what the flight core believed
    setpoint_w_m: np.ndarray
    fold_rad: np.ndarray  # truth
    fold_command_rad: np.ndarray
    mass_estimate_kg: np.ndarray
    force_disturbance_w_n: np.ndarray
    torque_disturbance_b_nm: np.ndarray
    events: tuple[tuple[float, str], ...]  # plant events (grasp, release), experiment time


@dataclass(frozen=True, slots=True)
class ScenarioResult:
    scenario: str
    controller: str
    seed: int
    sim_s: float
    wall_s: float
    metrics: dict
    log: ScenarioLog
    watch: "FlightWatch | None" = None  # failsafes and disarms seen in flight

    def summary(self) -> dict:
        return {"scenario": self.scenario, "controller": self.controller, "seed": self.seed,
                "sim_s": round(self.sim_s, 3), "wall_s": round(self.wall_s, 3), "metrics": self.metrics}


def scenario_files(name: str) -> tuple[Path, Path]:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario '{name}'; choose one of {', '.join(SCENARIOS)}")
    return DEPLOY / "missions" / f"{name}.yaml", DEPLOY / "worlds" / f"{name}.toml"


def load_scenario(name: str) -> tuple[Mission, WorldFile]:
    mission_path, world_path = scenario_files(name)
    return load_mission(mission_path.read_text(), str(mission_path)), load_world(str(world_path))


def _pre_roll(world: WorldFile) -> tuple[tuple[float, float, float], Mission]:
    """Where the vehicle waits on the floor, and the take-off that brings it to the start point."""
    ground = world.ground_position_m()
    return ground, pre_roll_mission(ground, world.start_position_m)


def pre_roll_mission(ground_w_m, start_w_m, settle_s: float = SETTLE_S) -> Mission:
    """Take off from `ground_w_m` (to at least 0.5 m), go to `start_w_m` and hover `settle_s` there."""
    sx, sy, sz = start_w_m
    cruise = max(sz, 0.5)
    steps = [Takeoff(cruise, 0.5)]
    if (ground_w_m[0], ground_w_m[1], cruise) != (sx, sy, sz):
        steps.append(Goto((sx, sy, sz), 0.4, 1.0))
    steps.append(Hover(settle_s))
    return Mission("pre-roll", tuple(steps))


_ACTIONS = {action.label: action for action in Action}
_SERIOUS = ("emergency", "alert", "critical", "error", "warning")
_AIRBORNE = ("takeoff", "mission", "hold", "land", "offboard", "descend")
_TOUCHDOWNS = (EventKind.LANDED, EventKind.TOUCHED_DOWN)  # the core's disarms on the floor


class FlightWatch:
    """What went wrong in a flight, from the flight core's telemetry tick by tick: the worst
    failsafe action (and its reasons, when it was first raised) and a disarm in the air
    (terminate, kill, or a touchdown detector that fired)."""

    def __init__(self) -> None:
        self.worst = Action.NONE
        self.worst_reasons: tuple[str, ...] = ()
        self.worst_at_s = math.nan
        self.disarmed_in_air_s: float | None = None
        self.events: list[str] = []  # the first warnings and worse the core sent
        self._mode = "disarmed"

    def update(self, telemetry, events=()) -> None:
        for event in events:
            if event.severity in _SERIOUS and len(self.events) < 12:
                self.events.append(f"{event.time_s:.2f} s {event.severity}: {event.text}")
        action = _ACTIONS.get(telemetry.failsafe, Action.NONE)
        if action > self.worst:
            self.worst, self.worst_reasons, self.worst_at_s = action, telemetry.failsafe_reasons, telemetry.time_s
        if telemetry.mode == Mode.DISARMED and self._mode in _AIRBORNE and self.disarmed_in_air_s is None \
                and not any(event.kind in _TOUCHDOWNS for event in events):
            self.disarmed_in_air_s = telemetry.time_s  # not a touchdown the core detected: terminate or kill
        self._mode = telemetry.mode

    @property
    def failsafe(self) -> str:
        return self.worst.label

    def summary(self) -> dict:
        return {"failsafe": self.worst.label, "failsafe_reasons": list(self.worst_reasons),
                "failsafe_at_s": None if math.isnan(self.worst_at_s) else self.worst_at_s,
                "disarmed_in_air_s": self.disarmed_in_air_s, "events": list(self.events)}


# What the simulated Arduino reports in-process when no injector plays it: a healthy link and a charged 3S pack.
SIM_LINKS = LinkStatus(battery_v=12.4)


def run_scenario(name: str, controller: str = "asmc", seed: int = 0, *, plant_config: PlantConfig | None = None,
                 params: vm.VehicleParams | None = None, gains: ControlGains | None = None,
                 flight: FlightConfig | None = None) -> ScenarioResult:
    """Fly one experiment and measure it. Raises ValueError for unknown names."""
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller '{controller}'; choose one of {', '.join(CONTROLLERS)}")
    mission, world = load_scenario(name)
    params = params or vm.VehicleParams()
    core = FlightCore(params, gains, dataclasses.replace(flight or FlightConfig(), controller=controller))
    errors = core.check_mission(mission)
    if errors:
        raise ValueError("\n".join(str(e) for e in errors))
    ground, pre_roll = _pre_roll(world)
    config = plant_config or PlantConfig(seed=seed, mismatch=world.mismatch)
    plant = Plant(params, dataclasses.replace(config, seed=seed), world.world(), position_w_m=ground, yaw_rad=world.start_yaw_rad)
    rows: list[tuple] = []
    # Converge, arm, take off to the start point (the pre-roll), then the experiment for its duration.
    pilot = Pilot(mission, take_off=pre_roll, mission_s=world.duration_s)
    watch = FlightWatch()

    def fly(now: float, observation: Observation) -> ActuatorCommand:
        out = core.step(now, FlightInputs(observation.mocap, observation.imu, observation.links))
        watch.update(out.telemetry, out.events)
        drive(pilot, core, now, out.telemetry)
        if pilot.phase == Phase.FAILED:
            raise RuntimeError("\n".join(pilot.reasons) or pilot.problem)
        if pilot.flying:
            c = out.telemetry.control
            rows.append((now, *plant.centre_position(), *out.telemetry.setpoint_w_m, plant.fold_rad, out.telemetry.fold_command_rad,
                         c.mass_estimate_kg if c else math.nan, *(c.force_disturbance_w_n if c else (math.nan,) * 3),
                         *(c.torque_disturbance_b_nm if c else (math.nan,) * 3), *out.telemetry.estimate.position_w_m))
        return out.actuators

    # The injector plays the board and the links as the daemon would see them (battery, servo
    # feedback, serial age): sim_bridge/faults.py. No faults here.
    sim = LockstepSim(plant, fly, injector=FaultInjector((), plant))
    start = time.perf_counter()
    sim.run(60.0 + world.duration_s, until=lambda: pilot.phase == Phase.DONE)
    wall = time.perf_counter() - start
    if pilot.phase != Phase.DONE:
        worst = f"; worst failsafe {watch.failsafe}: {'; '.join(watch.worst_reasons)}" if watch.worst > Action.WARN else ""
        raise RuntimeError(f"scenario '{name}' did not finish (phase {pilot.phase} at {plant.time_s:.1f} s{worst})")
    data = np.array(rows)
    t0 = pilot.flight_start_s
    log = ScenarioLog(time_s=data[:, 0] - t0, position_w_m=data[:, 1:4], setpoint_w_m=data[:, 4:7],
                      fold_rad=data[:, 7], fold_command_rad=data[:, 8], mass_estimate_kg=data[:, 9],
                      force_disturbance_w_n=data[:, 10:13], torque_disturbance_b_nm=data[:, 13:16],
                      estimate_w_m=data[:, 16:19],
                      events=tuple((t - t0, e) for t, e in plant.events))
    metrics = METRICS[name](log, plant, world, params)
    return ScenarioResult(name, controller, seed, float(plant.time_s), wall, metrics, log, watch)


# --- metrics --------------------------------------------------------------------------


def _errors(log: ScenarioLog, from_s: float) -> np.ndarray:
    mask = log.time_s >= from_s
    return np.linalg.norm(log.position_w_m[mask] - log.setpoint_w_m[mask], axis=1)


def _hover_morph(log, plant, world, params) -> dict:
    e = _errors(log, 2.0)
    return {"max_pos_err_m": float(e.max()), "rms_pos_err_m": float(np.sqrt(np.mean(e**2)))}


def _circle_morph(log, plant, world, params) -> dict:
    e = _errors(log, 5.0)
    return {"max_track_err_m": float(e.max()), "rms_track_err_m": float(np.sqrt(np.mean(e**2)))}


def _event_time(log: ScenarioLog, word: str) -> float | None:
    return next((t for t, e in log.events if e.startswith(word) and t >= 0.0), None)


def _settle(t: np.ndarray, err: np.ndarray, after: float, until: float, band: float = 0.03) -> float:
    """Seconds after `after` until |err| stays within `band` (up to `until`)."""
    mask = (t >= after) & (t < until)
    tt, ee = t[mask], np.abs(err[mask])
    outside = np.nonzero(ee > band)[0]
    if len(outside) == 0:
        return 0.0
    last = outside[-1]
    if last == len(ee) - 1:
        return math.inf
    return float(tt[last + 1] - after)


def _grasp(log, plant, world, params) -> dict:
    t = log.time_s
    ez = log.position_w_m[:, 2] - log.setpoint_w_m[:, 2]
    grasped, released = _event_time(log, "grasped"), _event_time(log, "released")
    metrics: dict = {"grasped": grasped is not None, "released": released is not None,
                     "grasp_time_s": grasped, "release_time_s": released}
    events = [(k, v) for k, v in (("grasp", grasped), ("release", released)) if v is not None]
    peaks, settles = [], []
    for k, (label, at) in enumerate(events):
        until = events[k + 1][1] if k + 1 < len(events) else t[-1] + 1e-9
        window = (t >= at) & (t < min(until, at + 3.0))
        peaks.append(float(np.abs(ez[window]).max()) if window.any() else math.nan)
        settles.append(_settle(t, ez, at, until))
        metrics[f"alt_err_peak_{label}_m"] = peaks[-1]
        metrics[f"alt_settle_{label}_s"] = settles[-1]
    metrics["alt_err_peak_m"] = max(peaks) if peaks else math.nan
    metrics["alt_settle_s"] = max(settles) if settles else math.nan
    exy = np.linalg.norm(log.position_w_m[t >= 0.0, :2] - log.setpoint_w_m[t >= 0.0, :2], axis=1)
    metrics["max_xy_err_m"] = float(exy.max())
    if grasped is not None and released is not None:
        true_mass = plant.vehicle_mass_kg + sum(p.mass_kg for p in world.payload)
        # With thrust that is not the model's (k_f × s beyond the world's own airframe, as the
        # robustness campaign draws it), the adaptation can only identify m / s: the thrust it
        # believes it commands is 1/s of what the rotors give. Score against that.
        true_mass *= world.mismatch.thrust_scale / plant.config.mismatch.thrust_scale
        window = (t >= released - 5.0) & (t < released)
        metrics["mass_estimate_err"] = float(np.mean(np.abs(log.mass_estimate_kg[window] - true_mass)) / true_mass)
    else:
        metrics["mass_estimate_err"] = math.nan
    return metrics


def _traverse(log, plant, world, params) -> dict:
    wall = world.wall[0]
    direction = np.array([math.cos(wall.normal_rad), math.sin(wall.normal_rad)])
    progress = (log.position_w_m[-1, :2] - np.array(wall.gap_centre_m[:2])) @ direction
    return {"contacts": len(plant.contacts.contacts), "min_clearance_m": float(plant.contacts.min_clearance_m),
            "passed": bool(progress > 0.3), "max_fold_deg": float(np.degrees(log.fold_rad.max()))}


METRICS = {"hover-morph": _hover_morph, "circle-morph": _circle_morph, "grasp": _grasp, "traverse-gap": _traverse}
