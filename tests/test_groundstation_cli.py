"""`mq-gcs validate`: mission files checked offline, with the vehicle's own error messages."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = sorted((ROOT / "deploy" / "missions").glob("*.yaml"))


def mq_gcs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *args], capture_output=True, text=True, cwd=ROOT)


def test_every_shipped_mission_validates():
    assert len(MISSIONS) >= 5
    out = mq_gcs("validate", *map(str, MISSIONS))
    assert out.returncode == 0, out.stderr
    assert out.stdout.count(": ok — ") == len(MISSIONS)


def test_a_bad_file_is_rejected_with_file_line_and_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: morphquad-mission\nversion: 1\nname: b\nsteps:\n  - {kind: hover, duration_s: 2}\n"
                   "  - {kind: goto, positon_m: [1, 0, 1]}\n")
    out = mq_gcs("validate", str(MISSIONS[0]), str(bad))
    assert out.returncode == 1
    assert f"{bad}:6: steps[1]" in out.stderr
    assert "positon_m" in out.stderr and "position_m" in out.stderr
    assert ": ok — " in out.stdout  # the good file before it is still reported


def test_a_missing_file_is_an_error():
    out = mq_gcs("validate", "no-such-mission.yaml")
    assert out.returncode == 1
    assert "no-such-mission.yaml: cannot read" in out.stderr
