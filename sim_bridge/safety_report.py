"""Fly every fault in lockstep and measure what the vehicle did: `mq-sim safety-report`.

For each case of `CASES` the real FlightCore flies the simulated airframe in the in-process
lockstep runner (sim_bridge/lockstep.py) with a simulated ground station, the board and a
battery (sim_bridge/faults.py): it arms on the floor, takes off to 1 m, settles, and then
the case's setup runs (a hover, a mission, an offboard program, a carried box) and its fault
is injected. The run ends once the vehicle is on the floor and disarmed; a failsafe that
only holds or warns is followed by a pilot's Land, so every case ends with a touchdown.

What is measured, from the flight, never typed by hand:
- detection: injection → the first tick whose telemetry lists the expected failsafe reason;
- onset: the first tick at which the expected rule's trigger (companion/safety.py
  FAILSAFE_RULES) holds, so the machine's own hold-off can be checked: detection − onset ≤
  the rule's delay (plus a tick);
- reaction: injection → the first motor command that differs from what the vehicle would
  have commanded without the failsafe. A twin flight with the same seed and the same fault,
  with that one rule disabled by its threshold, is bit-identical until the failsafe acts, so
  the first different command (exact comparison) is the failsafe's; for a terminate it is the
  first command that stops the motors;
- the action reached (the highest failsafe action after injection), the touchdown speed
  (the plant's own touchdown record), how far the vehicle got outside the geofence (truth),
  and the event text the pilot saw.

`deploy/SAFETY.md` carries the table between `<!-- measured:begin -->` and
`<!-- measured:end -->`; `write_document` replaces only that block, `check_document` says
whether it is stale (rows compared within tolerance), as tests/test_faults.py does.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from companion import vehicle as vm
from companion.commands import Land, OffboardSetpoint, SetFold, SetOffboard, StartMission
from companion.flight import FlightConfig, FlightCore, FlightInputs, FlightOutputs
from companion.messages import ActuatorCommand, EventKind, Mode
from companion.mission.schema import Goto, Hover, Mission
from companion.pilot import Phase, Pilot, drive
from companion.safety import FAILSAFE_RULES, Action, SafetyConfig, geofence_excess_m
from sim_bridge import faults as fl
from sim_bridge.injector import FaultInjector
from sim_bridge.config import PlantConfig
from sim_bridge.lockstep import LockstepSim, Observation
from sim_bridge.plant import Plant
from sim_bridge.world import World

DOC = Path(__file__).resolve().parents[1] / "deploy" / "SAFETY.md"
BEGIN, END = "<!-- measured:begin -->", "<!-- measured:end -->"
TICK_S = 1.0 / 400.0  # the loop's period (the lockstep runner's default controller rate)
# The failsafe machine may run slower than the loop (companion/flight.py SAFETY_PERIOD_S): a
# trigger is seen at its next evaluation, so a detection may lag the trigger by one of its periods.
try:
    from companion.flight import SAFETY_PERIOD_S as _SAFETY_PERIOD_S
except ImportError:  # evaluated every tick
    _SAFETY_PERIOD_S = TICK_S
SAFETY_TICK_S = max(TICK_S, _SAFETY_PERIOD_S)
SETTLE_S = 2.0  # hover after the take-off before the setup starts
CAP_S = 30.0  # after injection: a run that has not landed by then is stopped (and fails its checks)
PILOT_LAND_S = 3.0  # a hold or warn is flown this long before the pilot commands Land
HOVER_W_M = (0.0, 0.0, 1.0)
FENCE_INSET_M = 0.3  # the fence case hovers this far inside the geofence's +x face
RULES = {rule.name: rule for rule in FAILSAFE_RULES}


@dataclass(frozen=True, slots=True)
class Case:
    """One fault flown in one setup, and the failsafe rule that must catch it."""

    name: str
    fault: fl.Fault  # `at_s` relative to the setup's start
    rule: str  # the FAILSAFE_RULES name documented for it
    setup: str = "hover"  # hover | mission | offboard | carry | fence | fold
    also: tuple[str, ...] = ()  # other rules whose reasons are an acceptable detection (same action)
    budget: Callable[[SafetyConfig], float] | None = None  # injection → detection allowed (None: physical onset)
    note: str = ""

    @property
    def rules(self) -> tuple[str, ...]:
        return (self.rule,) + self.also

    @property
    def action(self) -> Action:
        return RULES[self.rule].action


_MOCAP = PlantConfig().mocap
_IMU = PlantConfig().imu


def _disable(rule: str, c: SafetyConfig) -> SafetyConfig:
    """`c` with one rule made unable to trigger (for the reaction-time twin); None if it cannot be."""
    big = 1e6
    table = {
        "mocap_lost": dict(mocap_timeout_s=big),
        "mocap_jump": dict(mocap_jump_poses=10**9),
        "imu_lost": dict(imu_timeout_s=big),
        "imu_lost_long": dict(imu_terminate_s=big, imu_timeout_s=big),
        "serial_lost": dict(serial_timeout_s=big),
        "ground_link_lost": dict(ground_link_timeout_s=big),
        "ground_link_lost_in_mission": dict(ground_link_timeout_s=big),
        "offboard_lost": dict(offboard_timeout_s=big),
        "geofence": dict(geofence_margin_m=-big),  # a fence a million metres away (also the flyable volume)
        "geofence_hard": dict(geofence_hard_margin_m=big),
        "battery_low": dict(battery_low_v=c.battery_critical_v + 1e-3),
        "battery_critical": dict(battery_critical_v=0.0),
        "estimator_diverged": dict(estimator_position_error_m=big, estimator_attitude_error_rad=big,
                                   estimator_max_speed_m_s=big),
        "fold_servo": dict(fold_error_rad=big),
        "payload_lost": dict(payload_drop_fraction=big),
        "saturation": dict(saturation_delay_s=big),
    }
    return replace(c, **table[rule]) if rule in table else None


CASES: tuple[Case, ...] = (
    Case("mocap dropout", fl.MocapDropout(1.0), "mocap_lost", budget=lambda c: c.mocap_timeout_s),
    Case("mocap jump", fl.MocapJump(1.0, offset_w_m=(0.5, 0.0, 0.0)), "mocap_jump",
         budget=lambda c: _MOCAP.latency_s + c.mocap_jump_poses / _MOCAP.rate_hz),
    Case("IMU gap (0.2 s)", fl.ImuDropout(1.0, 0.2), "imu_lost", budget=lambda c: c.imu_timeout_s,
         note="shorter than imu_terminate_s: the vehicle lands on the motion capture"),
    Case("IMU dropout", fl.ImuDropout(1.0), "imu_lost_long", also=("imu_lost",), budget=lambda c: c.imu_terminate_s),
    Case("IMU NaN (in-process only)", fl.ImuNan(1.0, 0.05), "not_finite", budget=lambda c: 0.0),
    Case("serial cut (cable off)", fl.SerialCut(1.0, 1.0), "imu_lost_long", also=("imu_lost", "serial_lost"),
         budget=lambda c: c.imu_terminate_s,
         note="the IMU samples travel on the serial link: IMU lost (land) is seen first, then the link (land); the"
              " board's watchdog has stopped the motors at 75 ms, and at imu_terminate_s the core stops them too"),
    Case("serial gap (0.2 s)", fl.SerialCut(1.0, 0.2, direction="up"), "serial_lost", also=("imu_lost",),
         budget=lambda c: c.serial_timeout_s,
         note="only the board's frames stop (commands still reach it): the vehicle lands on the motion capture"),
    Case("serial cut (commands lost)", fl.SerialCut(1.0, 1.0, direction="down"), "arduino_watchdog",
         budget=lambda c: 0.075 + 0.1,
         note="the board's watchdog stops the motors at 75 ms and reports it in its 10 Hz status"),
    Case("ground link loss", fl.GroundLinkLoss(1.0), "ground_link_lost", budget=lambda c: c.ground_link_timeout_s),
    Case("ground link loss in a mission", fl.GroundLinkLoss(1.0), "ground_link_lost_in_mission", setup="mission",
         budget=lambda c: c.ground_link_timeout_s),
    Case("offboard setpoints stop", fl.OffboardStop(1.0), "offboard_lost", setup="offboard",
         budget=lambda c: c.offboard_timeout_s),
    Case("gust toward the geofence", fl.GeofencePush(1.0, 1.0, wind_w_m_s=(10.0, 0.0, 0.0)), "geofence", setup="fence",
         note="a 1 s, 10 m/s gust from 0.3 m inside the fence (14 m/s is more than the tilt limit can resist)"),
    Case("battery low", fl.BatteryLow(1.0, sag_v=1.0), "battery_low",
         budget=lambda c: c.battery_delay_s + 0.1),
    Case("battery critical", fl.BatteryCritical(1.0, sag_v=1.6), "battery_critical",
         budget=lambda c: c.battery_delay_s + 0.1),
    Case("fold servo stall", fl.ServoStall(1.0), "fold_servo", setup="fold"),
    Case("payload drop", fl.PayloadDrop(6.0), "payload_lost", setup="carry"),
    Case("weak rotor", fl.RotorWeak(1.0, rotor=0, thrust_scale=0.22), "saturation",
         note="the motor can no longer carry its quarter of the weight (at 20 % the vehicle falls: touchdown 2 m/s)"),
    Case("estimator divergence (gyro bias step)", fl.EstimatorDivergence(1.0, gyro_bias_b_rad_s=(0.0, 0.0, 8.0)),
         "estimator_diverged"),
)
CASE_NAMES = tuple(case.name for case in CASES)


# --- one flight ------------------------------------------------------------------------------


@dataclass(slots=True)
class Flight:
    """What one run recorded (times are simulated seconds)."""

    inject_s: float = math.nan
    end_s: float = math.nan
    ticks: list = field(default_factory=list)  # (time_s, rotors, armed) from injection on
    detect_s: float = math.nan
    onset_s: float = math.nan
    reached: Action = Action.NONE
    modes: list = field(default_factory=list)  # (time_s, mode) at each change
    events: list = field(default_factory=list)  # the core's Events
    touchdowns: tuple = ()
    outside_m: float = 0.0
    landed: bool = False
    plant_events: tuple = ()
    fault_log: tuple = ()


def _health(core: FlightCore, now: float):
    return core.health(now)


def _offboard_setpoint(t: float, centre) -> OffboardSetpoint:
    """An offboard program sweeping ±0.3 m along x at up to 0.15 m/s, 50 times a second."""
    w = 0.5
    return OffboardSetpoint(t, (centre[0] + 0.3 * math.sin(w * t), centre[1], centre[2]),
                            (0.3 * w * math.cos(w * t), 0.0, 0.0))


def _patrol() -> Mission:
    return Mission("patrol", (Goto((0.5, 0.0, 1.0), 0.4, 1.0), Hover(8.0), Goto((0.0, 0.0, 1.0), 0.4, 1.0), Hover(1.0)))


def fly(case: Case, seed: int = 0, params: vm.VehicleParams | None = None, *, safety: SafetyConfig | None = None,
        with_fault: bool = True, stop_s: float | None = None,
        on_tick: Callable[[FlightOutputs, Plant], None] | None = None) -> Flight:
    """Fly `case` once. `safety` replaces the core's thresholds (the twin); `stop_s` ends the
    run at that simulated time; `on_tick(outputs, plant)` sees every tick (the tests log it)."""
    from sim_bridge.scenarios import _pre_roll, load_scenario

    params = params or vm.VehicleParams()
    flight_config = FlightConfig()
    if safety is not None:
        flight_config = replace(flight_config, safety=safety)
    cfg = flight_config.safety
    core = FlightCore(params, None, flight_config)
    mission = None
    start = (0.0, 0.0, 0.0)
    world_obj = None
    mismatch = None
    if case.setup == "carry":
        mission, world = load_scenario("grasp")
        start, pre_roll = _pre_roll(world)
        world_obj, mismatch = world.world(), world.mismatch
    elif case.setup == "fence":
        start = (flight_config.geofence_max_w_m[0] - FENCE_INSET_M, 0.0, 0.0)
    plant_config = PlantConfig(seed=seed) if mismatch is None else PlantConfig(seed=seed, mismatch=mismatch)
    plant = Plant(params, plant_config, world_obj or World(), position_w_m=start)
    injector = FaultInjector((), plant, ground_station=True)
    rec = Flight()
    rules = [RULES[name] for name in case.rules]
    state = {"setup": False, "landed_at": math.inf, "land_sent": False,
             "next_sp": 0.0, "mode": None, "t_setup": 0.0, "since": None}
    # Converge (and pass the arming checks), arm, take off to 1 m and settle; the grasp experiment's
    # own take-off to its start point for the carried box. Then the case's setup flies (FLY).
    pilot = Pilot(take_off=pre_roll, settle_s=0.0) if case.setup == "carry" else \
        Pilot(take_off=HOVER_W_M[2], settle_s=SETTLE_S)
    hover = (start[0], start[1], HOVER_W_M[2])
    lo, hi = flight_config.geofence_min_w_m, flight_config.geofence_max_w_m

    def controller(now: float, obs: Observation) -> ActuatorCommand:
        flying = pilot.phase == Phase.FLY
        if flying and case.setup == "offboard" and now >= state["next_sp"] and not (
                with_fault and injector.offboard_stopped(now)):
            core.command(now, _offboard_setpoint(now - state["t_setup"], hover))
            state["next_sp"] = now + 0.02  # a 50 Hz offboard program
        out = core.step(now, FlightInputs(obs.mocap, obs.imu, obs.links))
        tel = out.telemetry
        for event in out.events:
            rec.events.append(event)
        if tel.mode != state["mode"]:
            state["mode"] = tel.mode
            rec.modes.append((now, tel.mode))
        drive(pilot, core, now, tel, check_arming=True)
        if not flying and pilot.phase == Phase.FLY:
            _start_setup(now)
        if not math.isnan(rec.inject_s) and now >= rec.inject_s - 1e-9:
            _measure(now, out, tel)
        if on_tick is not None:
            on_tick(out, plant)
        return out.actuators

    def _start_setup(now: float) -> None:
        if case.setup == "mission":
            core.command(now, StartMission(_patrol()))
        elif case.setup == "offboard":
            state["t_setup"] = now
            core.command(now, _offboard_setpoint(0.0, hover))
            state["next_sp"] = now + 0.02
            core.command(now, SetOffboard(True))
        elif case.setup == "carry":
            core.command(now, StartMission(mission))
        rec.inject_s = now + case.fault.at_s
        if with_fault:
            injector.add(replace(case.fault, at_s=rec.inject_s))

    def _measure(now: float, out: FlightOutputs, tel) -> None:
        act = out.actuators
        rec.ticks.append((now, act.rotor_speed_rad_s, act.armed))
        if case.setup == "fold" and not state["setup"] and now >= rec.inject_s + 0.2:
            state["setup"] = True
            core.command(now, SetFold(math.radians(40.0)))  # the stalled servo will not follow
        if math.isnan(rec.onset_s) and with_fault:
            # Since when the trigger has held without a break (read after the tick); at the
            # detection that is the onset the rule's hold-off counts from.
            health = _health(core, now)
            if any(rule.trigger(health, cfg) is not None for rule in rules):
                if state["since"] is None:
                    state["since"] = now
            else:
                state["since"] = None
        if math.isnan(rec.detect_s) and _matches(case, tel):
            rec.detect_s = now
            rec.onset_s = state["since"] if state["since"] is not None else now
        action = Action[tel.failsafe.upper()] if tel.failsafe else Action.NONE
        rec.reached = max(rec.reached, action)
        # The pilot lands once a hold or a warning has been flown a while (or the mission is done).
        if not state["land_sent"] and tel.mode in (Mode.HOLD, Mode.OFFBOARD, Mode.IDLE):
            since = rec.detect_s if not math.isnan(rec.detect_s) else rec.inject_s + 5.0
            if now >= since + PILOT_LAND_S and (case.setup != "mission" or tel.mode == Mode.HOLD):
                core.command(now, Land())
                state["land_sent"] = True
        if not tel.armed and state["landed_at"] == math.inf and plant.on_ground:
            state["landed_at"] = now
        if tel.armed and state["landed_at"] != math.inf:
            state["landed_at"] = math.inf

    def until() -> bool:
        now = plant.time_s
        if stop_s is not None and now >= stop_s:
            return True
        return now >= state["landed_at"] + 1.0 or (not math.isnan(rec.inject_s) and now >= rec.inject_s + CAP_S)

    sim = LockstepSim(plant, controller, injector=injector)
    traj = sim.run(120.0, until=until)
    rec.end_s = plant.time_s
    rec.landed = state["landed_at"] < math.inf
    rec.touchdowns = tuple((t, v) for t, v in plant.touchdowns if t >= rec.inject_s)
    mask = traj.time_s >= rec.inject_s
    rec.outside_m = max((geofence_excess_m(tuple(p), lo, hi, 0.0) for p in traj.position_w_m[mask]), default=0.0)
    rec.plant_events = tuple(plant.events)
    rec.fault_log = tuple(injector.log)
    return rec




_unknown = sorted({n for case in CASES for n in case.rules} - set(RULES))
if _unknown:  # a rule renamed in companion/safety.py: say so at once, not as a never-detected fault
    raise RuntimeError(f"sim_bridge/safety_report.py: no such failsafe rule: {_unknown}")


def _matches(case: Case, tel) -> bool:
    """One of the case's rules is active (the core names its active rules in telemetry)."""
    return any(name in tel.failsafe_rules for name in case.rules)


# --- the measured outcome --------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Outcome:
    """One row of the measured table (times in seconds from injection; NaN: never)."""

    case: str
    fault: str
    rule: str
    documented_delay: str
    documented_action: str
    detection_s: float
    onset_s: float  # the trigger first held (from injection)
    reaction_s: float  # the first motor command the failsafe changed (NaN: none, e.g. a warning)
    reached: str
    touchdown_m_s: float  # the fastest touchdown after injection (NaN: none)
    outside_m: float  # the farthest the vehicle got outside the geofence
    event: str  # the failsafe event the pilot saw
    landed: bool  # on the floor and disarmed at the end
    budget_s: float  # injection → detection allowed (NaN: the onset is physical)
    rule_delay_s: float

    def row(self) -> dict:
        return dataclasses.asdict(self)


def measure(case: Case, seed: int = 0, params: vm.VehicleParams | None = None,
            on_tick: Callable[[FlightOutputs, Plant], None] | None = None) -> tuple[Outcome, Flight]:
    """Fly `case`, and (for an action that changes the motors) its twin, and measure."""
    main = fly(case, seed, params, on_tick=on_tick)
    cfg = SafetyConfig()
    reaction = math.nan
    if case.action == Action.TERMINATE and not math.isnan(main.detect_s):
        # Motors off: the failsafe's changed command is the first one that stops them.
        reaction = next((t - main.inject_s for t, rotors, armed in main.ticks
                         if not armed or not any(rotors)), math.nan)
    elif case.action > Action.WARN and not math.isnan(main.detect_s):
        disabled = _disable(case.rule, cfg)
        if disabled is not None and case.also:
            for other in case.also:
                disabled = _disable(other, disabled) if disabled is not None else None
        twin = fly(case, seed, params, safety=disabled, with_fault=disabled is not None, stop_s=main.detect_s + 1.0)
        if twin.inject_s != main.inject_s:
            raise RuntimeError(f"{case.name}: the twin flight diverged before the injection")
        for (t, rotors, armed), (t2, rotors2, armed2) in zip(main.ticks, twin.ticks):
            if rotors != rotors2 or armed != armed2:
                reaction = t - main.inject_s
                break
    event = next((e.text for e in main.events if e.kind == EventKind.FAILSAFE and e.subject in case.rules), "")
    rule = RULES[case.rule]
    touchdown = max((v for _, v in main.touchdowns), default=math.nan)
    outcome = Outcome(
        case=case.name, fault=replace(case.fault, at_s=0.0).describe().replace(" at 0 s", ""), rule=case.rule,
        documented_delay=rule.delay_text, documented_action=rule.action.label,
        detection_s=main.detect_s - main.inject_s, onset_s=main.onset_s - main.inject_s, reaction_s=reaction,
        reached=main.reached.label, touchdown_m_s=touchdown, outside_m=main.outside_m, event=event,
        landed=main.landed, budget_s=case.budget(cfg) if case.budget else math.nan, rule_delay_s=rule.delay(cfg))
    return outcome, main


# --- the document -----------------------------------------------------------------------------

COLUMNS = ("Fault", "Trigger", "Documented delay", "Documented action", "Detected after", "Motors changed after",
           "Reached", "Touchdown", "Outside fence", "Event")


def _ms(value: float) -> str:
    return "—" if not math.isfinite(value) else f"{value * 1000:.0f} ms"


def _speed(value: float) -> str:
    return "—" if not math.isfinite(value) else f"{value:.2f} m/s"


def markdown(outcomes: list[Outcome], seed: int = 0) -> str:
    lines = [f"Measured by `mq-sim safety-report` (sim_bridge/safety_report.py), seed {seed}, in-process lockstep; "
             "times from the injection. Regenerate after changing the safety core; tests/test_faults.py fails "
             "when this table is stale.", "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for o in outcomes:
        cells = (o.case + f" (`{o.fault}`)", f"`{o.rule}`", o.documented_delay, f"**{o.documented_action}**",
                 _ms(o.detection_s), _ms(o.reaction_s), f"**{o.reached}**", _speed(o.touchdown_m_s),
                 f"{o.outside_m:.2f} m", o.event.replace("|", "/") or "—")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_table(text: str) -> list[dict[str, str]]:
    """The measured table's rows from a document (cells by column name)."""
    if BEGIN not in text or END not in text:
        return []
    block = text.split(BEGIN, 1)[1].split(END, 1)[0]
    rows = []
    for line in block.splitlines():
        if line.startswith("| ") and not line.startswith("| Fault |"):
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            if len(cells) == len(COLUMNS):
                rows.append(dict(zip(COLUMNS, cells)))
    return rows


def _number(cell: str) -> float:
    match = re.search(r"-?\d+(\.\d+)?", cell)
    return float(match.group(0)) if match else math.nan


def compare(doc_rows: list[dict[str, str]], new_rows: list[dict[str, str]], time_tol_ms: float = 5.0,
            speed_tol: float = 0.05, distance_tol: float = 0.02) -> list[str]:
    """Every difference between the document's rows and freshly measured ones (empty: current)."""
    problems = []
    if [r["Fault"] for r in doc_rows] != [r["Fault"] for r in new_rows]:
        return [f"the faults differ: document {[r['Fault'] for r in doc_rows]}, measured {[r['Fault'] for r in new_rows]}"]
    for old, new in zip(doc_rows, new_rows):
        for column in COLUMNS:
            a, b = old[column], new[column]
            if a == b:
                continue
            tol = {"Detected after": time_tol_ms, "Motors changed after": time_tol_ms, "Touchdown": speed_tol,
                   "Outside fence": distance_tol}.get(column)
            x, y = _number(a), _number(b)
            if tol is not None and math.isfinite(x) and math.isfinite(y) and abs(x - y) <= tol:
                continue
            problems.append(f"{new['Fault']}: {column}: document says {a!r}, measured {b!r}")
    return problems


def write_document(path: str | Path, table: str) -> None:
    """Put `table` between the markers of `path` (appended with the markers if they are missing)."""
    path = Path(path)
    text = path.read_text(encoding="utf-8") if path.exists() else "# Safety\n"
    block = f"{BEGIN}\n{table}\n{END}"
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n## Measured outcome of every fault\n\n" + block + "\n"
    # and the tables generated from the code itself (tests/test_safety.py compares them)
    from companion.command_table import markdown as commands_markdown
    from companion.safety import arming_markdown, rules_markdown
    for marker, generated in (("rules", rules_markdown()), ("arming", arming_markdown()),
                              ("commands", commands_markdown())):
        begin, end = f"<!-- {marker}:begin -->\n", f"\n<!-- {marker}:end -->"
        if begin in text and end in text:
            head, rest = text.split(begin, 1)
            text = head + begin + generated + end + rest.split(end, 1)[1]
    path.write_text(text, encoding="utf-8")


def main(doc: str | Path = DOC, *, check: bool = False, seed: int = 0, params: vm.VehicleParams | None = None,
         as_json: bool = False) -> int:
    outcomes = []
    for case in CASES:
        outcome, _ = measure(case, seed, params)
        outcomes.append(outcome)
        print(f"  {case.name:40s} detected {_ms(outcome.detection_s):>8s}  motors {_ms(outcome.reaction_s):>8s}  "
              f"{outcome.reached:9s} touchdown {_speed(outcome.touchdown_m_s):>9s}  outside {outcome.outside_m:.2f} m",
              flush=True)
    table = markdown(outcomes, seed)
    if as_json:
        print(json.dumps([o.row() for o in outcomes], default=str))
    path = Path(doc)
    if check:
        current = path.read_text(encoding="utf-8") if path.exists() else ""
        problems = compare(parse_table(current), parse_table(f"{BEGIN}\n{table}\n{END}"))
        for p in problems:
            print(f"mq-sim: {path}: stale: {p}", file=sys.stderr)
        return 1 if problems else 0
    write_document(path, table)
    print(f"wrote the measured table into {path}")
    return 0
