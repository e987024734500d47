"""The daemon flies with two CPU hogs beside it (real-time SITL, SCHED_FIFO as the systemd unit).

Bug report: on a loaded machine (load 6-9 on 2 cores) `make demo` refused to arm ("IMU stale:
newest sample 112 ms old"), 10 540 of 70 230 ticks were overruns, the worst tick interval 266 ms.
With the loop at SCHED_FIFO, its ground work on its own thread and that thread ahead of other
processes, a take-off, hover and landing must fly through two busy processes on this 2-core
machine with no failsafe. The rate and latency figures are `make bench`'s (never asserted here).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time

import pandas as pd
import pytest

from tests.helpers import cpu_hogs, first_line, free_udp_port, hardware_priority
from tests.test_sitl import BIN, ROOT, daemon_config, run_dirs

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

MISSION = """format: morphquad-mission
version: 1
name: hover-beside-hogs
steps:
  - {kind: takeoff, altitude_m: 1.0}
  - {kind: hover, duration_s: 6}
  - {kind: land}
"""


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (CI runs as root), as the systemd unit has it")
def test_take_off_hover_and_land_with_two_cpu_hogs_beside_the_daemon(tmp_path):
    (tmp_path / "hover.yaml").write_text(MISSION)
    port = free_udp_port()
    with cpu_hogs(2, 40.0):
        sim = subprocess.Popen([str(BIN / "mq-sim"), "sitl", "--realtime", "--world",
                                str(ROOT / "deploy" / "worlds" / "hover-morph.toml"), "--duration", "30",
                                "--mocap-port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               cwd=ROOT, preexec_fn=hardware_priority)
        line = first_line(sim)
        assert line.startswith("serial: "), line + sim.stderr.read()
        daemon = subprocess.Popen([str(BIN / "mq-companion"), "--config", str(daemon_config(tmp_path, "wall")),
                                   "--serial-port", line.split(": ", 1)[1].strip(), "--mocap-port", str(port),
                                   "--mission", str(tmp_path / "hover.yaml"), "--autostart"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        deadline = time.monotonic() + 28.0
        log_dir = tmp_path / "logs"
        landed = False
        while time.monotonic() < deadline and not landed:
            time.sleep(1.0)
            runs = run_dirs(tmp_path) if log_dir.exists() else []
            if runs and (runs[-1] / "flight.csv").exists():
                try:
                    landed = "info: landed" in " ".join(pd.read_csv(runs[-1] / "flight.csv").events.dropna())
                except (pd.errors.EmptyDataError, pd.errors.ParserError):
                    pass
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=30)
        sim.kill()
        sim.communicate(timeout=30)
    assert daemon.returncode == 0, err
    assert landed, err
    failsafes = [x for x in re.findall(r"failsafe: .*", err) if not x.endswith(": warn")]
    assert not failsafes, err
    print(re.search(r"stopped after .*", err).group(0))  # the figures, for the log; make bench measures them
