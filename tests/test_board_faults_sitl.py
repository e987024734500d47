"""The Arduino's clock jumps and the board restarts in flight, against the real daemon (real-time SITL).

Bug reports: one valid IMU frame with a jumped timestamp, or a board reboot (micros() restarting),
left the daemon's IMU clock offset wrong for good: on the ground "IMU stale: newest sample 9331 ms
old" while samples arrived at 400 Hz, in flight "IMU lost (312 ms): terminate". Now: an odd stamp is
dropped, a new time base is re-synchronised, BOOT starts one at once, and a restart in flight is the
`board_restart` failsafe (deploy/SAFETY.md): land, then disarm.
"""

from __future__ import annotations

import re
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from tests.helpers import first_line, free_udp_port, hardware_priority
from tests.test_sitl import BIN, MISSION, ROOT, WORLD, daemon_config, run_dirs

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # on the wall clock: make test runs these alone


def fly(tmp: Path, faults: str, seconds: float) -> tuple[str, str, pd.DataFrame]:
    """Real-time SITL with `faults` (TOML), the daemon flying circle-morph-flight on the wall clock."""
    (tmp / "faults.toml").write_text(faults)
    port = free_udp_port()
    sim = subprocess.Popen([str(BIN / "mq-sim"), "sitl", "--realtime", "--world", str(WORLD), "--duration", str(seconds),
                            "--mocap-port", str(port), "--faults", str(tmp / "faults.toml")],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, preexec_fn=hardware_priority)
    line = first_line(sim)
    assert line.startswith("serial: "), line + sim.stderr.read()
    daemon = subprocess.Popen([str(BIN / "mq-companion"), "--config", str(daemon_config(tmp, "wall")), "--serial-port",
                               line.split(": ", 1)[1].strip(), "--mocap-port", str(port), "--mission", str(MISSION),
                               "--autostart"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    time.sleep(seconds - 1.5)  # stop the daemon before the simulator ends (its end is a cable pulled out)
    daemon.send_signal(signal.SIGTERM)
    _, err = daemon.communicate(timeout=30)
    sim_out, sim_err = sim.communicate(timeout=60)
    assert sim.returncode == 0, sim_err
    assert daemon.returncode == 0, err
    return sim_out, err, pd.read_csv(run_dirs(tmp)[-1] / "flight.csv")


def board_counters(err: str) -> dict[str, int]:
    match = re.search(r"mq-companion: board: (.*)", err)
    assert match, err
    return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", match.group(1))}


def test_a_jumped_stamp_and_a_new_time_base_in_flight_are_flown_through(tmp_path):
    faults = ("[[faults]]\nkind = \"board_clock_jump\"\nat_s = 7.0\nduration_s = 0.0025\njump_s = 9.331\n\n"
              "[[faults]]\nkind = \"board_clock_jump\"\nat_s = 9.0\njump_s = -5.0\n")
    _, err, flight = fly(tmp_path, faults, 14.0)
    board = board_counters(err)
    assert board["clock_jumps"] == 1 and 1 <= board["odd_stamps_dropped"] <= 4, board
    assert "IMU time re-synchronised" in err
    assert "IMU lost" not in err and "IMU stale" not in err and "terminate" not in err, err
    flying = flight[flight.time_s > flight.time_s.iloc[0] + 8.0]
    assert (flying.imu_age_s < 0.02).all(), flying.imu_age_s.max()  # never a permanent stale state
    assert (flight.failsafe == "none").all()


def test_a_board_restart_in_flight_lands_and_disarms(tmp_path):
    _, err, flight = fly(tmp_path, "[[faults]]\nkind = \"board_restart\"\nat_s = 8.0\nduration_s = 0.05\n", 18.0)
    board = board_counters(err)
    assert board["restarts"] == 1, board
    assert "the Arduino restarted (BOOT" in err
    assert "failsafe: the Arduino restarted in flight" in err, err
    assert "terminate" not in err, err
    assert flight["mode"].iloc[-1] == "disarmed" and "landed" in " ".join(flight.events.dropna())
    after = flight[flight.time_s > flight.time_s.iloc[-1] - 2.0]
    assert (after.imu_age_s < 0.02).all(), after.imu_age_s.max()  # the new time base was taken at once
