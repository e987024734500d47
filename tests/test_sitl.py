"""Software in the loop: the real daemon process against the simulator process, over a real pty and UDP."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from companion.daemon.logs import FLIGHT_LOG_COLUMNS
from companion.links import arduino as wire
from sim_bridge.scenarios import run_scenario
from tests.helpers import first_line, free_udp_port, hardware_priority, paced_as_hardware

pytestmark = pytest.mark.realtime  # on the wall clock: make test runs these alone

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
MISSION = ROOT / "deploy" / "missions" / "circle-morph-flight.yaml"
WORLD = ROOT / "deploy" / "worlds" / "circle-morph.toml"


def daemon_config(tmp: Path, clock: str) -> Path:
    text = (ROOT / "deploy" / "config" / "sitl.toml").read_text()
    text = text.replace('vehicle_file = "../vehicle.toml"', f'vehicle_file = "{ROOT / "deploy" / "vehicle.toml"}"')
    text = text.replace('gains_file = "../gains.toml"', f'gains_file = "{ROOT / "deploy" / "gains.toml"}"')
    text = re.sub(r'directory = "[^"]*"', f'directory = "{tmp / "logs"}"', text)
    text = text.replace('clock = "sensor"', f'clock = "{clock}"')
    if clock == "wall":  # on the wall clock the loop runs as on the vehicle: SCHED_FIFO (CI runs as root)
        text = re.sub(r"realtime_priority = \d+", "realtime_priority = 50", text)
    path = tmp / f"companion-{clock}.toml"
    path.write_text(text)
    return path


class Sim:
    """`mq-sim sitl` as a child process; its first line is the pty path."""

    def __init__(self, tmp: Path, mode: str, duration_s: float, port: int) -> None:
        self.truth = tmp / "truth.csv"
        self.proc = subprocess.Popen(
            [str(BIN / "mq-sim"), "sitl", f"--{mode}", "--world", str(WORLD), "--duration", str(duration_s),
             "--mocap-port", str(port), "--truth-log", str(self.truth)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
            preexec_fn=hardware_priority if mode == "realtime" else None)  # a board is never held off its CPU
        line = first_line(self.proc)
        assert line.startswith("serial: "), line + self.proc.stderr.read()
        self.pty = line.split(": ", 1)[1].strip()

    def finish(self, timeout: float) -> tuple[str, str]:
        out, err = self.proc.communicate(timeout=timeout)
        return out, err


def start_daemon(config: Path, sim: Sim, port: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [str(BIN / "mq-companion"), "--config", str(config), "--serial-port", sim.pty, "--mocap-port", str(port),
         "--mission", str(MISSION), "--autostart", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def run_dirs(tmp: Path) -> list[Path]:
    return sorted(p for p in (tmp / "logs").iterdir() if p.is_dir())


def circle_metrics(flight: pd.DataFrame, truth: pd.DataFrame) -> dict:
    """The circle-morph metrics of the in-process scenario, from the daemon's log and the simulator's truth."""
    circle = flight[flight.step_index == 2]
    t0 = circle.time_s.iloc[0]
    circle = circle[circle.time_s >= t0 + 5.0]
    true = np.column_stack([np.interp(circle.time_s, truth.time_s, truth[c]) for c in ("x_m", "y_m", "z_m")])
    error = np.linalg.norm(true - circle[["sp_x_m", "sp_y_m", "sp_z_m"]].to_numpy(), axis=1)
    return {"max_track_err_m": float(error.max()), "rms_track_err_m": float(np.sqrt(np.mean(error ** 2)))}


@pytest.fixture(scope="module")
def lockstep_flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lockstep")
    port = free_udp_port()
    sim = Sim(tmp, "lockstep", 36.0, port)
    daemon = start_daemon(daemon_config(tmp, "sensor"), sim, port)
    sim_out, sim_err = sim.finish(timeout=240)
    _, daemon_err = daemon.communicate(timeout=30)
    return tmp, sim, sim_out, sim_err, daemon, daemon_err


def test_lockstep_flight_takes_off_flies_the_circle_lands_and_disarms(lockstep_flight):
    tmp, sim, _, sim_err, daemon, daemon_err = lockstep_flight
    assert sim.proc.returncode == 0, sim_err
    assert daemon.returncode == 0, daemon_err
    for event in ("armed", "step 1/9: takeoff", "step 3/9: circle", "step 9/9: land", "landed"):
        assert f"mq-companion: info: {event}\n" in daemon_err
    flight = pd.read_csv(run_dirs(tmp)[-1] / "flight.csv")
    truth = pd.read_csv(sim.truth)
    assert flight["mode"].iloc[-1] == "disarmed"
    assert truth.on_ground.iloc[-1] == 1 and truth.armed.iloc[-1] == 0
    assert truth.z_m.max() > 1.15  # it flew


# SITL against the in-process run: within 20 % and an allowance of its own. The daemon over a pty
# and UDP (the board's sample timing, the serial and mocap transport) adds an error that does not
# scale with the in-process one now that that is 8.5 / 5.9 mm max / rms: seed 0, SITL flew
# 10.1 / 6.6 mm with the actuation prediction off (in-process 8.5 / 5.7) and 11.3 / 7.1 mm with it on.
SITL_ALLOWANCE_M = {"max_track_err_m": 0.002, "rms_track_err_m": 0.001}


def assert_sitl_agrees(sitl: dict, in_process: dict) -> None:
    for key, allowance in SITL_ALLOWANCE_M.items():
        assert abs(sitl[key] - in_process[key]) <= 0.20 * in_process[key] + allowance, (key, sitl[key], in_process[key])


def test_lockstep_sitl_agrees_with_the_in_process_run(lockstep_flight):
    tmp, sim, *_ = lockstep_flight
    sitl = circle_metrics(pd.read_csv(run_dirs(tmp)[-1] / "flight.csv"), pd.read_csv(sim.truth))
    assert_sitl_agrees(sitl, run_scenario("circle-morph", "asmc", 0).metrics)


def test_logs_open_in_the_standard_tools(lockstep_flight):
    tmp, *_ = lockstep_flight
    run = run_dirs(tmp)[-1]
    flight = pd.read_csv(run / "flight.csv")
    assert list(flight.columns) == list(FLIGHT_LOG_COLUMNS)
    events = flight.events.dropna().tolist()
    assert events[:2] == ["info: companion first start: disarmed",
                          "info: armed | info: mission 'circle-morph-flight' started | info: step 1/9: takeoff"], events[:3]
    assert flight.loc[flight.events == "info: landed", "mode"].tolist() == ["disarmed"]
    assert (flight.failsafe == "none").all() and (flight.battery_v.iloc[1:] > 11.0).all()  # the first tick precedes any report
    assert len(flight) == pytest.approx(36.0 * 400, rel=0.01)
    assert flight.time_s.is_monotonic_increasing
    dump = subprocess.run([sys.executable, str(BIN / "mavlogdump.py"), "--types", "ODOMETRY",
                           "--source-component", "197", str(run / "mavlink.tlog")],
                          capture_output=True, text=True, check=True, env={**os.environ, "TZ": "UTC"})
    odometry = [line for line in dump.stdout.splitlines() if "ODOMETRY" in line]
    assert len(odometry) == pytest.approx(36.0 * 100, rel=0.02)  # every mocap frame that came in
    assert "frame_id : 1" in odometry[0]


def test_realtime_flight_holds_the_loop_rate(tmp_path):
    port = free_udp_port()
    sim = Sim(tmp_path, "realtime", 10.5, port)
    daemon = start_daemon(daemon_config(tmp_path, "wall"), sim, port)
    time.sleep(10.0)
    daemon.send_signal(signal.SIGTERM)
    _, err = daemon.communicate(timeout=20)
    sim.finish(timeout=20)
    assert daemon.returncode == 0, err
    flight = pd.read_csv(run_dirs(tmp_path)[-1] / "flight.csv")
    assert_holds_its_rate(err, flight)
    assert "step 3/9: circle" in err or "step 2/9: hover" in err  # it was flying the mission
    # The mocap tlog, written on the ground thread on the wall clock: every pose that came in.
    dump = subprocess.run([sys.executable, str(BIN / "mavlogdump.py"), "--types", "ODOMETRY", "--source-component", "197",
                           str(run_dirs(tmp_path)[-1] / "mavlink.tlog")], capture_output=True, text=True, check=True)
    poses = int(re.search(r"mocap: poses=(\d+)", err).group(1))
    assert poses > 500 and sum("ODOMETRY" in line for line in dump.stdout.splitlines()) == poses
    # The poses that queued while the daemon started are stale, not a flood (make demo counted 13 as one).
    assert re.search(r"flood_dropped=0\b", err), re.search(r"mocap: poses=[^\n]*", err).group(0)


def test_kill_9_in_flight_the_arduino_watchdog_stops_the_motors_and_a_restart_stays_disarmed(tmp_path):
    port = free_udp_port()
    config = daemon_config(tmp_path, "wall")
    sim = Sim(tmp_path, "realtime", 9.0, port)
    daemon = start_daemon(config, sim, port)
    time.sleep(4.0)  # taking off
    daemon.send_signal(signal.SIGKILL)
    daemon.communicate(timeout=10)
    time.sleep(0.5)
    restarted = start_daemon(config, sim, port)
    time.sleep(2.0)
    restarted.send_signal(signal.SIGTERM)
    _, err = restarted.communicate(timeout=20)
    out, _ = sim.finish(timeout=20)
    stops = re.findall(r"watchdog: motors stopped at ([\d.]+) s, ([\d.]+) s after the last valid command", out)
    assert stops, out
    assert float(stops[0][1]) <= 0.100
    assert "restart after an unclean stop" in err
    assert "not resuming the mission" in err
    second = pd.read_csv(run_dirs(tmp_path)[-1] / "flight.csv")
    assert set(second["mode"]) == {"disarmed"}
    assert (second["armed"] == 0).all()
    told = second.events.dropna().tolist()  # the reason reaches the ground tools as an event, and the log
    assert told and told[0].startswith("warning: companion restart after an unclean stop"), told
    truth = pd.read_csv(sim.truth)
    killed_at = float(stops[0][0])
    assert truth[truth.time_s > killed_at + 0.05].armed.max() == 0  # never armed again


def assert_holds_its_rate(err: str, flight: pd.DataFrame) -> None:
    """400 Hz within 1 %, and no more missed slots than this machine's own jitter explains.

    An overrun is a missed slot (a tick that starts a whole period late). On this shared 2-core
    CI machine even a bare sleep loop under SCHED_FIFO is woken 2–6 ms late now and then, in
    bursts (a hypervisor, not the daemon; `make bench` measures both side by side). Beside two CPU
    hogs the daemon under SCHED_FIFO missed 1.4–2.3 % of its slots here (a bare FIFO sleep loop
    none: most likely a thread of the daemon held off the CPU while it holds the GIL), so up to 5 % are tolerated,
    a bound no load broke; a daemon that cannot keep up misses most of them. `make bench` prints
    the daemon's missed slots on a quiet machine and beside two hogs.
    """
    match = re.search(r"stopped after (\d+) ticks, (\d+) overruns", err)
    assert match, err
    ticks, overruns = int(match.group(1)), int(match.group(2))
    span = flight.time_s.iloc[-1] - flight.time_s.iloc[0]
    assert ticks == len(flight)
    assert (ticks - 1) / span == pytest.approx(400.0, rel=0.01)
    assert overruns <= max(2, ticks // 20), err


def _imu(time_us: int) -> wire.ImuSample:
    return wire.ImuSample(time_us, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0))


def test_serial_faults_are_counted_and_dropped_and_the_loop_keeps_its_rate(tmp_path):
    import tty
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    pty = os.ttyname(slave)
    port = free_udp_port()
    config = daemon_config(tmp_path, "wall")
    daemon = subprocess.Popen([str(BIN / "mq-companion"), "--config", str(config), "--serial-port", pty,
                               "--mocap-port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = daemon.stderr.readline()  # the port is open (and flushed) once the daemon says it is up
    assert "mq-companion: up" in first, first
    encoder = wire.Encoder()
    good = [encoder.encode(_imu(k * 2500)) for k in range(1000)]  # the Arduino's 400 Hz
    frame = good[10]
    bad_crc = frame[:-1] + bytes([frame[-1] ^ 0xFF])
    faults = {100: b"\x00\x13\x37garbage\xff", 200: frame[:9], 300: bad_crc}
    skipped = 400  # a sequence gap: one frame never sent
    with paced_as_hardware():  # this test plays the board: a busy machine must not hold its pace off
        start = time.monotonic()
        for k, data in enumerate(good):
            if k == skipped:
                continue
            os.write(master, faults.get(k, b"") + data)
            # 400 Hz, paced on the wall clock: this is a link test, not a closed loop.
            time.sleep(max(0.0, start + (k + 1) * 0.0025 - time.monotonic()))
    daemon.send_signal(signal.SIGTERM)
    _, err = daemon.communicate(timeout=20)
    os.close(master)
    os.close(slave)
    err = first + err
    assert daemon.returncode == 0, err
    counters = dict(re.findall(r"(\w+)=(\d+)", re.search(r"serial uplink: (.*)", err).group(1)))
    assert int(counters["frames_ok"]) == 999
    assert int(counters["bad_crc"]) + int(counters["truncated"]) == 2  # the cut-off frame and the bad CRC
    assert int(counters["seq_gaps"]) >= 1
    assert int(counters["garbage_bytes"]) >= 10
    assert_holds_its_rate(err, pd.read_csv(run_dirs(tmp_path)[-1] / "flight.csv"))


def test_input_ages_are_logged(lockstep_flight):
    tmp, *_ = lockstep_flight
    flight = pd.read_csv(run_dirs(tmp)[-1] / "flight.csv")
    flying = flight[flight["mode"] == "mission"]
    # Mocap at 100 Hz with 10 ms latency: a pose is never older than ~20 ms; the IMU is each tick's.
    assert 0.0 <= flying.mocap_age_s.min() and flying.mocap_age_s.max() < 0.025
    assert flying.imu_age_s.max() < 0.003


def test_a_daemon_whose_log_reader_is_gone_flies_on_and_stops_on_sigterm(tmp_path):
    """Its stderr's reader goes (the parent that started it died; a journal that went away): the
    lines are dropped and counted, the loop flies on. Before, the first line raised BrokenPipeError
    on the loop thread (the actuator frames stopped: the board's watchdog would have cut the motors
    in flight), and the process then hung on SIGTERM until killed with -9."""
    port = free_udp_port()
    sim = Sim(tmp_path, "realtime", 12.0, port)
    daemon = start_daemon(daemon_config(tmp_path, "wall"), sim, port)
    assert "mq-companion: up" in daemon.stderr.readline()
    daemon.stderr.close()  # before "armed", "mission started", ...: every later line has no reader
    time.sleep(8.0)
    alive = daemon.poll() is None
    daemon.send_signal(signal.SIGTERM)
    code = daemon.wait(timeout=20)  # a hang fails here
    sim.finish(timeout=20)
    assert alive and code == 0
    flight = pd.read_csv(run_dirs(tmp_path)[-1] / "flight.csv")
    assert flight.time_s.iloc[-1] - flight.time_s.iloc[0] > 7.0  # it ticked all along
    assert (flight["mode"] == "mission").any()  # and flew the mission it was given, silently


def test_ctrl_c_ends_a_simulator_started_with_sigint_ignored_and_it_says_what_the_world_saw(tmp_path):
    """A script that starts `mq-sim sitl ... &` (a background job of a non-interactive shell) hands
    it SIGINT ignored, and Python leaves an ignored SIGINT ignored: Ctrl-C (`kill -INT`) did nothing,
    the run went on until killed, and its summary was lost. So it was for tests/test_firmware_missions.py
    whenever `make test` itself ran in the background. `trap "" INT` starts it exactly so."""
    port = free_udp_port()
    proc = subprocess.Popen(
        ["sh", "-c", 'trap "" INT; exec "$@"', "sh", str(BIN / "mq-sim"), "sitl", "--realtime", "--world", str(WORLD),
         "--duration", "600", "--mocap-port", str(port), "--truth-log", str(tmp_path / "truth.csv")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert first_line(proc).startswith("serial: ")
        time.sleep(1.0)  # flying on its own: no daemon, the rotors idle on the ground
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)  # a simulator that ignores it fails here
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "latency: no samples" in out, out  # the summary a run ends with
    truth = pd.read_csv(tmp_path / "truth.csv")
    assert 0.5 < truth.time_s.iloc[-1] < 60.0  # it flew, and stopped when told


def test_a_lockstep_simulator_waits_as_long_as_it_is_told_for_a_daemon_and_says_so_when_none_comes(tmp_path):
    """`--reply-timeout`: a daemon under valgrind or a debugger takes minutes to open the port, and
    the default 30 s ended the run under it (`make bench` counts the daemon's instructions so)."""
    port = free_udp_port()
    start = time.monotonic()
    run = subprocess.run([str(BIN / "mq-sim"), "sitl", "--lockstep", "--world", str(WORLD), "--duration", "5",
                          "--mocap-port", str(port), "--reply-timeout", "1.5"], capture_output=True, text=True, cwd=ROOT,
                         timeout=60)
    waited = time.monotonic() - start
    assert run.returncode == 1, run.stderr
    assert "no actuator frame from the daemon for 1.5 s (simulated time 0.000 s)" in run.stderr
    assert waited >= 1.5  # it waited the time it was given (no upper bound: the machine may be busy)
    bad = subprocess.run([str(BIN / "mq-sim"), "sitl", "--lockstep", "--reply-timeout", "0"], capture_output=True,
                         text=True, cwd=ROOT, timeout=60)
    assert bad.returncode == 2 and "--reply-timeout must be positive seconds, not 0.0" in bad.stderr


def test_the_stack_refuses_a_hardware_priority_it_cannot_set_and_says_why():
    """`mq-sim stack --hardware-priority N` runs the simulated board at SCHED_FIFO N; a priority the
    system refuses is an error that names the option and why, and nothing is left running."""
    run = subprocess.run([str(BIN / "mq-sim"), "stack", "--hardware-priority", "100", "--port", "0"],
                         capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert run.returncode == 1, run.stdout + run.stderr
    assert "--hardware-priority 100: the simulator cannot run at SCHED_FIFO priority 100" in run.stdout, run.stdout
    assert "a priority from 1 to 99" in run.stdout, run.stdout
    assert "simulator up" not in run.stdout  # it stopped there: no daemon, no panel was started
