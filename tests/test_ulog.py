"""flight.ulg, PX4's ULog format written by our own code (companion/links/ulog.py, companion/daemon/logs.py),
read back by PX4's reader pyulog and by our own (which `mq-sim plot` uses), against flight.csv of the
same ticks from a real FlightCore; the flush guarantee; the cost and size against the CSV."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pyulog import ULog

from companion.daemon.logs import (FAILSAFE_ACTIONS, FLIGHT_LOG_NAME, ULOG_NAME, ULOG_TOPICS, FlightLogWriter,
                                   UlogFlightWriter, open_run_logs)
from companion.flight import MODES, FlightCore, FlightInputs
from companion.links import frames
from companion.links.ulog import LEVELS, Topic, UlogEncoder, UlogError, read_ulog
from companion.messages import Event, ImuSample, LinkStatus, MocapPose
from companion.vehicle import VehicleParams
from tests import odd_telemetry as odd
from tests.fuzzing import examples


def _ticks(n: int, armed_at: int | None = 400):
    core = FlightCore(VehicleParams())
    for k in range(n):
        t = 10.0 + k * 0.0025
        mocap = (MocapPose(t - 0.01, (0.2, -0.1, 0.05), (1.0, 0.0, 0.0, 0.0)),) if k % 4 == 0 else ()
        out = core.step(t, FlightInputs(mocap, (ImuSample(t, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0)),),
                                        LinkStatus(0.0, False, 12.4, None, 0.0, True)))
        if k == armed_at:
            from companion.commands import Arm, Takeoff
            core.command(t, Arm())
            core.command(t, Takeoff(1.0))
        yield out


def test_pyulog_reads_every_topic_and_field_as_the_csv_has_them(tmp_path) -> None:
    csv_path, ulg = tmp_path / FLIGHT_LOG_NAME, tmp_path / ULOG_NAME
    with FlightLogWriter(csv_path) as c, UlogFlightWriter(ulg) as u:
        for out in _ticks(1200):
            truth = out.telemetry.estimate.position_w_m + (0.0,)
            c.write(out.telemetry, truth, out.events)
            u.write(out.telemetry, truth, out.events + ((Event(out.telemetry.time_s, "warning", "tilted 25°"),)
                                                        if out.telemetry.time_s == 11.0 else ()))
    log = ULog(str(ulg))
    topics = {d.name: d for d in log.data_list}
    assert set(topics) == {t.name for t in ULOG_TOPICS}
    for t in ULOG_TOPICS:
        assert set(topics[t.name].data) == {"timestamp"} | {
            f"{name}[{i}]" if n else name for _, name, n in t.fields for i in range(max(n, 1))}
    csv = pd.read_csv(csv_path)
    state = topics["mq_state"].data
    assert len(state["timestamp"]) == len(csv) == 1200
    assert state["timestamp"] == pytest.approx((csv.time_s * 1e6).round().to_numpy(), abs=1)
    for col in ("x_m", "y_m", "z_m", "vz_m_s", "sp_z_m", "fold_deg", "p_rad_s"):
        assert state[col] == pytest.approx(csv[col].to_numpy(), abs=1e-5, rel=1e-6), col
    assert state["q_wxyz[0]"] == pytest.approx(csv.qw.to_numpy(), abs=1e-6)
    assert [MODES[m] for m in state["mode"]] == list(csv["mode"])
    assert [FAILSAFE_ACTIONS[f] for f in state["failsafe"]] == list(csv["failsafe"])
    control = topics["mq_control"].data
    flying = csv[csv.mass_est_kg.notna()]
    assert len(control["timestamp"]) == len(flying) > 100
    assert control["rotor_rad_s[2]"] == pytest.approx(flying.rotor2_rad_s.to_numpy(), rel=1e-6)
    lp = topics["vehicle_local_position"].data  # PX4's topic, NED
    assert lp["x"] == pytest.approx(csv.y_m.to_numpy(), abs=1e-6) and lp["z"] == pytest.approx(-csv.z_m.to_numpy(), abs=1e-6)
    q = topics["vehicle_attitude"].data
    k = 900
    assert tuple(q[f"q[{i}]"][k] for i in range(4)) == pytest.approx(
        frames.enu_flu_to_ned_frd(tuple(csv.loc[k, c] for c in ("qw", "qx", "qy", "qz"))), abs=1e-6)
    texts = [m.message for m in log.logged_messages]
    assert "armed" in texts and "tilted 25°" in texts
    assert log.msg_info_dict["sys_name"] == "morphquad" and log.msg_info_dict["mq_modes"] == ",".join(MODES)
    assert log.start_timestamp == state["timestamp"][0]
    # our own reader (mq-sim plot) agrees with pyulog
    columns, own_texts, info = read_ulog(ulg.read_bytes())
    assert columns["mq_state"]["z_m"] == pytest.approx(list(state["z_m"]))
    assert [t for _, _, t in own_texts] == texts and info["mq_modes"] == ",".join(MODES)


def test_a_killed_writer_leaves_whole_messages_and_the_run_folder_has_both(tmp_path) -> None:
    code = f"""
import sys, time
sys.path.insert(0, {str(os.getcwd())!r})
from companion.daemon.logs import open_run_logs
from tests.test_ulog import _ticks
tlog, log, run = open_run_logs({str(tmp_path)!r}, "killed", flush_s=0.5)
print(run, flush=True)
for out in _ticks(100000, armed_at=None):
    log.write(out.telemetry, None, out.events)
    time.sleep(0.0002)
"""
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    run = proc.stdout.readline().strip()
    time.sleep(3.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    data = open(os.path.join(run, ULOG_NAME), "rb").read()
    columns, _, _ = read_ulog(data)
    n = len(columns["mq_state"]["timestamp"])
    assert n > 200
    log = ULog(os.path.join(run, ULOG_NAME))  # pyulog opens the cut file too
    assert len(log.get_dataset("mq_state").data["timestamp"]) == n
    csv = pd.read_csv(os.path.join(run, FLIGHT_LOG_NAME))
    assert abs(len(csv) - n) <= 1  # both logs flushed on the same schedule


def test_bad_definitions_and_files_are_refused() -> None:
    with pytest.raises(UlogError, match="bad field"):
        Topic.of("x", "float 1bad")
    with pytest.raises(UlogError, match="not a ULog"):
        read_ulog(b"PK\x03\x04" + bytes(20))
    enc = UlogEncoder((Topic.of("t", "float a"),))
    data = enc.start(5) + enc.data("t", 6, (1.5,)) + enc.data("t", 7, (2.5,))[:-2]  # torn last message
    assert read_ulog(data)[0]["t"] == {"timestamp": [6], "a": [1.5]}
    with pytest.raises(ValueError, match="log formats"):
        open_run_logs("/nonexistent-never-created", "x", formats=("json",))


def test_mq_sim_plot_reads_the_ulog_as_it_reads_the_csv(tmp_path) -> None:
    from sim_bridge.logplot import load_flight_log

    csv_path, ulg = tmp_path / FLIGHT_LOG_NAME, tmp_path / ULOG_NAME
    with FlightLogWriter(csv_path) as c, UlogFlightWriter(ulg) as u:
        for out in _ticks(1000):
            c.write(out.telemetry, (0.0, 0.0, 0.0, 0.1), out.events)
            u.write(out.telemetry, (0.0, 0.0, 0.0, 0.1), out.events)
    a, b = load_flight_log(csv_path), load_flight_log(ulg)
    for col in ("time_s", "x_m", "sp_z_m", "fold_deg", "fold_cmd_deg", "mass_est_kg", "true_fold_deg"):
        assert np.allclose(a[col], b[col], rtol=1e-6, atol=1e-5, equal_nan=True), col
    assert list(a["mode"]) == list(b["mode"])
    done = subprocess.run([os.path.join(os.path.dirname(sys.executable), "mq-sim"), "plot", str(ulg), "--out",
                           str(tmp_path / "f.png")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "f.png").stat().st_size > 10_000


# --- odd values: every tick's row, as PX4's reader reads it -----------------------------------------


def _f32(x: float) -> float:
    """What a float32 field holds for `x` (IEEE rounding; beyond float32's range ±inf), by numpy's cast."""
    with np.errstate(over="ignore"):
        return float(np.float32(x))


def _age32(x: float) -> float:
    """deploy/LOGS.md: an age beyond float32 (≥ 3.4e38, the writer's bound) is written as +inf (−inf below)."""
    return x if x != x else math.copysign(math.inf, x) if abs(x) >= 3.4e38 else _f32(x)


def _same(got, expected) -> bool:
    return all(float(g) == e or (g != g and e != e) for g, e in zip(got, expected, strict=True))


@settings(max_examples=examples(300), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(odd.telemetry, odd.truths, odd.events), min_size=1, max_size=4))
def test_odd_values_every_tick_reads_back_in_pyulog_as_float32_of_the_value(ticks) -> None:
    """Any values the core could hand over (NaN, ±inf, beyond float32, any text): no tick is lost,
    and pyulog reads each field as the float32 of the value (or the documented clamp)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, ULOG_NAME)
        with UlogFlightWriter(path) as log:
            for t, truth, events in ticks:
                log.write(t, truth, events)
        ulog = ULog(path)
        own, own_texts, _ = read_ulog(open(path, "rb").read())
    data = {d.name: d.data for d in ulog.data_list}
    stamps = []
    for t, _, _ in ticks:
        x = t.time_s * 1e6 + 0.5  # µs, rounded; a NaN or negative time as 0, one past uint64 as its largest
        stamps.append(int(x) if 0.0 < x < 2.0 ** 64 else (2 ** 64 - 1 if x >= 2.0 ** 64 else 0))
    assert ulog.start_timestamp == stamps[0]
    state, links = data["mq_state"], data["mq_links"]
    assert list(state["timestamp"]) == list(data["vehicle_attitude"]["timestamp"]) == stamps
    for k, (t, truth, events) in enumerate(ticks):
        e = t.estimate
        floats = (e.position_w_m + e.velocity_w_m_s + e.attitude_wxyz + e.rate_b_rad_s + t.setpoint_w_m
                  + t.setpoint_velocity_w_m_s + (math.degrees(t.fold_rad), math.degrees(t.fold_command_rad)))
        names = ["x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", *(f"q_wxyz[{i}]" for i in range(4)), "p_rad_s",
                 "q_rad_s", "r_rad_s", "sp_x_m", "sp_y_m", "sp_z_m", "sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "fold_deg",
                 "fold_cmd_deg"]
        assert _same([state[n][k] for n in names], [_f32(x) for x in floats]), k
        assert state["step_index"][k] == min(32767, max(-32768, t.step_index))
        assert state["mode"][k] == (MODES.index(t.mode) if t.mode in MODES else 255)
        assert state["armed"][k] == t.armed
        assert state["failsafe"][k] == (FAILSAFE_ACTIONS.index(t.failsafe) if t.failsafe in FAILSAFE_ACTIONS else 255)
        assert _same([links[n][k] for n in ("mocap_age_s", "imu_age_s", "serial_age_s", "ground_link_age_s", "battery_v")],
                     [_age32(t.mocap_age_s), _age32(t.imu_age_s), _age32(t.serial_age_s), _age32(t.ground_link_age_s),
                      _f32(t.battery_v)])
        lp = data["vehicle_local_position"]
        assert _same([lp[n][k] for n in ("x", "y", "z", "vx", "vy", "vz")],
                     [_f32(x) for x in frames.enu_to_ned(e.position_w_m) + frames.enu_to_ned(e.velocity_w_m_s)])
        assert _same([data["vehicle_attitude"][f"q[{i}]"][k] for i in range(4)],
                     [_f32(x) for x in frames.enu_flu_to_ned_frd(e.attitude_wxyz)])
    flying = [(s, t.control) for s, (t, _, _) in zip(stamps, ticks) if t.control is not None]
    control = data.get("mq_control", {"timestamp": []})
    assert list(control["timestamp"]) == [s for s, _ in flying]
    for k, (_, c) in enumerate(flying):
        names = ["mass_est_kg", *(f"fd_n[{i}]" for i in range(3)), *(f"td_nm[{i}]" for i in range(3)),
                 *(f"rotor_rad_s[{i}]" for i in range(4)), *(f"thrust_n[{i}]" for i in range(4))]
        values = ((c.mass_estimate_kg,) + c.force_disturbance_w_n + c.torque_disturbance_b_nm + c.rotor_speed_rad_s
                  + c.rotor_thrust_n)
        assert _same([control[n][k] for n in names], [_f32(x) for x in values]) and control["saturated"][k] == c.saturated
    true = [(s, truth) for s, (_, truth, _) in zip(stamps, ticks) if truth is not None]
    if true:
        got = data["mq_truth"]
        assert list(got["timestamp"]) == [s for s, _ in true]
        for k, (_, (x, y, z, fold)) in enumerate(true):
            assert _same([got[n][k] for n in ("x_m", "y_m", "z_m", "fold_deg")],
                         [_f32(x), _f32(y), _f32(z), _f32(math.degrees(fold))])
    else:
        assert "mq_truth" not in data
    expected = [(LEVELS.get(e.severity, b"6")[0], s, e.text) for s, (_, _, events) in zip(stamps, ticks) for e in events]
    assert [(m.log_level, m.timestamp, m.message) for m in ulog.logged_messages] == expected
    assert [(ts, text) for ts, _, text in own_texts] == [(s, text) for _, s, text in expected]
    assert len(own["mq_state"]["timestamp"]) == len(ticks)  # our reader (mq-sim plot) sees every tick too


@settings(max_examples=examples(300), deadline=None)
@given(st.lists(odd.odd_floats, min_size=26, max_size=26), st.integers(0, 2 ** 64 - 1), st.integers(-32768, 32767),
       st.integers(0, 255), st.booleans())
def test_one_struct_for_several_topics_is_each_topics_data_message_joined(floats, time_us, step, mode, armed) -> None:
    enc = UlogEncoder(ULOG_TOPICS)
    packer = enc.packer(("mq_links", "mq_state", "vehicle_attitude"))
    links, state, q = tuple(floats[:5]), tuple(floats[5:26]), tuple(floats[22:26])  # 21 floats of mq_state
    state_values = state[:6] + (state[6:10],) + state[10:] + (step, mode, armed, 3)
    try:
        expected = (enc.data("mq_links", time_us, links) + enc.data("mq_state", time_us, state_values)
                    + enc.data("vehicle_attitude", time_us, (q,)))
    except OverflowError:  # a finite float beyond float32: neither packs it
        with pytest.raises(OverflowError):
            packer.struct.pack(packer.headers[0], time_us, *links, packer.headers[1], time_us, *state, step, mode,
                               armed, 3, packer.headers[2], time_us, *q)
        return
    assert packer.struct.pack(packer.headers[0], time_us, *links, packer.headers[1], time_us, *state, step, mode, armed,
                              3, packer.headers[2], time_us, *q) == expected
