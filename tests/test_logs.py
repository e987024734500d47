"""Flight logs (companion/daemon/logs.py, deploy/LOGS.md): tlogs the standard tools read, a CSV per
tick that pandas reads as documented, nothing lost but the last flush period on kill -9, a new folder
per run, and the paper-style plot (sim_bridge/logplot.py) of a flight flown in lockstep.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from decimal import ROUND_HALF_EVEN, Context, Decimal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common

from companion import vehicle as vm
from companion.daemon.logs import (FLIGHT_LOG_COLUMNS, FLIGHT_LOG_NAME, TLOG_NAME, ULOG_NAME, FlightLogWriter,
                                   TlogWriter, open_run_logs, run_label)
from companion.commands import Arm
from companion.messages import LinkStatus
from companion.flight import FlightCore, FlightInputs, Telemetry
from companion.messages import ImuSample, MocapPose
from companion.mission import Hover, Mission, Morph, Takeoff
from companion.pilot import Phase, Pilot, drive
from sim_bridge.config import PlantConfig
from sim_bridge.lockstep import LockstepSim
from sim_bridge.logplot import fold_instants, load_flight_log, plot_flight_log
from sim_bridge.plant import Plant
from tests import odd_telemetry as odd
from tests.fuzzing import examples

ROOT = Path(__file__).resolve().parents[1]
MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"
DT = 1.0 / 400.0
T0 = 1_765_533_600.0  # 2025-12-12 10:00:00 UTC
FOLD_50 = Mission("log-test", (Hover(2.0, (0.0, 0.0, 1.0)), Morph(servo_rad=math.radians(50.0), parallel=True, at_s=0.3)))


def fly_still(ticks: int, mission: Mission | None = FOLD_50, t0: float = 0.0) -> list[Telemetry]:
    """The real FlightCore on a vehicle sitting still at 1 m: a pose every 4th tick, an IMU sample every tick.

    Arms once the estimate has converged and starts `mission` (so the controller's columns fill).
    """
    core = FlightCore(vm.VehicleParams())
    pilot = Pilot(mission) if mission is not None else None
    out = []
    for k in range(ticks):
        now = t0 + k * DT
        mocap = (MocapPose(now, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),) if k % 4 == 0 else ()
        imu = (ImuSample(now, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0)),)
        telemetry = core.step(now, FlightInputs(mocap=mocap, imu=imu, links=LinkStatus(battery_v=12.4))).telemetry
        out.append(telemetry)
        if pilot is not None:
            drive(pilot, core, now, telemetry)
            assert not pilot.waiting and pilot.phase != Phase.FAILED, pilot.problem or pilot.waiting
        elif core.mode == "disarmed" and telemetry.estimate.converged:
            assert core.command(now, Arm()).accepted
    return out


def mavlink_frames() -> list[tuple[float, bytes]]:
    """Three HEARTBEATs and three ATTITUDEs, as raw MAVLink 2 frames with their log times."""
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    for k in range(3):
        for at, msg in ((T0 + k, common.MAVLink_heartbeat_message(
                            common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_PX4, common.MAV_MODE_FLAG_SAFETY_ARMED,
                            0, common.MAV_STATE_ACTIVE, 3)),
                        (T0 + k + 0.5, common.MAVLink_attitude_message(1000 * k, 0.1 * k, -0.2, 0.3, 0.01, 0.02, 0.03))):
            frames.append((at, msg.pack(mav)))
            mav.seq = (mav.seq + 1) % 256
    return frames


# --- tlog ----------------------------------------------------------------------------------


def test_tlog_is_read_by_mavlogdump(tmp_path):
    path = tmp_path / TLOG_NAME
    with TlogWriter(path) as tlog:
        for at, frame in mavlink_frames():
            tlog.write(at, frame)
    env = {**os.environ, "TZ": "UTC"}
    only = subprocess.run([sys.executable, str(MAVLOGDUMP), "--types", "ATTITUDE", str(path)],
                          capture_output=True, text=True, check=True, env=env).stdout.splitlines()
    assert len(only) == 3 and all(": ATTITUDE {" in line for line in only)
    assert only[1].startswith("2025-12-12 10:00:01.50: ATTITUDE {time_boot_ms : 1000, roll : 0.1000000")
    fields = dict(re.findall(r"(\w+) : ([-\d.e]+)", only[2]))
    assert float(fields["roll"]) == pytest.approx(0.2) and float(fields["pitch"]) == pytest.approx(-0.2)
    assert float(fields["yawspeed"]) == pytest.approx(0.03)
    everything = subprocess.run([sys.executable, str(MAVLOGDUMP), str(path)],
                                capture_output=True, text=True, check=True, env=env).stdout.splitlines()
    beats = [line for line in everything if ": HEARTBEAT {" in line]
    assert len(everything) == 6 and len(beats) == 3
    assert beats[2].startswith("2025-12-12 10:00:02.00: HEARTBEAT {type : 2, autopilot : 12, base_mode : 128")


def test_tlog_is_read_by_mavutil_frame_for_frame(tmp_path, monkeypatch):
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil

    frames = mavlink_frames()
    path = tmp_path / TLOG_NAME
    with TlogWriter(path) as tlog:
        for at, frame in frames:
            tlog.write(at, frame)
    assert path.stat().st_size == sum(8 + len(f) for _, f in frames)
    conn = mavutil.mavlink_connection(str(path))
    got = []
    while (msg := conn.recv_match()) is not None:
        got.append(msg)
    conn.close()
    assert [m.get_type() for m in got] == ["HEARTBEAT", "ATTITUDE"] * 3
    for msg, (at, frame) in zip(got, frames):
        assert msg._timestamp == pytest.approx(at, abs=1e-6)
        assert bytes(msg.get_msgbuf()) == frame
    assert got[5].time_boot_ms == 2000 and got[5].roll == pytest.approx(0.2)
    assert got[0].base_mode == common.MAV_MODE_FLAG_SAFETY_ARMED


def test_tlog_refuses_bad_times_existing_files_and_writes_after_close(tmp_path):
    path = tmp_path / "a.tlog"
    tlog = TlogWriter(path)
    with pytest.raises(ValueError, match="≥ 0"):
        tlog.write(-1.0, b"\xfd")
    tlog.close()
    with pytest.raises(ValueError, match="closed"):
        tlog.write(1.0, b"\xfd")
    with pytest.raises(FileExistsError):
        TlogWriter(path)
    with pytest.raises(ValueError, match="flush_s"):
        TlogWriter(tmp_path / "b.tlog", flush_s=0.0)


# --- the flight log ----------------------------------------------------------------------------


def documented_columns() -> dict[str, str]:
    """deploy/LOGS.md's column table: name → unit."""
    text = (ROOT / "deploy" / "LOGS.md").read_text(encoding="utf-8")
    return {name: unit.strip() for name, unit in re.findall(r"^\| `(\w+)` \| ([^|]+) \|", text, re.M)}


def test_every_column_is_documented_with_a_unit():
    documented = documented_columns()
    assert list(documented) == list(FLIGHT_LOG_COLUMNS)
    assert all(documented.values())


def test_flight_log_has_the_documented_columns_dtypes_and_values(tmp_path):
    telemetry = fly_still(400)
    path = tmp_path / FLIGHT_LOG_NAME
    with FlightLogWriter(path) as log:
        for t in telemetry:
            log.write(t)
    df = pd.read_csv(path)
    assert list(df.columns) == list(documented_columns())
    assert len(df) == len(telemetry)
    text = ("mode", "phase", "failsafe")
    ints = ("armed", "step_index")
    for name in df.columns:
        if name == "events":
            assert df[name].isna().all()  # no events were given to this writer
        elif name in text:
            assert pd.api.types.is_string_dtype(df[name]), name
        elif name in ints:
            assert df[name].dtype == np.int64, name
        else:
            assert df[name].dtype == np.float64, name

    flying = np.array([t.control is not None for t in telemetry])
    assert 50 < flying.sum() < len(telemetry) - 50  # both kinds of row are in the log
    assert df["time_s"].to_numpy() == pytest.approx([t.time_s for t in telemetry], abs=1e-6)
    assert list(df["mode"]) == [t.mode for t in telemetry]
    assert list(df["phase"]) == [t.phase for t in telemetry]
    assert list(df["armed"]) == [int(t.armed) for t in telemetry]
    assert list(df["step_index"]) == [t.step_index for t in telemetry]
    estimate = np.array([t.estimate.position_w_m + t.estimate.velocity_w_m_s + t.estimate.attitude_wxyz
                         + t.estimate.rate_b_rad_s for t in telemetry])
    names = ["x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy", "qz", "p_rad_s", "q_rad_s", "r_rad_s"]
    assert np.allclose(df[names].to_numpy(), estimate, rtol=1e-8, atol=1e-12)
    assert df["z_m"].iloc[-1] == pytest.approx(1.0, abs=1e-3)
    setpoint = np.array([t.setpoint_w_m + t.setpoint_velocity_w_m_s for t in telemetry])
    assert np.allclose(df[["sp_x_m", "sp_y_m", "sp_z_m", "sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s"]].to_numpy(), setpoint,
                       rtol=1e-8, atol=1e-12)
    assert np.allclose(df["fold_deg"], [math.degrees(t.fold_rad) for t in telemetry], rtol=1e-8, atol=1e-9)
    assert np.allclose(df["fold_cmd_deg"], [math.degrees(t.fold_command_rad) for t in telemetry], rtol=1e-8, atol=1e-9)
    assert df["fold_cmd_deg"].max() > 10.0  # the mission folded the arms

    controller = ["mass_est_kg", "fd_x_n", "fd_y_n", "fd_z_n", "td_x_nm", "td_y_nm", "td_z_nm",
                  *(f"rotor{i}_rad_s" for i in range(4)), *(f"thrust{i}_n" for i in range(4)), "saturated"]
    assert df.loc[~flying, controller].isna().all().all()
    c = [t.control for t in telemetry if t.control is not None]
    expected = np.array([(x.mass_estimate_kg, *x.force_disturbance_w_n, *x.torque_disturbance_b_nm,
                          *x.rotor_speed_rad_s, *x.rotor_thrust_n, float(x.saturated)) for x in c])
    assert np.allclose(df.loc[flying, controller].to_numpy(), expected, rtol=1e-8, atol=1e-12)
    assert df.loc[flying, "rotor0_rad_s"].min() > 500.0
    assert set(df.loc[flying, "saturated"]) <= {0.0, 1.0}
    assert df[["true_x_m", "true_y_m", "true_z_m", "true_fold_deg"]].isna().all().all()


def test_truth_columns_and_text_without_commas(tmp_path):
    telemetry = fly_still(120, mission=None)
    path = tmp_path / FLIGHT_LOG_NAME
    with FlightLogWriter(path) as log:
        for k, t in enumerate(telemetry):
            log.write(dataclasses.replace(t, phase="climb, then hold") if k == 5 else t, (0.01 * k, -0.5, 1.0, math.radians(35.0)))
    df = pd.read_csv(path)
    assert len(df) == len(telemetry) and list(df.columns) == list(FLIGHT_LOG_COLUMNS)
    assert df["phase"].iloc[5] == "climb; then hold"
    assert df["true_x_m"].to_numpy() == pytest.approx(0.01 * np.arange(len(telemetry)))
    assert (df["true_y_m"] == -0.5).all() and np.allclose(df["true_fold_deg"], 35.0, rtol=1e-9)
    assert all(df[c].dtype == np.float64 for c in ("true_x_m", "true_y_m", "true_z_m", "true_fold_deg"))
    assert df["mode"].iloc[-1] == "idle" and df["armed"].iloc[-1] == 1 and df["armed"].iloc[0] == 0


def test_a_row_costs_a_few_microseconds(tmp_path):
    flying = [t for t in fly_still(500) if t.control is not None]
    costs = []
    with FlightLogWriter(tmp_path / FLIGHT_LOG_NAME) as log:
        for _ in range(5):
            start = time.perf_counter()
            for t in flying:
                log.write(t, (0.0, 0.0, 1.0, 0.0))
            costs.append((time.perf_counter() - start) / len(flying) * 1e6)
    print(f"flight log: {min(costs):.1f} µs per row")
    assert min(costs) < 100.0  # 4 % of the 2.5 ms tick at the very worst


def _nine_digits(x: float) -> Decimal:
    """`x` rounded to 9 significant digits, exactly (decimal arithmetic on the float's exact value)."""
    return Context(prec=9, rounding=ROUND_HALF_EVEN).plus(Decimal(x))


def _plain_text(text: str) -> str:
    """deploy/LOGS.md: text without commas or quotes (and on one line)."""
    return text.replace(",", ";").replace('"', "'").replace("\n", " ").replace("\r", " ")


def _check_number(field: str, x: float, column: str) -> None:
    if x != x:
        assert field == "nan", column
    elif x in (math.inf, -math.inf):
        assert field == ("inf" if x > 0 else "-inf"), column
    else:
        assert "." in field, (column, field)  # always a decimal point: readers see a float, even for 0 or 35
        assert Decimal(field) == _nine_digits(x), (column, field, x)


@settings(max_examples=examples(300), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(odd.telemetry, odd.truths, odd.events), min_size=1, max_size=4))
def test_odd_values_every_row_reads_back_in_the_csv_module_as_documented(ticks):
    """Any values (NaN, ±inf, huge, any text): one row per tick, every field in its column as deploy/LOGS.md says."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / FLIGHT_LOG_NAME
        with FlightLogWriter(path) as log:
            for t, truth, events in ticks:
                log.write(t, truth, events)
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    assert rows[0] == list(FLIGHT_LOG_COLUMNS) and len(rows) == len(ticks) + 1
    for row, (t, truth, events) in zip(rows[1:], ticks):
        assert len(row) == len(FLIGHT_LOG_COLUMNS)
        got = dict(zip(FLIGHT_LOG_COLUMNS, row))
        if t.time_s - t.time_s == 0.0:
            assert float(got["time_s"]) == round(t.time_s, 6)  # microseconds
        else:
            assert got["time_s"] == repr(t.time_s)  # nan, inf, -inf
        assert (got["mode"], got["phase"], got["failsafe"]) == (_plain_text(t.mode), _plain_text(t.phase),
                                                                _plain_text(t.failsafe))
        assert got["armed"] == str(int(t.armed)) and got["step_index"] == str(t.step_index)
        e = t.estimate
        numbers = dict(zip(FLIGHT_LOG_COLUMNS[5:31], e.position_w_m + e.velocity_w_m_s + e.attitude_wxyz + e.rate_b_rad_s
                           + t.setpoint_w_m + t.setpoint_velocity_w_m_s
                           + (math.degrees(t.fold_rad), math.degrees(t.fold_command_rad), t.mocap_age_s, t.imu_age_s,
                              t.serial_age_s, t.ground_link_age_s, t.battery_v), strict=True))
        c = t.control
        controller = FLIGHT_LOG_COLUMNS[31:46]
        if c is None:
            assert all(got[n] == "" for n in controller + ("saturated",))
        else:
            numbers |= dict(zip(controller, (c.mass_estimate_kg,) + c.force_disturbance_w_n + c.torque_disturbance_b_nm
                                + c.rotor_speed_rad_s + c.rotor_thrust_n, strict=True))
            assert got["saturated"] == str(int(c.saturated))
        if truth is None:
            assert all(got[n] == "" for n in FLIGHT_LOG_COLUMNS[47:51])
        else:
            numbers |= dict(zip(FLIGHT_LOG_COLUMNS[47:51], truth[:3] + (math.degrees(truth[3]),), strict=True))
        for column, x in numbers.items():
            _check_number(got[column], x, column)
        assert got["events"] == _plain_text(" | ".join(f"{ev.severity}: {ev.text}" for ev in events))


# --- the flush guarantee ----------------------------------------------------------------------


def test_unclosed_writers_have_all_but_the_last_second_on_disk(tmp_path, monkeypatch):
    """3 s of rows at 400 Hz and of frames at 50 Hz, never closed: another open sees at least the first 2 s."""
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil

    base = fly_still(1)[0]
    csv_path, tlog_path = tmp_path / FLIGHT_LOG_NAME, tmp_path / TLOG_NAME
    log, tlog = FlightLogWriter(csv_path, flush_s=1.0), TlogWriter(tlog_path, flush_s=1.0)
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    for k in range(1200):
        now = T0 + k * DT
        log.write(dataclasses.replace(base, time_s=now))
        if k % 8 == 0:
            tlog.write(now, common.MAVLink_attitude_message(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav))
    df = pd.read_csv(csv_path)
    assert len(df) >= 801 and df["time_s"].iloc[800] == pytest.approx(T0 + 2.0, abs=1e-6)
    conn = mavutil.mavlink_connection(str(tlog_path))
    stamps = []
    while (msg := conn.recv_match(type="ATTITUDE")) is not None:
        stamps.append(msg._timestamp)
    conn.close()
    assert len(stamps) >= 101 and stamps[100] == pytest.approx(T0 + 2.0, abs=1e-6)
    log.close()
    tlog.close()
    assert len(pd.read_csv(csv_path)) == 1200 and tlog_path.stat().st_size > 150 * 8


def test_time_stepping_back_flushes_at_once(tmp_path):
    base = fly_still(1)[0]
    path = tmp_path / FLIGHT_LOG_NAME
    log = FlightLogWriter(path, flush_s=1.0)
    for k in range(100):
        log.write(dataclasses.replace(base, time_s=100.0 + k * DT))
    assert len(pd.read_csv(path)) == 1  # only the first row so far
    log.write(dataclasses.replace(base, time_s=50.0))  # the wall clock was stepped back
    assert len(pd.read_csv(path)) == 101
    log.close()


def test_kill_9_loses_at_most_the_last_second(tmp_path):
    """A real SIGKILL of a process writing both logs at 400 Hz for 3 s of log time."""
    script = textwrap.dedent(f"""
        import dataclasses, os, signal
        from pymavlink.dialects.v20 import common
        from companion.daemon.logs import open_run_logs
        from tests.test_logs import fly_still
        tlog, log, run_dir = open_run_logs({str(tmp_path)!r}, "killed", flush_s=1.0, fsync=True)
        mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
        for k, t in enumerate(fly_still(1200, t0={T0!r})):
            log.write(t)
            tlog.write(t.time_s, common.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav))
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    df = pd.read_csv(tmp_path / "killed" / FLIGHT_LOG_NAME)
    assert 801 <= len(df) < 1200  # at least the first 2 s; the last second was still in memory
    assert df["time_s"].iloc[800] == pytest.approx(T0 + 2.0, abs=1e-6)
    assert df["mode"].iloc[-1] == "mission"  # whole rows only
    data = (tmp_path / "killed" / TLOG_NAME).read_bytes()
    frame = 8 + len(common.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(common.MAVLink(None)))
    assert len(data) % frame == 0 and len(data) // frame >= 801


# --- run folders and the plot -------------------------------------------------------------------


def test_open_run_logs_never_overwrites(tmp_path):
    label = run_label(T0, "mq1")
    assert label == "2025-12-12T10-00-00_mq1"
    first_tlog, first_log, first = open_run_logs(tmp_path / "logs", label)
    with first_tlog, first_log:
        first_log.write(fly_still(1)[0])
        first_tlog.write(T0, mavlink_frames()[0][1])
    before = {p.name: p.read_bytes() for p in first.iterdir()}
    assert sorted(before) == sorted([FLIGHT_LOG_NAME, ULOG_NAME, TLOG_NAME]) and first == tmp_path / "logs" / label
    dirs = [first]
    for _ in range(2):
        tlog, log, run_dir = open_run_logs(tmp_path / "logs", label)
        tlog.close()
        log.close()
        dirs.append(run_dir)
    assert [d.name for d in dirs] == [label, f"{label}-2", f"{label}-3"]
    assert {p.name: p.read_bytes() for p in first.iterdir()} == before
    assert len(pd.read_csv(dirs[1] / FLIGHT_LOG_NAME)) == 0 and (dirs[1] / TLOG_NAME).stat().st_size == 0
    for bad in ("", "..", "a/b"):
        with pytest.raises(ValueError, match="plain folder name"):
            open_run_logs(tmp_path / "logs", bad)


def fly_in_sim(log: FlightLogWriter) -> float:
    """Take off from the floor, hover at 1 m, fold at 4 s and stretch at 6 s; every tick logged with truth.

    Returns the time the mission started.
    """
    params = vm.VehicleParams()
    core = FlightCore(params)
    plant = Plant(params, PlantConfig(seed=3))
    mission = Mission("fold-and-stretch", (Takeoff(1.0, 0.5), Hover(5.0, (0.0, 0.0, 1.0)),
                                           Morph(servo_rad=math.radians(50.0), parallel=True, at_s=4.0),
                                           Morph(servo_rad=0.0, parallel=True, at_s=6.0)))
    pilot = Pilot(mission)  # converge, arm, fly the mission (it takes off itself)

    def fly(now, observation):
        out = core.step(now, FlightInputs(observation.mocap, observation.imu, LinkStatus(battery_v=12.4)))
        drive(pilot, core, now, out.telemetry)
        assert not pilot.waiting and pilot.phase != Phase.FAILED, pilot.problem or pilot.waiting
        log.write(out.telemetry, (*plant.centre_position(), plant.fold_rad))
        return out.actuators

    LockstepSim(plant, fly).run(20.0, until=lambda: pilot.phase == Phase.DONE)
    assert pilot.phase == Phase.DONE
    return pilot.flight_start_s


def test_plot_of_a_flight_flown_in_lockstep(tmp_path):
    tlog, log, run_dir = open_run_logs(tmp_path, "sim")
    tlog.close()
    with log:
        start = fly_in_sim(log)
    csv_path = run_dir / FLIGHT_LOG_NAME
    data = load_flight_log(csv_path)
    assert np.nanmax(data["true_fold_deg"]) > 40.0 and np.isfinite(data["mass_est_kg"]).sum() > 2000
    marks = fold_instants(data["time_s"], data["fold_cmd_deg"])
    assert len(marks) == 2 and marks[0] - start == pytest.approx(4.0, abs=0.01) and marks[1] - start == pytest.approx(6.0, abs=0.01)
    with open(csv_path, "a") as f:  # a row cut short by a crash is left out
        f.write("99.0,mission,1,0,hover,0.1")
    assert len(load_flight_log(csv_path)["time_s"]) == len(data["time_s"])
    png = tmp_path / "flight.png"
    plot_flight_log(csv_path, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000
