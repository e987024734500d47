"""Hostile clients against the hovering vehicle (real-time SITL, the real daemon on the wall clock).

Bug reports (issue: hardening): a 300-step mission over Zenoh stalled the 400 Hz loop 92–143 ms and
the vehicle fell; a flood of 20 000 MAVLink datagrams dropped the loop to 322–340 Hz; poses 0.15 m
off the truth from another local process flew the vehicle out of the geofence. Now the ground links
run off the loop thread with a per-round budget, missions are checked there, and the mocap is taken
only from its source. Each attack here runs while the vehicle hovers; the vehicle must stay within
5 cm, no failsafe may fire, the excess must be counted, and the loop thread's own work per tick
(mq-companion --profile, wall time of each stage) must stay below 10 ms.
"""

from __future__ import annotations

import random
import re
import signal
import socket
import subprocess
import time

import numpy as np
import pandas as pd
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.daemon.config import ZenohConfig
from companion.links import zenoh_contract as zc
from companion.links.mavlink_mocap import MocapEncoder
from companion.messages import MocapPose
from tests.helpers import BIN, daemon_config, DEPLOY, first_line, free_port, hardware_priority, ROOT, zenoh_peer

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

HOVER_MISSION = """format: morphquad-mission
version: 1
name: hover-under-attack
steps:
  - {kind: takeoff, altitude_m: 1.0}
  - {kind: hover, duration_s: 60}
  - {kind: land}
"""


def long_mission(steps: int) -> str:
    lines = ["format: morphquad-mission", "version: 1", "name: long", "steps:", "  - {kind: takeoff, altitude_m: 1.0}"]
    for k in range(steps - 1):
        lines.append(f"  - {{kind: goto, position_m: [{0.1 * (k % 5):.1f}, 0.0, 1.0], speed_m_s: 0.5}}")
    return "\n".join(lines) + "\n"


def mavlink_flood(port: int, count: int, seconds: float) -> None:
    """`count` datagrams in `seconds`: garbage, and valid frames that ask for work (parameter reads)."""
    rng = random.Random(7)
    mav = mavlink.MAVLink(None, srcSystem=66, srcComponent=190)
    valid = [mav.param_request_read_encode(1, 1, b"", k % 150).pack(mav) for k in range(64)]
    valid += [mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        start = time.monotonic()
        for k in range(count):
            data = rng.randbytes(rng.randint(1, 280)) if k % 2 else valid[k % len(valid)]
            try:
                s.sendto(data, ("127.0.0.1", port))
            except OSError:
                pass
            if k % 100 == 0:
                time.sleep(max(0.0, start + seconds * k / count - time.monotonic()))


def spoof_mocap(port: int, offset_m: float, rate_hz: float, seconds: float) -> int:
    """Poses `offset_m` east of the hover point from another port, with the bridge's own MAVLink ids."""
    encoder = MocapEncoder()
    sent = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            pose = MocapPose(time.monotonic(), (offset_m, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
            s.sendto(encoder.encode(pose, int(time.monotonic() * 1e6), "odometry"), ("127.0.0.1", port))
            sent += 1
            time.sleep(1.0 / rate_hz)
    return sent


def zenoh_attack(endpoint: str, keys: zc.VehicleKeys) -> dict:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    out: dict = {}
    with zenoh.open(conf) as session:
        def ask(key: str, payload: bytes, timeout: float = 10.0) -> list:
            return [r for r in session.get(key, payload=payload, timeout=timeout)]

        request = zc.MissionRequest("long.yaml", long_mission(300), check_only=True)
        out["long"] = ask(keys.mission, zc.encode_mission_request(request))
        out["big"] = ask(keys.mission, b'{"file_name": "big.yaml", "text": "' + b"x" * (1 << 20) + b'"}')
        receivers = [session.get(keys.command, payload=b'{"command": "nonsense"}', timeout=10.0) for _ in range(4000)]
        out["answered"] = sum(1 for r in receivers for _ in r)
    return out


def test_floods_a_long_mission_and_spoofed_poses_do_not_move_the_hovering_vehicle(tmp_path):
    zport, mport = free_port(), free_port(socket.SOCK_DGRAM)
    config = daemon_config(tmp_path, "attack", clock="wall", zenoh=zenoh_peer(zport))
    text = config.read_text()
    text = re.sub(r"realtime_priority = \d+", "realtime_priority = 50", text)  # as the systemd unit runs it
    text = re.sub(r"\n\[\[mavlink\.links\]\]\n(?:[^\[\n][^\n]*\n?)*", "\n", text)
    text += f'\n[[mavlink.links]]\nname = "open"\nurl = "udpin:127.0.0.1:{mport}"\n'
    config.write_text(text)
    (tmp_path / "hover.yaml").write_text(HOVER_MISSION)
    mocap_port = free_port(socket.SOCK_DGRAM)
    truth_path = tmp_path / "truth.csv"
    sim = subprocess.Popen([str(BIN / "mq-sim"), "sitl", "--realtime", "--world", str(DEPLOY / "worlds" / "hover-morph.toml"),
                            "--duration", "60", "--mocap-port", str(mocap_port), "--truth-log", str(truth_path)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                           preexec_fn=hardware_priority)
    line = first_line(sim)
    assert line.startswith("serial: "), line + sim.stderr.read()
    sim_t0 = time.monotonic()
    daemon = subprocess.Popen([str(BIN / "mq-companion"), "--config", str(config), "--serial-port", line.split(": ", 1)[1].strip(),
                               "--mocap-port", str(mocap_port), "--mission", str(tmp_path / "hover.yaml"), "--autostart",
                               "--profile"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    windows: dict[str, tuple[float, float]] = {}
    try:
        time.sleep(12.0)  # converged, armed, took off, settled at 1 m

        def window(name: str, fn, *args):
            t = time.monotonic() - sim_t0
            result = fn(*args)
            windows[name] = (t, time.monotonic() - sim_t0)
            return result

        window("mavlink flood", mavlink_flood, mport, 20_000, 2.0)
        keys = zc.VehicleKeys(ZenohConfig().prefix, "sim1")
        replies = window("zenoh", zenoh_attack, f"tcp/127.0.0.1:{zport}", keys)
        spoofed = window("spoofed mocap", spoof_mocap, mocap_port, 0.15, 500.0, 3.0)
        time.sleep(2.0)
    finally:
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=60)
        sim.kill()
        sim.communicate(timeout=30)
    assert daemon.returncode == 0, err
    # The flood's heartbeats made it a ground station; its silence afterwards may only warn (in a mission).
    failsafes = [x for x in re.findall(r"failsafe: .*", err) if not x.endswith(": warn")]
    assert not failsafes and "terminate" not in err, err

    # The vehicle did not move: within 5 cm of where it hovered before the first attack.
    truth = pd.read_csv(truth_path)
    start, end = windows["mavlink flood"][0], windows["spoofed mocap"][1] + 2.0
    before = truth[(truth.time_s > start - 2.0) & (truth.time_s < start)]
    hover = before[["x_m", "y_m", "z_m"]].median().to_numpy()
    assert abs(hover[2] - 1.0) < 0.05, hover
    during = truth[(truth.time_s >= start) & (truth.time_s <= end)]
    assert len(during) > 100 * (end - start) * 0.8
    worst = float(np.max(np.linalg.norm(during[["x_m", "y_m", "z_m"]].to_numpy() - hover, axis=1)))
    assert worst < 0.05, (worst, windows)

    # Every attack was answered or counted.
    link = dict(re.findall(r"(\w+)=(\d+)", re.search(r"mavlink open: (.*)", err).group(1)))
    assert int(link["datagrams_in"]) + int(link["flood_dropped"]) > 5_000, link
    assert len(replies["long"]) == 1 and replies["long"][0].ok, "the 300-step mission was answered"
    long_reply = zc.decode_mission_reply(bytes(replies["long"][0].ok.payload.to_bytes()))
    assert long_reply.accepted and long_reply.step_count == 300, long_reply
    assert len(replies["big"]) == 1 and replies["big"][0].err is not None, "the payload over a megabyte was refused"
    assert replies["answered"] > 0
    mocap = dict(re.findall(r"(\w+)=(\d+)", re.search(r"mq-companion: mocap: (poses=.*)", err).group(1)))
    assert int(mocap["foreign_senders"]) > 0.8 * spoofed, (mocap, spoofed)

    # The loop thread's own work per tick stayed bounded through it all.
    stages = {m.group(1): float(m.group(2)) for m in re.finditer(r"^\s+(\w+)\s+wall\s+[\d.]+ µs\s+CPU\s+[\d.]+ µs\s+worst wall\s+([\d.]+) ms", err, re.M)}
    assert set(stages) >= {"inputs", "core", "actuators", "mocap", "ground"}, err
    assert max(stages.values()) < 10.0, stages
