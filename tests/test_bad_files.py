"""Issue 16, items 5 and 6: files a hostile or mistaken user gives the real command lines.

Each case was a traceback, a hang or silent acceptance; each is now a clear error naming the
file (and the line, the key or the byte offset) and a non-zero exit. The programs run as
subprocesses of this interpreter's environment (mq-gcs, mq-companion --check, mq-sim), on real
files in tmp_path; the parsers below them are tested directly in tests/test_limits.py.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]

GOOD_MISSION = "format: morphquad-mission\nversion: 1\nname: {name}\nsteps:\n  - {{kind: takeoff, altitude_m: 1.0}}\n  - {{kind: land}}\n"


def run(*argv: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / argv[0]), *argv[1:]], cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.fixture
def bad_missions(tmp_path: Path) -> dict[str, Path]:
    files = {
        "latin1.yaml": GOOD_MISSION.format(name="caf\xe9").encode("latin-1"),
        "utf16.yaml": GOOD_MISSION.format(name="t").encode("utf-16"),
        "binary.yaml": b"format: morphquad-mission\n\x00\x01\x02\xff\xfe",
        "huge.yaml": (GOOD_MISSION.format(name="t") + "# padding\n" * 20_000).encode(),
    }
    paths = {}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
        paths[name] = tmp_path / name
    return paths


EXPECTED = {
    "latin1.yaml": "latin1.yaml:3: not UTF-8 text (byte 0xe9 at offset 46, line 3); save the file as UTF-8",
    "utf16.yaml": "utf16.yaml:1: UTF-16 text (byte-order mark at offset 0); save the file as UTF-8",
    "binary.yaml": "binary.yaml:2: a NUL byte: a binary file, not text (byte 0x00 at offset 26, line 2)",
    "huge.yaml": "huge.yaml: larger than the limit of 131072 bytes (MAX_MISSION_BYTES)",
}


def test_mq_gcs_validate_names_the_file_line_and_byte_of_a_file_that_is_not_utf8(bad_missions, tmp_path):
    (tmp_path / "good.yaml").write_text(GOOD_MISSION.format(name="good"), encoding="utf-8")
    result = run("mq-gcs", "validate", *bad_missions, "good.yaml", "/dev/zero", cwd=tmp_path)
    assert result.returncode == 1
    assert "Traceback" not in result.stderr
    for name, text in EXPECTED.items():
        assert text in result.stderr, (name, result.stderr)
    assert "/dev/zero: larger than the limit of 131072 bytes (MAX_MISSION_BYTES)" in result.stderr
    assert "good.yaml: ok — 'good', 2 steps" in result.stdout  # the others do not stop the good one


def test_mq_gcs_run_refuses_a_latin1_mission_before_anything_is_sent(bad_missions, tmp_path):
    result = run("mq-gcs", "run", str(bad_missions["latin1.yaml"]), "--vehicle", "nobody", "--find-timeout", "0.1",
                 cwd=tmp_path)
    assert result.returncode == 2  # EXIT_FILE
    assert "mission rejected offline:" in result.stderr and EXPECTED["latin1.yaml"] in result.stderr
    assert "Traceback" not in result.stderr


def test_mq_companion_mission_that_is_not_utf8_is_a_clear_error(bad_missions, tmp_path):
    (tmp_path / "c.toml").write_text('vehicle_id = "mq1"\n', encoding="utf-8")
    result = run("mq-companion", "--config", "c.toml", "--check", "--mission", str(bad_missions["latin1.yaml"]),
                 cwd=tmp_path)
    assert result.returncode == 2 and EXPECTED["latin1.yaml"] in result.stderr, result.stderr


# --- mq-companion --check: the daemon's file, and the files it names ------------------------

CONFIG_CASES = [
    ("[loop]\noverrun_report_s = 0\n",
     "c.toml:2: loop.overrun_report_s: must be within 0.1–3600 s (OVERRUN_REPORT_RANGE_S), got 0"),
    ("[flight.safety]\nimu_timeout_s = -1\n",
     "c.toml:2: flight.safety.imu_timeout_s: -1 s is outside the allowed range 0.005..5 s (parameter FS_IMU_TO"),
    ("[flight.safety]\nmocap_timeout_s = 1e9\n",
     "c.toml:2: flight.safety.mocap_timeout_s: 1e+09 s is outside the allowed range 0.01..5 s (parameter FS_MOCAP_TO"),
    ("[flight]\ngeofence_min_w_m = [-1e9, -3.0, 0.0]\n",
     "c.toml:2: flight.geofence_min_w_m: [0] = -1e+09 m is outside the allowed range -100..100 m (parameter MQ_GF_MIN_X"),
    ("[flight]\ngeofence_max_w_m = [1e9, 3.0, 2.5]\n",
     "c.toml:2: flight.geofence_max_w_m: [0] = 1e+09 m is outside the allowed range -100..100 m (parameter MQ_GF_MAX_X"),
    ("[flight]\ngeofence_min_w_m = [3.0, -3.0, 0.0]\ngeofence_max_w_m = [-3.0, 3.0, 2.5]\n",
     "c.toml:3: flight.geofence_max_w_m: must be above geofence_min_w_m on every axis"),
    ("[flight]\nmax_yaw_rate_deg_s = 1000\n",
     "c.toml:2: flight.max_yaw_rate_deg_s: 1000 deg/s is outside the allowed range 5..360 deg/s (parameter MQ_YAW_RATE_MAX"),
    ("[serial]\nlink_timeout_s = 0.2\n",
     "c.toml:2: serial.link_timeout_s: no longer read by anything (remove it); the failsafe that flies is "
     "[flight.safety] serial_timeout_s (FS_SERIAL_TO)"),
    ("[mocap]\ntimeout_s = 0.1\n",
     "c.toml:2: mocap.timeout_s: no longer read by anything (remove it); the failsafe that flies is "
     "[flight.safety] mocap_timeout_s (FS_MOCAP_TO)"),
    ("[mocap]\ntimeout = 0.1\n", "c.toml:2: mocap.timeout: unknown key"),
    ('[zenoh]\nlisten = ["tcp/127.0.0.1"]\n',
     "c.toml:2: zenoh.listen: [0] 'tcp/127.0.0.1': the address must be host:port"),
    ('[zenoh]\nconnect = ["tcp/127.0.0.1:99999"]\n',
     "c.toml:2: zenoh.connect: [0] 'tcp/127.0.0.1:99999': the port must be a number within 0–65535"),
    ('[zenoh]\nlisten = ["localhost:7447"]\n',
     "c.toml:2: zenoh.listen: [0] 'localhost:7447': expected <protocol>/<address>"),
    ('vehicle_id = "mq\u00e9"\n',
     "c.toml:1: vehicle_id: ASCII letters, digits, - and _ only, at most 64 (MAX_ID_CHARS)"),
    (f'vehicle_id = "{"m" * 65}"\n', "c.toml:1: vehicle_id: ASCII letters, digits, - and _ only, at most 64"),
    ('[zenoh]\nprefix = "lab/\u00fc"\n', "c.toml:2: zenoh.prefix: chunks of ASCII letters"),
    ('[logs]\ndirectory = "/dev/zero"\n',
     "c.toml:2: logs.directory: '/dev/zero' exists and is not a folder; logs.directory must be a folder"),
    ('[logs]\ndirectory = "/dev/zero/logs"\n', "c.toml:2: logs.directory: '/dev/zero' exists and is not a folder"),
    ('[mavlink]\nsystem_id = 0\n', "c.toml:2: mavlink.system_id: must be within 1–255"),
    ('vehicle_file = "/dev/zero"\n',
     "/dev/zero: larger than the limit of 1048576 bytes (MAX_TEXT_FILE_BYTES); is this the right file?"),
    ('gains_file = "latin1.toml"\n', "latin1.toml:2: not UTF-8 text (byte 0xe9 at offset 12, line 2)"),
    ('vehicle_file = "fast.toml"\n', "fast.toml:2: rotor.omega_max_rad_s: 1e+09 rad/s is outside the allowed range "
                                     "10..20000 rad/s (parameter MQ_MOT_WMAX"),
    ('gains_file = "tilt.toml"\n', "tilt.toml:2: asmc.tilt_max_deg: 0.5 deg is outside the allowed range 1..79 deg "
                                   "(parameter MQ_ASMC_TILT"),
]


@pytest.mark.parametrize("body, expected", CONFIG_CASES, ids=[c[0].strip().splitlines()[-1][:40] for c in CONFIG_CASES])
def test_mq_companion_check_refuses_a_bad_config_with_file_line_and_key(tmp_path, body, expected):
    (tmp_path / "c.toml").write_text(body, encoding="utf-8")
    (tmp_path / "latin1.toml").write_bytes(b"[asmc]\n# caf\xe9\n")
    (tmp_path / "fast.toml").write_text("[rotor]\nomega_max_rad_s = 1e9\n", encoding="utf-8")
    (tmp_path / "tilt.toml").write_text("[asmc]\ntilt_max_deg = 0.5\n", encoding="utf-8")
    result = run("mq-companion", "--config", "c.toml", "--check", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert expected in result.stderr, result.stderr
    assert "Traceback" not in result.stderr


def test_the_shipped_configs_have_no_key_that_nothing_reads():
    from companion.daemon.config import RETIRED_KEYS, load_daemon_config

    for path in sorted((ROOT / "deploy" / "config").glob("*.toml")):
        load_daemon_config(path)  # raises on a retired key
        text = path.read_text(encoding="utf-8")
        for dotted in RETIRED_KEYS:
            assert f"\n{dotted.split('.')[1]} =" not in text, (path, dotted)


# --- mq-sim: world and vehicle files ----------------------------------------------------------

WORLD = "duration_s = 5.0\nstart_position_m = [0.0, 0.0, 1.0]\n"


@pytest.mark.parametrize("extra, expected", [
    ("[mismatch]\ninertia_scale = 0.0\n",
     "w.toml:5: mismatch.inertia_scale: must be within 0.1..10 (MISMATCH_SCALE_RANGE), got 0"),
    ("[mismatch]\nmass_scale = 1e9\n", "w.toml:5: mismatch.mass_scale: must be within 0.1..10 (MISMATCH_SCALE_RANGE)"),
    ("[mismatch]\ncog_offset_c_m = [0.5, 0.0, 0.0]\n", "w.toml:5: mismatch.cog_offset_c_m: each axis within ±0.1 m"),
])
def test_mq_sim_refuses_a_world_file_value_that_would_crash_the_plant(tmp_path, extra, expected):
    (tmp_path / "w.toml").write_text(WORLD + "\n" + extra, encoding="utf-8")
    result = run("mq-sim", "sitl", "--lockstep", "--world", "w.toml", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert expected in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_mq_sim_refuses_dev_zero_and_a_binary_file_as_world_or_vehicle(tmp_path):
    (tmp_path / "bin.toml").write_bytes(b"duration_s = 5.0\n\x00\x00")
    result = run("mq-sim", "sitl", "--lockstep", "--world", "/dev/zero", cwd=tmp_path)
    assert result.returncode == 2 and "/dev/zero: larger than the limit of 1048576 bytes" in result.stderr
    result = run("mq-sim", "sitl", "--lockstep", "--world", "bin.toml", cwd=tmp_path)
    assert result.returncode == 2 and "bin.toml:2: a NUL byte: a binary file, not text" in result.stderr
    result = run("mq-sim", "--params", "/dev/zero", "model", "--fold-deg", "0", cwd=tmp_path)
    assert result.returncode == 2 and "/dev/zero: larger than the limit" in result.stderr, result.stderr


def test_a_log_directory_that_cannot_be_written_is_named_with_the_reason(tmp_path):
    """Bug report: a bad log directory was reported as "cannot open a link: [Errno 17] File exists"."""
    import os
    import tty

    (tmp_path / "c.toml").write_text('vehicle_id = "mq1"\n[logs]\ndirectory = "/proc/no-such-folder"\n', encoding="utf-8")
    master, slave = os.openpty()
    tty.setraw(master)
    try:
        result = run("mq-companion", "--config", "c.toml", "--check", "--serial-port", os.ttyname(slave),
                     "--mocap-port", "0", cwd=tmp_path)
    finally:
        os.close(master)
        os.close(slave)
    assert result.returncode == 2, result.stderr
    assert "logs.directory /proc/no-such-folder: cannot write the logs there" in result.stderr, result.stderr
    assert "cannot open a link" not in result.stderr
