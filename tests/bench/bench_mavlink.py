"""MAVLink benchmark (issue 5): telemetry bytes per second at the default rates, the link's cost
per loop tick, and the COMMAND_LONG → COMMAND_ACK round trip on loopback against the real daemon
in SITL real time.

The baseline measured in the same run is a bare pymavlink UDP echo: a blocking socket that
parses each COMMAND_LONG with the same generated dialect and answers a COMMAND_ACK at once —
what the round trip costs without a 400 Hz control loop in the way (the daemon answers at its
next tick, 0–2.5 ms later: it wakes on the IMU samples, and drains the MAVLink sockets then).
Requests go out at a random phase against the loop (a sleep of 0–2.5 ms between them), so the
figures are not those of a client locked onto the tick.
"""

from __future__ import annotations

import os
import random
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
ROUND_TRIPS = 400


def _telemetry() -> list[tuple[str, str]]:
    """The sans-IO link on a real FlightCore standing on the floor, 10 s at 400 Hz."""
    from companion.flight import FlightCore, FlightInputs
    from companion.links.mavlink_gcs import MavlinkGcs
    from companion.messages import ImuSample, LinkStatus, MocapPose
    from companion.params import build_registry
    from companion.vehicle import VehicleParams

    core = FlightCore(VehicleParams())
    gcs = MavlinkGcs(build_registry(core.settings))
    link = gcs.link("bench", unix_offset_s=time.time())
    signed = gcs.link("signed", signing_key=bytes(range(32)), unix_offset_s=time.time())
    parser = mavlink.MAVLink(None)
    by_type: dict[str, int] = {}
    total = signed_total = 0
    costs, both = [], []
    ticks = 4000
    for k in range(ticks + 400):
        t = k * 0.0025
        mocap = (MocapPose(t - 0.01, (0.0, 0.0, 0.05), (1.0, 0.0, 0.0, 0.0)),) if k % 4 == 0 else ()
        out = core.step(t, FlightInputs(mocap, (ImuSample(t, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0)),),
                                        LinkStatus(0.0, False, 12.4, None, 0.0, True)))
        gcs.observe(out.telemetry, core)
        start = time.perf_counter()
        frames = link.service(t, out.telemetry, out.events, core)
        costs.append(time.perf_counter() - start)
        sframes = signed.service(t, out.telemetry, out.events, core)
        both.append(time.perf_counter() - start)
        if k < 400:  # the first second: convergence, events
            continue
        for f in frames:
            total += len(f)
            for m in parser.parse_buffer(f) or []:
                by_type[m.get_type()] = by_type.get(m.get_type(), 0) + len(f)
        signed_total += sum(len(f) for f in sframes)
    seconds = ticks * 0.0025
    cost = np.array(costs[400:]) * 1e6
    cost2 = np.array(both[400:]) * 1e6
    top = sorted(by_type.items(), key=lambda kv: -kv[1])[:5]
    return [
        ("telemetry at the default rates, one link", f"{total / seconds:7.0f} B/s ({total / seconds * 8 / 1000:.1f} kbit/s), "
                                                     f"{len(by_type)} message types"),
        ("  biggest streams", ", ".join(f"{name} {n / seconds:.0f} B/s" for name, n in top)),
        ("  the same link signed", f"{signed_total / seconds:7.0f} B/s (+13 B a frame)"),
        ("link.service() per 400 Hz tick (sans-IO, this machine)",
         f"p50 {np.percentile(cost, 50):.1f} µs, p99 {np.percentile(cost, 99):.1f} µs, max {cost.max():.0f} µs"),
        ("  with the signed link too (a payload packed once for both)",
         f"p50 {np.percentile(cost2, 50):.1f} µs, p99 {np.percentile(cost2, 99):.1f} µs"),
    ]


def _round_trips(sock: socket.socket, address, count: int) -> np.ndarray:
    client = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = mavlink.MAVLink(None)
    times = []
    rng = random.Random(1)
    sock.settimeout(2.0)
    for i in range(count):
        msg = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                                   mavlink.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0)
        frame = msg.pack(client)
        client.seq = (client.seq + 1) & 0xFF
        start = time.perf_counter()
        sock.sendto(frame, address)
        while True:
            try:
                data, _ = sock.recvfrom(65535)
            except socket.timeout:
                break
            acks = [m for m in parser.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"]
            if acks:
                times.append(time.perf_counter() - start)
                break
        time.sleep(rng.uniform(0.0, 0.0025))  # a random phase against the loop's ticks (else each request waits a whole tick)
    return np.array(times) * 1e3


def _echo_server(sock: socket.socket, stop: threading.Event) -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            data, address = sock.recvfrom(65535)
        except socket.timeout:
            continue
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_LONG":
                ack = mavlink.MAVLink_command_ack_message(m.command, 0, 0, 0, m.get_srcSystem(), m.get_srcComponent())
                sock.sendto(ack.pack(mav), address)
                mav.seq = (mav.seq + 1) & 0xFF


def _daemon_round_trip() -> tuple[np.ndarray, str]:
    with tempfile.TemporaryDirectory() as tmp:
        ports = []
        for _ in range(2):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind(("127.0.0.1", 0))
                ports.append(probe.getsockname()[1])
        mocap, gcs_port = ports
        text = (ROOT / "deploy" / "config" / "sitl.toml").read_text()
        text = text.replace('clock = "sensor"', 'clock = "wall"')
        text = re.sub(r"realtime_priority = \d+", "realtime_priority = 50" if os.geteuid() == 0 else "realtime_priority = 0", text)
        text = re.sub(r'directory = "[^"]*"', f'directory = "{tmp}/logs"', text)
        text = text.replace('"../vehicle.toml"', f'"{ROOT}/deploy/vehicle.toml"').replace('"../gains.toml"', f'"{ROOT}/deploy/gains.toml"')
        text = re.sub(r"\n\[\[mavlink\.links\]\]\n(?:[^\[\n][^\n]*\n?)*", "\n", text)
        if "[zenoh]" not in text:
            text += "\n[zenoh]\nenabled = false\n"
        text += f'\n[[mavlink.links]]\nname = "bench"\nurl = "udpin:127.0.0.1:{gcs_port}"\n'
        config = Path(tmp) / "companion.toml"
        config.write_text(text)
        sim = subprocess.Popen([str(BIN / "mq-sim"), "sitl", "--realtime", "--duration", "30", "--mocap-port", str(mocap)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        pty = sim.stdout.readline().split(": ", 1)[1].strip()
        daemon = subprocess.Popen([str(BIN / "mq-companion"), "--config", str(config), "--serial-port", pty,
                                   "--mocap-port", str(mocap)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(2.0)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                _round_trips(sock, ("127.0.0.1", gcs_port), 20)  # warm up, and become a peer
                times = _round_trips(sock, ("127.0.0.1", gcs_port), ROUND_TRIPS)
        finally:
            daemon.send_signal(signal.SIGTERM)
            _, err = daemon.communicate(timeout=20)
            sim.kill()
            sim.communicate(timeout=20)
    stats = re.search(r"stopped after (\d+) ticks, (\d+) overruns", err)
    return times, (f"{stats.group(2)} missed slots in {stats.group(1)} ticks" if stats else "?")


def run() -> list[tuple[str, str]]:
    rows = _telemetry()
    times, loop = _daemon_round_trip()
    if len(times):
        rows.append(("COMMAND_LONG → COMMAND_ACK, daemon in SITL (400 Hz loop), loopback",
                     f"p50 {np.percentile(times, 50):.3f} ms, p99 {np.percentile(times, 99):.3f} ms over {len(times)} "
                     f"({ROUND_TRIPS - len(times)} lost); loop: {loop}"))
    else:
        rows.append(("COMMAND_LONG → COMMAND_ACK, daemon", "no answer"))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as server:
        server.bind(("127.0.0.1", 0))
        stop = threading.Event()
        thread = threading.Thread(target=_echo_server, args=(server, stop), daemon=True)
        thread.start()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            _round_trips(sock, server.getsockname(), 20)
            base = _round_trips(sock, server.getsockname(), ROUND_TRIPS)
        stop.set()
        thread.join(timeout=2)
    rows.append(("baseline: bare pymavlink UDP echo (same run)",
                 f"p50 {np.percentile(base, 50):.3f} ms, p99 {np.percentile(base, 99):.3f} ms over {len(base)}"))
    rows.append(("  the loop answers after its next tick's core step: expect + 0–2.5 ms (mean 1.25) + the step",
                 f"measured excess p50 {np.percentile(times, 50) - np.percentile(base, 50):.3f} ms" if len(times) else "-"))
    return rows


if __name__ == "__main__":
    for label, value in run():
        print(f"{label}: {value}")
