"""Daemon benchmark, in SITL real time at 400 Hz: achieved rate, loop jitter, CPU, and the
latency from an IMU sample leaving the simulated Arduino to the actuator frame coming back.

The baseline measured in the same run is a bare sleep loop at the same rate: the jitter the
machine itself imposes on any process that sleeps 2.5 ms, whatever it runs.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SECONDS = 8.0


def _sleep_loop_jitter(rate_hz: float, seconds: float) -> np.ndarray:
    period, lateness = 1.0 / rate_hz, []
    next_tick = time.monotonic()
    for _ in range(int(seconds * rate_hz)):
        next_tick += period
        pause = next_tick - time.monotonic()
        if pause > 0.0:
            time.sleep(pause)
        lateness.append(time.monotonic() - next_tick)
    return np.array(lateness)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run() -> list[tuple[str, str]]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.close()
        config = Path(tmp) / "companion.toml"
        text = (ROOT / "deploy" / "config" / "sitl.toml").read_text()
        text = text.replace('clock = "sensor"', 'clock = "wall"')
        text = re.sub(r"realtime_priority = \d+", "realtime_priority = 50" if os.geteuid() == 0 else "realtime_priority = 0", text)
        text = re.sub(r'directory = "[^"]*"', f'directory = "{tmp}/logs"', text)
        text = text.replace('"../vehicle.toml"', f'"{ROOT}/deploy/vehicle.toml"').replace('"../gains.toml"', f'"{ROOT}/deploy/gains.toml"')
        config.write_text(text)
        sim = subprocess.Popen([str(BIN / "mq-sim"), "sitl", "--realtime", "--duration", str(SECONDS + 1.0),
                                "--mocap-port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        pty = sim.stdout.readline().split(": ", 1)[1].strip()
        daemon = subprocess.Popen([str(BIN / "mq-companion"), "--config", str(config), "--serial-port", pty,
                                   "--mocap-port", str(port), "--mission", str(ROOT / "deploy/missions/circle-morph-flight.yaml"),
                                   "--autostart"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(0.5)
        cpu0, wall0 = _cpu_s(daemon.pid), time.monotonic()
        time.sleep(SECONDS - 0.5)
        cpu = (_cpu_s(daemon.pid) - cpu0) / (time.monotonic() - wall0)
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=20)
        sim_out, _ = sim.communicate(timeout=20)
        run_dir = sorted(p for p in (Path(tmp) / "logs").iterdir() if p.is_dir())[-1]
        times = np.loadtxt(run_dir / "flight.csv", delimiter=",", skiprows=1, usecols=0)
    intervals = np.diff(times)
    jitter = np.abs(intervals - 0.0025) * 1e3
    overruns = re.search(r"stopped after (\d+) ticks, (\d+) overruns", err)
    latency = re.search(r"p50 ([\d.]+) ms p99 ([\d.]+) ms over (\d+)", sim_out)
    rows.append(("achieved loop rate", f"{(len(times) - 1) / (times[-1] - times[0]):7.2f} Hz (400 configured), "
                                        f"{overruns.group(2) if overruns else '?'} missed slots in {overruns.group(1) if overruns else '?'} ticks"))
    rows.append(("loop jitter |Δt − 2.5 ms|", f"p50 {np.percentile(jitter, 50):.3f} ms, p99 {np.percentile(jitter, 99):.3f} ms, "
                                               f"max {jitter.max():.3f} ms"))
    rows.append(("daemon CPU", f"{cpu * 100:5.1f} % of one core (flying the circle-morph mission)"))
    if latency:
        rows.append(("IMU sample out → actuator frame back (simulator's view)",
                     f"p50 {latency.group(1)} ms, p99 {latency.group(2)} ms over {latency.group(3)} samples"))
        rows.append(("  goal (issue 4): p99 ≤ 1 ms", "met" if float(latency.group(2)) <= 1.0 else "NOT met"))
    base = _sleep_loop_jitter(400.0, 4.0) * 1e3
    rows.append(("baseline: a bare 400 Hz sleep loop, lateness", f"p50 {np.percentile(base, 50):.3f} ms, "
                                                                 f"p99 {np.percentile(base, 99):.3f} ms, max {base.max():.3f} ms"))
    return rows
