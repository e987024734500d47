"""`mq-sim stack --firmware`: `make demo`'s three processes with the board the built sketch in an
emulated ATmega328P, in real time. The stack comes up and serves the panel; a ground station
over Zenoh arms the vehicle, takes off to 1 m and lands it through the emulated firmware; the
simulator reports how well the emulation kept pace; Ctrl-C stops all three.

As root (CI) it runs as the lab would on a busy machine: the daemon at SCHED_FIFO (its unit's),
the simulated board at the simulator's hardware priority, and two CPU hogs beside them. That is
how it once failed (issue 13): the board fell up to 0.4 s behind real time, and the daemon
refused to arm on stale IMU samples or the board's watchdog tripped while it caught up.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import threading
import urllib.request
from pathlib import Path

import pytest

from groundstation.fleet import Fleet, FleetConfig
from sim_bridge.firmware import ELF
from tests.helpers import BIN, DEPLOY, HARDWARE_PRIORITY, ROOT, cpu_hogs, free_port

pytestmark = pytest.mark.realtime  # on the wall clock: make test runs these alone


def demo_config(tmp: Path, mocap: int, zenoh: int) -> Path:
    """deploy/config/demo.toml with its files found from anywhere, its logs in ``tmp``, and ports of
    its own (a `make demo` running on this machine keeps its own)."""
    text = (DEPLOY / "config" / "demo.toml").read_text()
    text = text.replace('vehicle_file = "../vehicle.toml"', f'vehicle_file = "{DEPLOY / "vehicle.toml"}"')
    text = text.replace('gains_file = "../gains.toml"', f'gains_file = "{DEPLOY / "gains.toml"}"')
    text = re.sub(r'directory = "[^"]*"', f'directory = "{tmp / "logs"}"', text)
    text = re.sub(r"^listen_port = \d+", f"listen_port = {mocap}", text, flags=re.M)
    text = text.replace('listen = ["tcp/127.0.0.1:7447"]', f'listen = ["tcp/127.0.0.1:{zenoh}"]')
    if os.geteuid() == 0:  # the loop at SCHED_FIFO as the unit runs it on the vehicle (CI runs as root)
        text = re.sub(r"^realtime_priority = \d+", "realtime_priority = 50", text, flags=re.M)
    path = tmp / "demo.toml"
    path.write_text(text)
    return path


def test_the_stack_flies_through_the_emulated_firmware_in_real_time(tmp_path):
    assert ELF.exists(), "make firmware builds it (make test does)"
    zport, http = free_port(), free_port()
    config = demo_config(tmp_path, free_port(socket.SOCK_DGRAM), zport)
    # The simulated board is hardware, which never waits for a CPU: at normal priority beside the
    # hogs it fell behind the wall clock. From its start, not once the vehicle is up: it lagged in
    # the seconds before that, too.
    root = os.geteuid() == 0
    hardware = ["--hardware-priority", str(HARDWARE_PRIORITY)] if root else []
    with cpu_hogs(2 if root else 0, 90.0):
        stack = subprocess.Popen([str(BIN / "mq-sim"), "stack", "--config", str(config), "--port", str(http), "--firmware",
                                  *hardware], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(stack.stdout), daemon=True)
        reader.start()
        fleet = Fleet(FleetConfig(connect=(f"tcp/127.0.0.1:{zport}",), history_s=120.0)).open()
        try:
            assert fleet.wait_for_vehicle("sim1", 60.0), "".join(lines)
            assert fleet.wait_for(lambda: any(f"open http://127.0.0.1:{http}" in x for x in lines), 30.0), "".join(lines)
            page = urllib.request.urlopen(f"http://127.0.0.1:{http}/", timeout=10).read()
            assert page  # the panel serves
            assert fleet.wait_for(lambda: fleet.latest("sim1").estimate_converged, 60.0), "".join(lines)
            arm = fleet.command("sim1", "arm")
            assert arm.accepted, arm.reasons
            assert fleet.command("sim1", "takeoff", altitude_m=1.0).accepted
            assert fleet.wait_for(lambda: fleet.latest("sim1").mode == "takeoff", 10.0)
            assert fleet.wait_for(lambda: fleet.latest("sim1").mode == "hold", 30.0), fleet.latest("sim1")
            fleet.wait_for(lambda: False, 2.0)  # hover 2 s
            hover = [t for t in fleet.history("sim1") if t.mode == "hold"][-100:]
            assert len(hover) > 50 and all(abs(t.position_w_m[2] - 1.0) < 0.05 for t in hover), [t.position_w_m for t in hover[-5:]]
            assert fleet.command("sim1", "land").accepted
            assert fleet.wait_for(lambda: fleet.latest("sim1").mode == "disarmed", 30.0), fleet.latest("sim1")
            assert not [e.text for e in fleet.events("sim1") if "failsafe" in e.text]
        finally:
            fleet.close()
            stack.send_signal(signal.SIGINT)
            stack.wait(timeout=60)
            reader.join(timeout=10)
    out = "".join(lines)
    assert stack.returncode == 0, out
    assert "[sim] board: BOOT (protocol 1)" in out, out
    # One touchdown, the landing: none while it sat on the floor (the servo's pulse jitter once made
    # the simulated legs move, and the vehicle "touched down" many times a second at rest)
    touchdowns = re.findall(r"\[sim\] touchdown: at [\d.]+ s, ([\d.]+) m/s down", out)
    assert len(touchdowns) == 1 and float(touchdowns[0]) < 1.0, [x for x in out.splitlines() if "touchdown" in x or "armed" in x]
    # How well the emulation kept pace is reported (a figure, not a pass mark: make bench measures it)
    assert re.search(r"\[sim\] firmware: [\d.]+ s emulated in [\d.]+ s \(real-time factor [\d.]+\)", out), out
    assert re.search(r"\[sim\] latency: .*; (kept real time|fell behind real time \d+ times, at most \d+ ms)", out), out
    # The poses that queued while the daemon started are dropped as stale, not counted as a flood
    # (make demo counted 13 as one): a flood count is a sign of an attack or a misconfigured bridge.
    mocap = re.search(r"mq-companion: mocap: poses=[^\n]*", out)
    assert mocap and mocap.group(0).endswith("flood_dropped=0"), mocap.group(0) if mocap else out
