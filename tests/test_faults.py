"""Every fault, flown in lockstep: the documented failsafe, in time, inside the fence, a soft touchdown.

The in-process cases come from sim_bridge/safety_report.py (the same flights `mq-sim
safety-report` measures for deploy/SAFETY.md); each is flown once per test session and its
ticks written through the daemon's own FlightLogWriter, whose `failsafe` and `events`
columns must show the reaction. The serial cut and the mocap dropout are also flown through
real processes: `mq-sim sitl --lockstep` playing the Arduino on a pty and the mocap on UDP,
and `mq-companion` flying a mission file.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from companion.config_file import ConfigError
from companion.daemon.logs import FlightLogWriter
from companion.links.arduino import WATCHDOG_TIMEOUT_S
from companion.messages import ActuatorCommand
from companion import vehicle as vm
from sim_bridge import faults as fl
from sim_bridge.injector import FaultInjector
from sim_bridge import safety_report as sr
from sim_bridge.battery import Battery, cell_ocv_v
from sim_bridge.config import PlantConfig
from sim_bridge.lockstep import LockstepSim, hold_command
from sim_bridge.plant import Plant
from sim_bridge.worldfile import parse_world
from tests.helpers import first_line, free_udp_port

pytestmark = pytest.mark.xdist_group("faults")  # its tests share one module fixture: one worker builds it (make test: --dist loadgroup)

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TICK = sr.TICK_S
SLACK = sr.SAFETY_TICK_S + TICK  # "within its delay plus a tick": one evaluation of the failsafe machine, and the loop's
EPS = 1e-6
_flown: dict[str, tuple] = {}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    return tmp_path_factory.mktemp("fault-logs")


def flown(name: str, folder: Path):
    """(Outcome, Flight, flight.csv) of one case, flown once per session."""
    if name not in _flown:
        case = next(c for c in sr.CASES if c.name == name)
        path = folder / (re.sub(r"\W+", "-", name) + ".csv")
        writer = FlightLogWriter(path, flush_s=1.0)

        def on_tick(out, plant):
            x, y, z = plant.centre_position()
            writer.write(out.telemetry, (x, y, z, plant.fold_rad), out.events)

        try:
            outcome, flight = sr.measure(case, on_tick=on_tick)
        finally:
            writer.close()
        _flown[name] = (outcome, flight, path)
    return _flown[name]


# --- every fault, in process ------------------------------------------------------------------


@pytest.mark.parametrize("name", sr.CASE_NAMES)
def test_the_documented_action_is_reached_within_its_delay(name, logs):
    o, flight, _ = flown(name, logs)
    assert not math.isnan(o.detection_s), f"{name}: the {o.rule} failsafe never fired; events {flight.events}"
    assert o.reached == o.documented_action, (
        f"{name}: reached {o.reached}, documented {o.documented_action}; events after injection "
        f"{[e.text for e in flight.events if e.time_s >= flight.inject_s]}")
    # The machine's hold-off: from the moment the trigger held to the failsafe, the rule's delay.
    assert o.detection_s - o.onset_s <= o.rule_delay_s + SLACK + EPS, (o.detection_s, o.onset_s, o.rule_delay_s)
    # End to end, where the fault's timing is known: the threshold (a timeout, a pose count).
    if math.isfinite(o.budget_s):
        assert o.detection_s <= o.budget_s + SLACK + EPS, (o.detection_s, o.budget_s)


@pytest.mark.parametrize("name", sr.CASE_NAMES)
def test_the_vehicle_stays_inside_the_geofence_and_touches_down_softly(name, logs):
    o, flight, _ = flown(name, logs)
    assert o.landed, f"{name}: not on the floor and disarmed {sr.CAP_S:g} s after the fault (modes {flight.modes})"
    assert o.outside_m <= 0.0, f"{name}: {o.outside_m:.2f} m outside the geofence"
    assert flight.touchdowns, f"{name}: no touchdown recorded"
    if o.documented_action != "terminate":
        assert o.touchdown_m_s <= 1.0, f"{name}: touched down at {o.touchdown_m_s:.2f} m/s"


@pytest.mark.parametrize("name", sr.CASE_NAMES)
def test_the_failsafe_shows_in_telemetry_and_in_the_flight_log(name, logs):
    o, flight, path = flown(name, logs)
    assert o.event, f"{name}: no failsafe event; events {flight.events}"
    log = pd.read_csv(path, keep_default_na=False)
    after = log[log.time_s >= flight.inject_s - 1e-9]
    assert o.documented_action in set(after.failsafe), set(after.failsafe)
    assert before_is_clean(log, flight.inject_s), "a failsafe was active before the fault"
    assert after.events.str.contains(re.escape(o.event.replace(",", ";")), regex=True).any(), o.event


def before_is_clean(log: pd.DataFrame, inject_s: float) -> bool:
    return set(log[log.time_s < inject_s].failsafe) <= {"none"}


def test_deploy_safety_md_measured_table_is_what_the_script_measures_now(logs):
    outcomes = [flown(name, logs)[0] for name in sr.CASE_NAMES]
    text = sr.DOC.read_text(encoding="utf-8")
    assert sr.BEGIN in text and sr.END in text
    document = sr.parse_table(text)
    measured = sr.parse_table(f"{sr.BEGIN}\n{sr.markdown(outcomes)}\n{sr.END}")
    assert len(measured) == len(sr.CASES)
    problems = sr.compare(document, measured)
    assert not problems, "deploy/SAFETY.md is stale; run `mq-sim safety-report`:\n" + "\n".join(problems)


def test_a_stale_table_is_noticed():
    rows = [dict(zip(sr.COLUMNS, ["mocap dropout", "`mocap_lost`", "0", "**descend**", "197 ms", "197 ms",
                                  "**descend**", "0.40 m/s", "0.00 m", "failsafe: motion capture lost"]))]
    same = [dict(rows[0], **{"Detected after": "199 ms", "Touchdown": "0.42 m/s"})]
    later = [dict(rows[0], **{"Detected after": "250 ms"})]
    other = [dict(rows[0], **{"Reached": "**terminate**"})]
    assert sr.compare(rows, same) == []
    assert sr.compare(rows, later) and sr.compare(rows, other) and sr.compare(rows, [])


def test_a_fault_flight_is_deterministic(logs):
    case = next(c for c in sr.CASES if c.name == "mocap jump")
    first = sr.fly(case, stop_s=flown(case.name, logs)[1].inject_s + 0.5)
    again = sr.fly(case, stop_s=first.end_s)
    assert first.ticks and first.ticks == again.ticks
    assert first.events == again.events


# --- the simulator's side: the board, the battery, the schedule --------------------------------


def hovering_plant(**kw) -> tuple[Plant, float]:
    params = vm.VehicleParams()
    omega = vm.hover_rotor_speed_rad_s(params)
    return Plant(params, PlantConfig.ideal(), position_w_m=(0.0, 0.0, 1.0), rotor_speed_rad_s=omega, **kw), omega


def test_a_cut_downlink_trips_the_boards_watchdog_75_ms_after_the_last_command():
    plant, omega = hovering_plant()
    injector = FaultInjector((fl.SerialCut(0.5, 1.0, direction="down"),), plant)
    command = ActuatorCommand((omega,) * 4, 0.0, True)

    def controller(now, obs):
        return command

    sim = LockstepSim(plant, controller, injector=injector)
    traj = sim.run(1.0)
    assert len(injector.trips) == 1
    stopped, last = injector.trips[0]
    assert last < 0.5 <= last + TICK + EPS
    assert WATCHDOG_TIMEOUT_S < stopped - last <= WATCHDOG_TIMEOUT_S + plant.dt_s + EPS
    # the rotors spin down after the trip: the vehicle falls
    assert traj.final.rotor_speed_rad_s[0] < 0.2 * omega and traj.final.velocity_w_m_s[2] < -1.0


def test_the_board_reports_the_trip_and_a_cut_uplink_ages_the_serial_link():
    plant, omega = hovering_plant()
    injector = FaultInjector((fl.SerialCut(0.5, 0.3, direction="down"), fl.SerialCut(1.0, 0.3, direction="up")), plant)
    seen = []

    def controller(now, obs):
        seen.append((now, obs.links))
        return ActuatorCommand((omega,) * 4, 0.0, True)

    LockstepSim(plant, controller, injector=injector).run(1.5)
    tripped = [t for t, links in seen if links.arduino_watchdog_tripped and t > 0.2]
    assert tripped and 0.5 + WATCHDOG_TIMEOUT_S < tripped[0] <= 0.5 + WATCHDOG_TIMEOUT_S + 0.1 + TICK
    assert not any(links.arduino_watchdog_tripped for t, links in seen if 0.95 <= t < 1.0)  # commands came back
    ages = {round(t, 4): links.serial_age_s for t, links in seen}
    assert max(a for t, a in ages.items() if t < 1.0 and t > 0.2) < 0.003  # IMU frames at 400 Hz
    assert ages[1.25] == pytest.approx(0.25 + 0.0025, abs=0.003)  # nothing since the cut
    assert max(a for t, a in ages.items() if t > 1.31) < 0.003


def test_the_battery_sags_under_load_and_as_it_empties():
    battery = Battery()
    rest = battery.voltage_v
    assert rest == pytest.approx(3 * 4.2, abs=0.05)
    battery.step(0.01, 160.0)  # hover shaft power
    hover = battery.voltage_v
    assert 0.5 < rest - hover < 1.5 and 15.0 < battery.current_a < 25.0
    for _ in range(12_000):  # two minutes of hover
        battery.step(0.01, 160.0)
    assert battery.voltage_v < hover and 0.35 < battery.charge < 0.65
    battery.sag_v = 1.0
    resting = battery.resting_v
    battery.step(0.01, 160.0)
    assert battery.voltage_v == pytest.approx(resting - battery.current_a * 0.045 - 1.0, abs=1e-9)
    assert cell_ocv_v(0.0) < cell_ocv_v(0.5) < cell_ocv_v(1.0) == 4.2


def test_servo_feedback_follows_the_servo_and_a_stall_holds_it():
    plant, omega = hovering_plant()
    injector = FaultInjector((fl.ServoStall(0.5, 0.5),), plant)
    seen = []
    fold = vm.servo_from_fold(plant.params, plant.params.frame.fold_max_rad)

    def controller(now, obs):
        seen.append((now, obs.links.servo_feedback_rad))
        return ActuatorCommand((omega,) * 4, fold if now >= 0.45 else 0.0, True)

    LockstepSim(plant, controller, injector=injector).run(1.6)
    feedback = dict((round(t, 4), f) for t, f in seen)
    assert feedback[0.25] == 0.0
    stalled = feedback[0.6]
    assert 0.0 < stalled < fold  # it moved, then stopped where the stall caught it
    assert feedback[0.95] == stalled
    assert feedback[1.55] == pytest.approx(fold)


def test_a_weak_rotor_and_a_wind_step_act_on_the_plant_and_clear():
    plant, omega = hovering_plant()
    injector = FaultInjector((fl.RotorWeak(0.1, 0.2, rotor=2, thrust_scale=0.5),
                                 fl.GeofencePush(0.1, 0.2, wind_w_m_s=(3.0, 0.0, 0.0))), plant)
    LockstepSim(plant, hold_command(ActuatorCommand((omega,) * 4, 0.0, True)), injector=injector).run(0.2)
    t = plant.truth()
    assert t.rotor_thrust_n[2] == pytest.approx(0.5 * t.rotor_thrust_n[0], rel=1e-9)
    assert plant.config.aero.wind_mean_w_m_s == (3.0, 0.0, 0.0)
    LockstepSim(plant, hold_command(ActuatorCommand((omega,) * 4, 0.0, True)), injector=injector).run(0.2)
    assert plant.rotor_thrust_scale is None and plant.config.aero.wind_mean_w_m_s == (0.0, 0.0, 0.0)
    assert [text.split()[0] for _, text in injector.log] == ["injected", "injected", "cleared", "cleared"]


# --- fault files ----------------------------------------------------------------------------------


def test_fault_files_name_file_line_and_key():
    text = '[[faults]]\nkind = "mocap_dropout"\nat_s = 1.0\n\n[[faults]]\nkind = "rotor_weak"\nat_s = 2.0\nrotor = 5\n'
    with pytest.raises(ConfigError) as err:
        fl.parse_faults(text, "f.toml")
    assert (err.value.file, err.value.line, err.value.key) == ("f.toml", 8, "faults[1].rotor")
    with pytest.raises(ConfigError) as err:
        fl.parse_faults('[[faults]]\nkind = "mocap_drop"\nat_s = 1\n', "f.toml")
    assert err.value.line == 2 and "mocap_dropout" in err.value.message
    with pytest.raises(ConfigError) as err:
        fl.parse_faults('[[faults]]\nkind = "imu_nan"\nat_s = 1\nduraton_s = 2\n', "f.toml")
    assert (err.value.line, err.value.key) == (4, "faults[0].duraton_s") and "duration_s" in err.value.message
    faults = fl.parse_faults('[[faults]]\nkind = "serial_cut"\nat_s = 3\nduration_s = 0.5\ndirection = "down"\n', "f")
    assert faults == (fl.SerialCut(3.0, 0.5, "down"),)


def test_world_files_schedule_faults():
    world = parse_world('duration_s = 5.0\nstart_position_m = [0, 0, 1]\n\n[[faults]]\nkind = "battery_low"\n'
                        'at_s = 2.0\nsag_v = 1.2\n', "w.toml")
    assert world.faults == (fl.BatteryLow(2.0, sag_v=1.2),)
    with pytest.raises(ConfigError) as err:
        parse_world('duration_s = 5.0\nstart_position_m = [0, 0, 1]\n[[faults]]\nkind = "payload_drop"\n', "w.toml")
    assert err.value.line == 3 and "at_s" in err.value.message


def test_sitl_refuses_an_in_process_only_fault_with_the_reason(tmp_path):
    path = tmp_path / "nan.toml"
    path.write_text('[[faults]]\nkind = "imu_nan"\nat_s = 1.0\n')
    run = subprocess.run([str(BIN / "mq-sim"), "sitl", "--lockstep", "--faults", str(path), "--duration", "1"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert "imu_nan is in-process only" in run.stderr and "NaN" in run.stderr


# --- through the real processes ----------------------------------------------------------------

HOVER_MISSION = """format: morphquad-mission
version: 1
name: fault-hover
description: take off to 1 m, hover, land
steps:
  - {kind: takeoff, altitude_m: 1.0}
  - {kind: hover, duration_s: 8.0}
  - {kind: land}
"""
SITL_INJECT_S = 5.0  # the vehicle hovers at 1 m by then (converged ~0.3 s, climbed at 0.5 m/s)


def sitl_flight(tmp: Path, faults: str, duration_s: float = 14.0) -> dict:
    """`mq-sim sitl --lockstep` with a fault file and `mq-companion` flying HOVER_MISSION; the outputs."""
    (tmp / "faults.toml").write_text(faults)
    (tmp / "hover.yaml").write_text(HOVER_MISSION)
    (tmp / "companion.toml").write_text(
        f'vehicle_id = "fault1"\nvehicle_file = "{ROOT / "deploy" / "vehicle.toml"}"\n'
        f'gains_file = "{ROOT / "deploy" / "gains.toml"}"\n[loop]\nrate_hz = 400.0\nclock = "sensor"\n'
        f'[serial]\nport = "SET-BY-SIMULATOR"\n[mocap]\nlisten_host = "127.0.0.1"\nlatency_s = 0.01\n'
        f'[logs]\ndirectory = "{tmp / "logs"}"\n[mavlink]\nenabled = false\n[zenoh]\nenabled = false\n')
    port = free_udp_port()
    sim = subprocess.Popen([str(BIN / "mq-sim"), "sitl", "--lockstep", "--world", str(ROOT / "deploy" / "worlds" / "hover-morph.toml"),
                            "--duration", str(duration_s), "--mocap-port", str(port), "--faults", str(tmp / "faults.toml"),
                            "--truth-log", str(tmp / "truth.csv")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = first_line(sim)
    assert line.startswith("serial: "), line + sim.stderr.read()
    daemon = subprocess.Popen([str(BIN / "mq-companion"), "--config", str(tmp / "companion.toml"), "--serial-port",
                               line.split(": ", 1)[1].strip(), "--mocap-port", str(port), "--mission", str(tmp / "hover.yaml"),
                               "--autostart"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sim_out, sim_err = sim.communicate(timeout=120)
        _, daemon_err = daemon.communicate(timeout=30)
    finally:
        for proc in (sim, daemon):
            if proc.poll() is None:
                proc.kill()
    assert sim.returncode == 0, sim_err
    assert daemon.returncode == 0, daemon_err
    run = next(p for p in sorted((tmp / "logs").iterdir()) if p.is_dir())
    return {"sim": line + sim_out, "daemon": daemon_err, "log": pd.read_csv(run / "flight.csv", keep_default_na=False),
            "truth": pd.read_csv(tmp / "truth.csv")}


def touchdown_speeds(sim_out: str, after_s: float) -> list[float]:
    """The plant's own touchdown record, as `mq-sim sitl` prints it."""
    return [float(v) for t, v in re.findall(r"touchdown: at ([\d.]+) s, ([\d.]+) m/s down", sim_out) if float(t) >= after_s]


@pytest.mark.slow
def test_sitl_serial_cut_the_boards_watchdog_stops_the_motors_and_the_daemon_terminates(tmp_path):
    run = sitl_flight(tmp_path, f'[[faults]]\nkind = "serial_cut"\nat_s = {SITL_INJECT_S}\nduration_s = 1.0\n')
    stops = re.findall(r"watchdog: motors stopped at ([\d.]+) s, ([\d.]+) s after the last valid command", run["sim"])
    assert stops, run["sim"]
    stopped, gap = map(float, stops[0])
    assert SITL_INJECT_S < stopped <= SITL_INJECT_S + WATCHDOG_TIMEOUT_S + 0.002 and gap <= WATCHDOG_TIMEOUT_S + 0.002
    # The daemon must know it lost the board: terminate, and never spin the motors again.
    assert re.search(r"failsafe: (serial link|IMU lost|the Arduino).*: (terminate|motors off)", run["daemon"]), run["daemon"]
    truth = run["truth"]
    after = truth[truth.time_s > stopped + 0.05]
    assert after.armed.max() == 0, "the motors ran again after the serial link came back"
    assert after.z_m.diff().max() <= 1e-6, "the vehicle climbed again after the cut"
    log = run["log"]
    assert "terminate" in set(log[log.time_s >= SITL_INJECT_S].failsafe) or (log[log.time_s >= SITL_INJECT_S + 1.0].armed == 0).all()


@pytest.mark.slow
def test_sitl_mocap_dropout_descends_blind_inside_the_fence_and_touches_down_softly(tmp_path):
    run = sitl_flight(tmp_path, f'[[faults]]\nkind = "mocap_dropout"\nat_s = {SITL_INJECT_S}\n')
    assert "fault: injected mocap_dropout" in run["sim"]
    events = re.findall(r"mq-companion: \w+: failsafe: motion capture lost \((\d+) ms\): descend", run["daemon"])
    assert events, run["daemon"]
    log = run["log"]
    after = log[log.time_s >= SITL_INJECT_S]
    first = after[after.failsafe == "descend"].time_s.min()
    cfg = sr.SafetyConfig()
    assert first - SITL_INJECT_S <= cfg.mocap_timeout_s + SLACK + 0.01 + EPS  # + the mocap latency the daemon compensates
    landed = after[(after.time_s > first) & (after.armed == 0)].time_s.min()
    assert (after[(after.time_s >= first) & (after.time_s < landed)].failsafe == "descend").all()  # latched until touchdown
    assert after.events.str.contains("motion capture lost").any()
    truth = run["truth"]
    flown = truth[truth.time_s >= SITL_INJECT_S]
    lo, hi = sr.FlightConfig().geofence_min_w_m, sr.FlightConfig().geofence_max_w_m
    assert flown.x_m.between(lo[0], hi[0]).all() and flown.y_m.between(lo[1], hi[1]).all()
    assert flown.z_m.max() <= 1.1, "it climbed during the blind descent"
    assert truth.on_ground.iloc[-1] == 1 and truth.armed.iloc[-1] == 0
    speeds = touchdown_speeds(run["sim"], SITL_INJECT_S)
    assert speeds and max(speeds) <= 1.0, speeds
