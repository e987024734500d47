"""The real daemon flying the real firmware: `mq-sim sitl --firmware` (the built sketch in an
emulated ATmega328P, sim_bridge/firmware_sitl.py) on a real pty, the mocap on UDP."""

from __future__ import annotations

import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

from sim_bridge.firmware import ELF, HANG_FLIGHT_ELF
from sim_bridge.scenarios import run_scenario
from tests.helpers import first_line, free_udp_port
from tests.test_sitl import BIN, ROOT, WORLD, circle_metrics, daemon_config, run_dirs, start_daemon

pytestmark = pytest.mark.xdist_group("firmware-sitl")  # its tests share one module fixture: one worker builds it (make test: --dist loadgroup)

CIRCLE_BOUNDS = {"max_track_err_m": 0.050, "rms_track_err_m": 0.020}  # tests/test_scenarios.py's circle-morph bounds


class FirmwareSim:
    """`mq-sim sitl --firmware` as a child process; its stdout is collected as it comes."""

    def __init__(self, tmp: Path, duration_s: float, port: int, *extra: str, elf: Path = ELF) -> None:
        if not elf.exists():
            raise FileNotFoundError(f"{elf} is not built: run `make firmware`")
        self.truth = tmp / "truth.csv"
        self.proc = subprocess.Popen(
            [str(BIN / "mq-sim"), "sitl", "--lockstep", "--firmware", str(elf), "--world", str(WORLD), "--duration",
             str(duration_s), "--mocap-port", str(port), "--truth-log", str(self.truth), *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        line = first_line(self.proc)
        assert line.startswith("serial: "), line + self.proc.stderr.read()
        self.pty = line.split(": ", 1)[1].strip()
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True)
        self._reader.start()

    def finish(self, timeout: float) -> tuple[str, str]:
        err = self.proc.stderr.read() if self.proc.wait(timeout=timeout) is not None else ""
        self._reader.join(timeout=10)
        return "".join(self.lines), err


@pytest.fixture(scope="module")
def firmware_flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("firmware-lockstep")
    port = free_udp_port()
    sim = FirmwareSim(tmp, 36.0, port)
    daemon = start_daemon(daemon_config(tmp, "sensor"), sim, port)
    out, err = sim.finish(timeout=600)
    _, daemon_err = daemon.communicate(timeout=30)
    return tmp, sim, out, err, daemon, daemon_err


def test_circle_morph_through_the_emulated_firmware_flies_within_its_bounds_and_agrees_with_in_process(firmware_flight):
    tmp, sim, out, err, daemon, daemon_err = firmware_flight
    assert sim.proc.returncode == 0, err
    assert daemon.returncode == 0, daemon_err
    for event in ("armed", "step 3/9: circle", "step 9/9: land", "landed"):
        assert f"mq-companion: info: {event}\n" in daemon_err, daemon_err[-3000:]
    assert "failsafe" not in daemon_err
    flight, truth = pd.read_csv(run_dirs(tmp)[-1] / "flight.csv"), pd.read_csv(sim.truth)
    measured = circle_metrics(flight, truth)
    in_process = run_scenario("circle-morph", "asmc", 0).metrics
    # The emulated board adds an error of its own that the in-process runner does not model (the
    # sketch's MPU-6050 point samples through its 42 Hz DLPF, its ESC frames and 0.5 µs pulses, the
    # servo's pulse jitter), about the same in millimetres whatever the controller: seed 0, 21.2 / 12.1
    # against 14.7 / 11.0 mm max / rms; with the rotor-drag moment fed forward (issue 11) 14.8 / 9.1
    # against 8.5 / 5.7 mm, when the in-process flight with the DLPF alone gives 9.2 / 6.3 mm
    # (tests/bench/diag_imu_sampling.py --cutoffs 42). So: within 20 % + 4 mm (rms) and 50 % + 5 mm
    # (the max, one sample at a fold) of in-process, and better than it only by noise.
    for key, bound in CIRCLE_BOUNDS.items():
        assert measured[key] <= bound, (key, measured[key])
        rel, floor_m = (0.20, 0.004) if key.startswith("rms") else (0.50, 0.005)
        assert measured[key] <= in_process[key] * (1.0 + rel) + floor_m, (key, measured, in_process)
        assert measured[key] >= in_process[key] * (1.0 - rel), (key, measured, in_process)
    assert_at_rest(truth)  # landed, and the pins say motors off


def test_the_firmware_run_reports_its_board(firmware_flight):
    _, _, out, *_ = firmware_flight
    assert out.count("board: BOOT (protocol 1)") == 1
    summary = re.search(r"firmware: 36\.000 s emulated .*; 1 boots; longest loop\(\) pass (\d+) cycles.*; (\d+) IMU reads; "
                        r"(\d+) TX overruns", out)
    assert summary, out[-2000:]
    longest, reads, overruns = (int(g) for g in summary.groups())
    assert reads == pytest.approx(36.0 * 400, rel=0.01)  # the firmware read the chip at 400 Hz
    assert overruns == 0 and 0 < longest < 16_000_000 * 0.005  # no pass as long as two IMU periods


def test_kill_9_in_flight_every_esc_pulse_is_at_minimum_within_100_ms_and_a_restart_does_not_restart_the_motors(tmp_path):
    port = free_udp_port()
    config = daemon_config(tmp_path, "sensor")
    sim = FirmwareSim(tmp_path, 8.0, port, "--daemon-loss", "2")
    daemon = start_daemon(config, sim, port)
    for line in daemon.stderr:  # lockstep: the simulator is where the daemon is
        if "step 2/9: hover" in line:
            break
    daemon.send_signal(signal.SIGKILL)
    daemon.communicate(timeout=10)
    deadline = time.monotonic() + 60.0
    while not any(line.startswith("pins: every ESC at minimum") for line in sim.lines):
        assert time.monotonic() < deadline and sim.proc.poll() is None, "".join(sim.lines)
        time.sleep(0.1)
    restarted = start_daemon(config, sim, port)
    out, err = sim.finish(timeout=300)
    restarted.send_signal(signal.SIGTERM)
    _, restarted_err = restarted.communicate(timeout=30)
    assert sim.proc.returncode == 0, err
    assert "the daemon is gone" in out
    stops = re.findall(r"pins: every ESC at minimum at ([\d.]+) s, ([\d.]+) s after the last command frame in", out)
    assert len(stops) == 1, out
    stopped_at, after_s = float(stops[0][0]), float(stops[0][1])
    assert after_s <= 0.100
    truth = pd.read_csv(sim.truth)
    assert truth[truth.time_s < stopped_at - 0.2].armed.max() == 1  # the motors ran until the kill
    assert truth[truth.time_s > stopped_at].armed.max() == 0  # and never again: the restart stays disarmed
    assert "restart after an unclean stop" in restarted_err and "not resuming the mission" in restarted_err
    second = pd.read_csv(run_dirs(tmp_path)[-1] / "flight.csv")
    assert len(second) > 100 and set(second["mode"]) == {"disarmed"}  # it ran, and sent the board disarmed commands


def assert_at_rest(truth) -> None:
    """On the floor and disarmed over the run's last second. Not its last sample alone: resting with
    the motors off, the plant's contact flag flickers (hops of 9 µm with the servo's pulses), and
    since the actuation prediction the hang test's run ends on one of them."""
    rest = truth[truth.time_s > truth.time_s.iloc[-1] - 1.0]
    assert (rest.armed == 0).all() and rest.z_m.max() < 0.04 and rest.on_ground.mean() > 0.5, rest.describe()


HANG_FLIGHT_S = 9.0  # the Makefile's HANG_FLIGHT_MS: that test build's loop() stops this long after power-on


def test_a_firmware_hang_in_flight_is_reset_by_the_avr_watchdog_and_the_daemon_lands(tmp_path):
    """The test build's loop() stops 9 s after power-on, in the circle; the AVR watchdog resets the
    board; the daemon sees BOOT and lands (failsafe `board_restart`), as SAFETY.md's table says."""
    port = free_udp_port()
    sim = FirmwareSim(tmp_path, 24.0, port, elf=HANG_FLIGHT_ELF)
    daemon = start_daemon(daemon_config(tmp_path, "sensor"), sim, port)
    out, err = sim.finish(timeout=600)
    _, daemon_err = daemon.communicate(timeout=30)
    assert sim.proc.returncode == 0, err
    boots = [float(t) for t in re.findall(r"board: BOOT \(protocol 1\) at ([\d.]+) s", out)]
    assert len(boots) == 2 and HANG_FLIGHT_S + 0.050 <= boots[1] <= HANG_FLIGHT_S + 0.150, out  # 60 ms watchdog, then boot
    assert "failsafe: the Arduino restarted in flight" in daemon_err, daemon_err[-3000:]
    assert "terminate" not in daemon_err and "IMU lost for good" not in daemon_err, daemon_err[-3000:]
    flight, truth = pd.read_csv(run_dirs(tmp_path)[-1] / "flight.csv"), pd.read_csv(sim.truth)
    assert "landed" in " ".join(flight.events.dropna()) and flight["mode"].iloc[-1] == "disarmed"
    hung = truth[(truth.time_s > HANG_FLIGHT_S - 1.0) & (truth.time_s < HANG_FLIGHT_S)]
    assert hung.z_m.min() > 1.0 and hung.armed.min() == 1  # it was flying the circle when the board hung
    touchdowns = [(float(t), float(v)) for t, v in re.findall(r"touchdown: at ([\d.]+) s, ([\d.]+) m/s down", out)]
    landing = [(t, v) for t, v in touchdowns if t > HANG_FLIGHT_S]
    assert landing and landing[0][1] < 1.0, touchdowns  # it came down on the landing, softly
    after = truth[truth.time_s > boots[1] + 0.5]
    assert after.z_m.max() < hung.z_m.max() + 0.2  # and never climbed away after the reset
    assert_at_rest(truth)
