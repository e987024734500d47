"""A daemon held off the CPU (SIGSTOP/SIGCONT for 100 ms), as a busy machine does, in real-time SITL.

Bug reports: on a loaded machine the daemon printed "the loop ran at 369 Hz, not 400: ...
loop.rate_hz must match the sketch's IMU rate", a wrong diagnosis of a CPU shortage; on the sensor
clock (deploy/config/sitl.toml with mq-sim sitl --realtime) the board's watchdog fired 13 times in
17 s while the daemon reported 0 overruns. Now the wall clock counts the stall and names its cause,
and the sensor clock says the stalls exist and where such a run belongs.
"""

from __future__ import annotations

import signal
import subprocess
import time

import pytest

from tests.helpers import first_line, free_udp_port, hardware_priority
from tests.test_sitl import BIN, ROOT, WORLD, daemon_config

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


def held_daemon(tmp, clock: str, stalls: int = 4, stall_s: float = 0.1) -> str:
    port = free_udp_port()
    sim = subprocess.Popen([str(BIN / "mq-sim"), "sitl", "--realtime", "--world", str(WORLD), "--duration", "14",
                            "--mocap-port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                           preexec_fn=hardware_priority)
    line = first_line(sim)
    assert line.startswith("serial: "), line + sim.stderr.read()
    daemon = subprocess.Popen([str(BIN / "mq-companion"), "--config", str(daemon_config(tmp, clock)), "--serial-port",
                               line.split(": ", 1)[1].strip(), "--mocap-port", str(port)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        time.sleep(3.0)
        for _ in range(stalls):
            daemon.send_signal(signal.SIGSTOP)
            time.sleep(stall_s)
            daemon.send_signal(signal.SIGCONT)
            time.sleep(1.2)
        time.sleep(5.5)  # the sensor clock judges 5 s windows
    finally:
        daemon.send_signal(signal.SIGCONT)
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=30)
        sim.kill()
        sim.communicate(timeout=30)
    assert daemon.returncode == 0, err
    return err


def test_on_the_wall_clock_a_stall_is_counted_and_named_held_off_the_cpu(tmp_path):
    err = held_daemon(tmp_path, "wall")
    assert "held off the CPU" in err, err
    assert "must match the sketch's IMU rate" not in err, err


def test_on_the_sensor_clock_real_time_stalls_are_reported_with_where_the_run_belongs(tmp_path):
    err = held_daemon(tmp_path, "sensor")
    assert "the simulator runs in real time on the sensor clock" in err and 'loop.clock = "wall"' in err, err
