"""Standard ground tools against the real daemon in SITL: MAVSDK-Python, pymavlink's mavutil, signing.

`mq-sim sitl --realtime` plays the Arduino and the mocap; `mq-companion` runs on the wall clock
with two MAVLink links, as PX4 SITL offers them: "api" for MAVSDK and "qgc" for a second tool
(here pymavlink's mavutil, fetching the parameter list at the same time). Every MAVSDK call is
wrapped in `asyncio.wait_for`, so a dead vehicle fails the test instead of hanging it.
"""

from __future__ import annotations

import asyncio
import hashlib
import math
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from companion.params import build_registry, shipped_settings
from tests.helpers import first_line, free_udp_port, hardware_priority

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
WORLD = ROOT / "deploy" / "worlds" / "hover-morph.toml"  # starts on the floor at (0, 0), facing east
KEY_PASSPHRASE = "correct horse battery staple"

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # on the wall clock: make test runs these alone


def daemon_config(tmp: Path, links: list[dict]) -> Path:
    """deploy/config/sitl.toml on the wall clock, logs in `tmp`, Zenoh off, these MAVLink links."""
    text = (ROOT / "deploy" / "config" / "sitl.toml").read_text()
    text = text.replace('vehicle_file = "../vehicle.toml"', f'vehicle_file = "{ROOT / "deploy" / "vehicle.toml"}"')
    text = text.replace('gains_file = "../gains.toml"', f'gains_file = "{ROOT / "deploy" / "gains.toml"}"')
    text = re.sub(r'directory = "[^"]*"', f'directory = "{tmp / "logs"}"', text)
    text = text.replace('clock = "sensor"', 'clock = "wall"')
    text = re.sub(r"realtime_priority = \d+", "realtime_priority = 50" if os.geteuid() == 0 else "realtime_priority = 0", text)
    text = re.sub(r"\n\[\[mavlink\.links\]\]\n(?:[^\[\n][^\n]*\n?)*", "\n", text)  # the shipped links out
    head, sep, rest = text.partition("\n[zenoh]\n")
    if sep:
        rest = re.sub(r"^enabled\s*=.*$", "enabled = false", rest, count=1, flags=re.M)
        text = head + sep + ("" if re.search(r"^enabled = false", rest, re.M) else "enabled = false\n") + rest
    else:
        text += "\n[zenoh]\nenabled = false  # one Zenoh peer per machine on 7447: not needed here\n"
    for link in links:
        text += "\n[[mavlink.links]]\n" + "".join(f'{k} = "{v}"\n' for k, v in link.items())
    path = tmp / "companion.toml"
    path.write_text(text)
    return path


class Sim:
    """`mq-sim sitl --realtime` as a child process; its first line is the pty path."""

    def __init__(self, tmp: Path, duration_s: float, port: int) -> None:
        self.truth = tmp / "truth.csv"
        self.proc = subprocess.Popen(
            [str(BIN / "mq-sim"), "sitl", "--realtime", "--world", str(WORLD), "--duration", str(duration_s),
             "--mocap-port", str(port), "--truth-log", str(self.truth)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, preexec_fn=hardware_priority)
        line = first_line(self.proc)
        assert line.startswith("serial: "), line + self.proc.stderr.read()
        self.pty = line.split(": ", 1)[1].strip()

    def truth_rows(self, at_least: int = 50) -> pd.DataFrame:
        """The truth log so far (it reaches the file once per simulated second: wait for rows)."""
        deadline = time.monotonic() + 10.0
        while True:
            try:
                rows = pd.read_csv(self.truth)
                if len(rows) >= at_least or time.monotonic() > deadline:
                    return rows
            except (pd.errors.EmptyDataError, FileNotFoundError):
                if time.monotonic() > deadline:
                    raise
            time.sleep(0.2)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate(timeout=20)


def start_daemon(config: Path, pty: str, mocap_port: int) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / "mq-companion"), "--config", str(config), "--serial-port", pty,
                             "--mocap-port", str(mocap_port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)


def stop_daemon(daemon: subprocess.Popen) -> str:
    daemon.send_signal(signal.SIGTERM)
    _, err = daemon.communicate(timeout=30)
    assert daemon.returncode == 0, err
    return err


def link_counters(err: str, name: str) -> dict[str, int]:
    match = re.search(rf"mq-companion: mavlink {name}: (.*)", err)
    assert match, err
    return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", match.group(1))}


def run_dir(tmp: Path) -> Path:
    return sorted(p for p in (tmp / "logs").iterdir() if p.is_dir())[-1]


async def first(generator, predicate=lambda v: True, timeout: float = 10.0):
    """The first value of a MAVSDK subscription that satisfies `predicate`."""
    async def take():
        async for value in generator:
            if predicate(value):
                return value
    return await asyncio.wait_for(take(), timeout)


def _mavutil(device: str, **kwargs):
    """mavutil.mavlink_connection with MAVLink 2 (mavutil picks the v1 dialect unless MAVLINK20 is set)."""
    saved = os.environ.get("MAVLINK20")
    os.environ["MAVLINK20"] = "1"
    try:
        return mavutil.mavlink_connection(device, dialect="common", **kwargs)
    finally:
        if saved is None:
            del os.environ["MAVLINK20"]


def mavutil_file(path: Path):
    return _mavutil(str(path))


def mavutil_link(port: int, key: bytes | None = None):
    """A pymavlink ground station on `port`."""
    conn = _mavutil(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    assert conn.wait_heartbeat(timeout=15) is not None, "no heartbeat from the daemon"
    conn.target_system, conn.target_component = 1, 1
    return conn


def fetch_all_params(conn, timeout: float = 20.0) -> dict[str, float]:
    """pymavlink's own parameter fetch (mavutil `param_fetch_all`), until every index has come."""
    conn.param_fetch_all()
    seen: dict[int, str] = {}
    count = None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and (count is None or len(seen) < count):
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
        if msg is not None:
            count = msg.param_count
            seen[msg.param_index] = msg.param_id
    assert count is not None and len(seen) == count, (count, len(seen))
    return dict(conn.params)


# --- MAVSDK and mavutil against one daemon ------------------------------------------------------


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mavlink-sitl")
    mocap, api, qgc = free_udp_port(), free_udp_port(), free_udp_port()
    config = daemon_config(tmp, [{"name": "api", "url": f"udpout:127.0.0.1:{api}"},
                                 {"name": "qgc", "url": f"udpout:127.0.0.1:{qgc}"}])
    sim = Sim(tmp, 110.0, mocap)
    daemon = start_daemon(config, sim.pty, mocap)
    state = {"tmp": tmp, "sim": sim, "daemon": daemon, "config": config, "api": api, "qgc": qgc, "mocap": mocap}
    yield state
    if state["daemon"].poll() is None:
        state["daemon"].kill()
        state["daemon"].communicate(timeout=10)
    sim.stop()


def test_mavsdk_flies_and_tunes_while_mavutil_fetches_the_parameters(sitl) -> None:
    sim: Sim = sitl["sim"]
    registry = build_registry(shipped_settings())
    report: dict = {}

    async def scenario() -> None:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
            await asyncio.wait_for(m.add_any_connection(f"udpin://127.0.0.1:{sitl['api']}"), 10)
            system = await asyncio.wait_for(m.first_autopilot(timeout_s=15.0), 20)
            assert system is not None, "MAVSDK found no autopilot"
            report["autopilot"] = await system.autopilot_type()
            tel, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
            texts = report.setdefault("texts", [])

            async def collect() -> None:  # every STATUSTEXT, for the failure messages below
                async for text in tel.subscribe_status_text():
                    texts.append(f"{text.type}: {text.text}")

            collector = asyncio.create_task(collect())

            # Telemetry on the ground against the simulator's truth (ENU → NED: north = y, east = x, down = −z).
            pv = await first(tel.subscribe_position_velocity_ned(), lambda v: math.isfinite(v.position.north_m), 15)
            euler = await first(tel.subscribe_attitude_euler(), lambda v: math.isfinite(v.yaw_deg))
            battery = await first(tel.subscribe_battery(), lambda v: math.isfinite(v.voltage_v))
            report["ground"] = (pv, euler, battery, sim.truth_rows().iloc[-50:])
            report["armed0"] = await first(tel.subscribe_armed())
            report["mode0"] = await first(tel.subscribe_flight_mode())

            # The whole parameter list, by MAVSDK here and by mavutil on the other link at the same time.
            fetch = asyncio.create_task(asyncio.to_thread(lambda: fetch_all_params(mavutil_link(sitl["qgc"]))))
            params = await asyncio.wait_for(param.get_all_params(), 30)
            report["mavsdk_params"] = {p.name: p.value for p in params.float_params} | \
                {p.name: p.value for p in params.int_params}
            report["mavutil_params"] = await asyncio.wait_for(fetch, 40)

            # A gain the core then uses: the mass adaptation rate Γ1⁻¹ off (the estimate must then hold still).
            await asyncio.wait_for(param.set_param_float("MQ_ASMC_G1INV", 0.0), 10)
            report["g1inv"] = await asyncio.wait_for(param.get_param_float("MQ_ASMC_G1INV"), 10)
            await asyncio.wait_for(action.set_takeoff_altitude(1.0), 10)  # MIS_TAKEOFF_ALT
            report["takeoff_alt"] = await asyncio.wait_for(action.get_takeoff_altitude(), 10)

            await asyncio.wait_for(action.arm(), 10)
            report["armed1"] = await first(tel.subscribe_armed(), lambda a: a)
            await asyncio.wait_for(action.takeoff(), 10)
            report["mode_takeoff"] = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.TAKEOFF)
            report["mode_after"] = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD, 20)
            await asyncio.wait_for(action.hold(), 10)
            await asyncio.sleep(3.0)  # hovering: let the truth log catch up (it flushes every simulated second)
            pv = await first(tel.subscribe_position_velocity_ned())
            report["hover"] = (pv, await first(tel.subscribe_flight_mode()), await first(tel.subscribe_landed_state()),
                               sim.truth_rows().iloc[-50:])
            await asyncio.wait_for(action.land(), 10)
            report["mode_land"] = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.LAND)
            report["landed"] = await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 30)
            report["armed2"] = await first(tel.subscribe_armed(), lambda a: not a, 10)
            await asyncio.wait_for(action.disarm(), 10)  # disarmed on touchdown already: accepted, stays so
            report["mode_end"] = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD)
            collector.cancel()

    try:
        asyncio.run(asyncio.wait_for(scenario(), 150))
    except Exception as exc:
        daemon = sitl["daemon"]
        daemon.kill()
        raise AssertionError(f"{exc!r}; the vehicle said: {report.get('texts')}; the daemon printed:\n"
                             f"{daemon.communicate(timeout=10)[1][-3000:]}") from exc

    assert any(t.endswith(": armed") for t in report["texts"]), report["texts"]  # STATUSTEXT reaches MAVSDK
    assert Autopilot(report["autopilot"]) == Autopilot.PX4  # MAVSDK took the identity
    pv, euler, battery, truth = report["ground"]
    assert (pv.position.north_m, pv.position.east_m, pv.position.down_m) == pytest.approx(
        (truth.y_m.mean(), truth.x_m.mean(), -truth.z_m.mean()), abs=0.02)
    assert truth.armed.max() == 0 and report["armed0"] is False and report["mode0"] == FlightMode.HOLD  # Hold on the ground, as PX4
    # Attitude against the simulator's truth, through the ENU/FLU → NED/FRD conversion (MAVROS's):
    # roll_NED = roll_ENU, pitch_NED = −pitch_ENU, yaw_NED = 90° − yaw_ENU.
    qw, qx, qy, qz = (truth[c].mean() for c in ("qw", "qx", "qy", "qz"))
    roll = math.degrees(math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy)))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx)))))
    yaw = math.degrees(math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))
    assert euler.roll_deg == pytest.approx(roll, abs=1.0) and euler.pitch_deg == pytest.approx(-pitch, abs=1.0)
    assert math.remainder(euler.yaw_deg - (90.0 - yaw), 360.0) == pytest.approx(0.0, abs=2.0)
    # the simulated pack (a 3S LiPo model) as the Arduino reports it, and the core's charge estimate from it
    # (companion/flight.py: linear from 10.5 V empty to 12.6 V full)
    assert battery.voltage_v == pytest.approx(truth.battery_v.mean(), abs=0.05)
    assert battery.remaining_percent == pytest.approx(min(100.0, (battery.voltage_v - 10.5) / 2.1 * 100.0), abs=1.0)

    names = set(s.name for s in registry.specs)
    assert set(report["mavsdk_params"]) == names
    assert set(report["mavutil_params"]) == names
    assert report["mavsdk_params"]["MQ_CTRL"] == 0 and report["mavsdk_params"]["FS_MOCAP_JUMPS"] == 5  # INT32 decoded
    assert report["mavutil_params"]["MQ_ASMC_KP1_Z"] == pytest.approx(6.0)
    assert report["g1inv"] == 0.0 and report["takeoff_alt"] == pytest.approx(1.0)

    assert report["armed1"] is True
    assert (report["mode_takeoff"], report["mode_after"]) == (FlightMode.TAKEOFF, FlightMode.HOLD)
    pv, mode, landed, truth = report["hover"]
    assert mode == FlightMode.HOLD and landed == LandedState.IN_AIR
    assert truth.armed.min() == 1
    assert truth.z_m.mean() == pytest.approx(1.0 + 0.04, abs=0.08)  # 1 m above home (its centre ~4 cm up)
    assert (pv.position.north_m, pv.position.east_m, pv.position.down_m) == pytest.approx(
        (truth.y_m.mean(), truth.x_m.mean(), -truth.z_m.mean()), abs=0.04)
    assert report["mode_land"] == FlightMode.LAND and report["landed"] == LandedState.ON_GROUND
    assert report["armed2"] is False and report["mode_end"] == FlightMode.HOLD
    assert sim.truth_rows().iloc[-20:].armed.max() == 0

    # The core used the gain: with Γ1⁻¹ = 0 its mass estimate never moves in flight (at 0.8 it adapts).
    flight = pd.read_csv(run_dir(sitl["tmp"]) / "flight.csv")
    flying = flight[flight["mode"].isin(["takeoff", "hold", "land"])]
    assert len(flying) > 2000 and flying.mass_est_kg.notna().all()
    assert flying.mass_est_kg.max() == flying.mass_est_kg.min()
    overlay = (sitl["tmp"] / "params.toml").read_text()
    assert re.search(r"^MQ_ASMC_G1INV = 0\.0", overlay, re.M) and re.search(r"^MIS_TAKEOFF_ALT = 1\.0", overlay, re.M)


def _mutated_frames(rng: random.Random, n: int) -> list[bytes]:
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    C = mavlink
    valid = [m.pack(sender) for m in (
        C.MAVLink_command_long_message(1, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        C.MAVLink_param_set_message(1, 1, b"MQ_ASMC_KP1_X", 1.0, 9),
        C.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0),
        C.MAVLink_param_request_list_message(1, 1), C.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))]
    out = []
    for _ in range(n):
        if rng.random() < 0.3:
            out.append(rng.randbytes(rng.randint(0, 280)))
            continue
        frame = bytearray(rng.choice(valid))
        for _ in range(rng.randint(1, 4)):
            frame[rng.randrange(len(frame))] ^= rng.randint(1, 255)
        out.append(bytes(frame))
    return out


def test_fuzzed_datagrams_over_udp_leave_the_daemon_running_and_unchanged(sitl) -> None:
    conn = mavutil_link(sitl["qgc"])
    before = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
    conn.param_fetch_one("MQ_ASMC_KP1_X")
    value = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
    for datagram in _mutated_frames(random.Random(5), 2000):
        conn.write(datagram)
        if random.random() < 0.01:
            time.sleep(0.002)
    time.sleep(0.5)
    after = [conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5) for _ in range(2)]
    assert sitl["daemon"].poll() is None, "the daemon died"
    assert all(h is not None for h in after)
    assert after[-1].base_mode == before.base_mode and after[-1].custom_mode == before.custom_mode  # still disarmed, Ready
    conn.param_fetch_one("MQ_ASMC_KP1_X")
    again = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
    assert value is not None and again is not None and again.param_value == value.param_value
    conn.close()


def test_reboot_rebuilds_the_core_and_parameters_survive_a_restart(sitl) -> None:
    conn = mavutil_link(sitl["qgc"])
    conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
    assert ack is not None and (ack.command, ack.result) == (mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                                                             mavlink.MAV_RESULT_ACCEPTED)
    assert conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None  # still there after the reboot
    conn.close()
    err = stop_daemon(sitl["daemon"])
    assert "flight core rebooted" in err
    counters = link_counters(err, "qgc")
    # the fuzz was counted, not fatal: decoded as bad frames, or beyond the link's budget read and dropped
    assert counters["bad_frames"] + counters["flood_dropped"] > 500 and counters["frames_in"] > 0, counters
    api = link_counters(err, "api")
    assert api["commands_accepted"] >= 5 and api["param_sets"] >= 2
    # every frame in and out of the link is in its tlog: MAVSDK's arm and the vehicle's answer
    tlog = mavutil_file(run_dir(sitl["tmp"]) / "gcs-api.tlog")
    seen = set()
    while (msg := tlog.recv_match(type=["COMMAND_LONG", "COMMAND_ACK", "PARAM_SET", "PARAM_VALUE"])) is not None:
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_ACK") and msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            seen.add((msg.get_type(), msg.get_srcSystem()))
        elif msg.get_type() == "PARAM_SET" or getattr(msg, "param_id", "") == "MQ_ASMC_G1INV":
            seen.add((msg.get_type(), msg.get_srcSystem()))
    tlog.close()
    assert {("COMMAND_LONG", 245), ("COMMAND_ACK", 1), ("PARAM_SET", 245), ("PARAM_VALUE", 1)} <= seen, seen
    # a new daemon on the same configuration starts from the overlay file
    sitl["daemon"] = start_daemon(sitl["config"], sitl["sim"].pty, sitl["mocap"])
    conn = mavutil_link(sitl["qgc"])
    conn.param_fetch_one("MQ_ASMC_G1INV")
    value = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
    conn.close()
    stop_daemon(sitl["daemon"])
    assert value is not None and value.param_id == "MQ_ASMC_G1INV" and value.param_value == 0.0


# --- signing ------------------------------------------------------------------------------------


def test_signing_rejects_unsigned_and_replayed_arms_and_accepts_a_signed_one(tmp_path) -> None:
    key = hashlib.sha256(KEY_PASSPHRASE.encode()).digest()  # as MAVProxy's "signing key <passphrase>"
    (tmp_path / "gcs.key").write_text(key.hex() + "\n")
    mocap, port = free_udp_port(), free_udp_port()
    config = daemon_config(tmp_path, [{"name": "qgc", "url": f"udpout:127.0.0.1:{port}",
                                       "signing_key_file": str(tmp_path / "gcs.key")}])
    sim = Sim(tmp_path, 40.0, mocap)
    daemon = start_daemon(config, sim.pty, mocap)
    try:
        signed = mavutil_link(port, key)
        unsigned = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)  # the same tool, without the key

        def heartbeat():
            msg = signed.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert msg is not None and msg.get_signed()  # what the vehicle sends is signed
            return msg

        def armed() -> bool:
            return bool(heartbeat().base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

        # wait until the vehicle could arm (estimate converged): SYS_STATUS says AHRS healthy
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            s = signed.recv_match(type="SYS_STATUS", blocking=True, timeout=2)
            if s is not None and s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_AHRS:
                break
        time.sleep(1.5)  # and the arming checks' own settling
        arm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        signed.write(arm.pack(unsigned))  # from the same address and port, unsigned
        assert signed.recv_match(type="COMMAND_ACK", blocking=True, timeout=2) is None
        assert not armed() and not armed()

        frame = arm.pack(signed.mav)
        signed.mav.seq = (signed.mav.seq + 1) & 0xFF
        signed.write(frame)
        ack = signed.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, ack
        assert armed()
        signed.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = signed.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert not armed()
        signed.write(frame)  # the signed arm, replayed
        assert signed.recv_match(type="COMMAND_ACK", blocking=True, timeout=2) is None
        assert not armed() and not armed()
    finally:
        err = stop_daemon(daemon) if daemon.poll() is None else daemon.communicate()[1]
        sim.stop()
    counters = link_counters(err, "qgc")
    assert counters["unsigned_rejected"] == 1 and counters["replayed"] == 1 and counters["bad_signature"] == 0
    truth = pd.read_csv(sim.truth)
    assert truth.armed.max() == 1  # the signed arm reached the motors (idle)


def test_an_unreadable_signing_key_or_a_bad_overlay_stops_the_daemon(tmp_path) -> None:
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    try:
        for name, content in (("missing.key", None), ("short.key", "abcd\n")):
            if content is not None:
                (tmp_path / name).write_text(content)
            config = daemon_config(tmp_path, [{"name": "qgc", "url": f"udpout:127.0.0.1:{free_udp_port()}",
                                               "signing_key_file": str(tmp_path / name)}])
            done = subprocess.run([str(BIN / "mq-companion"), "--config", str(config), "--serial-port",
                                   os.ttyname(slave), "--mocap-port", str(free_udp_port())],
                                  capture_output=True, text=True, timeout=60)
            assert done.returncode == 2, done.stderr
            assert "mavlink.links[0] ('qgc'): signing key" in done.stderr and name in done.stderr, done.stderr
        # a bad parameter overlay stops it too, with file, line and key
        (tmp_path / "params.toml").write_text("MQ_ASMC_KP1_X = 3.5\nMQ_ASMC_TILT = 500\n")
        config = daemon_config(tmp_path, [{"name": "qgc", "url": f"udpout:127.0.0.1:{free_udp_port()}"}])
        done = subprocess.run([str(BIN / "mq-companion"), "--config", str(config), "--serial-port", os.ttyname(slave),
                               "--mocap-port", str(free_udp_port())], capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, done.stderr
        assert f"{tmp_path / 'params.toml'}:2: MQ_ASMC_TILT: 500 is outside 1..79 deg" in done.stderr, done.stderr
    finally:
        os.close(master)
        os.close(slave)
