"""Issue 14: the tools a lab already has, unchanged, against the real daemon in SITL.

`mq-sim sitl --lockstep` plays the vehicle and `mq-companion` runs deploy/config/sitl.toml as shipped
(lockstep on the simulator's clock, the lab origin at PX4 SITL's home) with two MAVLink links: "qgc" for pymavlink (a QGroundControl .plan uploaded with
the mission protocol, then flown) and "api" for a MAVSDK script in the style of the SDK's examples.
The simulator's mocap reaches the daemon through a relay in this test, so the test can unplug it.
Afterwards pymavlink's own tools read the link's tlog. Every MAVSDK call is wrapped in
asyncio.wait_for; nothing here asserts timing.

Lockstep, because a loaded machine cannot starve it into a failsafe (the daemon's clock is the
simulator's). It runs faster than the wall clock on which the ground tools send their 1 Hz
heartbeats and MAVSDK re-sends its offboard setpoint, so the ground-link and offboard timeouts
(FS_GCS_TO, FS_OFFB_TO) are raised in the parameter overlay — they are not what these tests are
about (tests/test_safety.py is); tests/test_mavlink_sitl.py flies MAVSDK in real time.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest
from pymavlink.dialects.v20 import common as C

from tests.helpers import first_line, free_udp_port, hardware_priority
from tests.test_mavlink_sitl import BIN, ROOT, WORLD, Sim, daemon_config, first, mavutil_link, run_dir, start_daemon, stop_daemon

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins import mission as mission_types  # noqa: E402
from mavsdk.plugins import mission_raw as raw_types  # noqa: E402
from mavsdk.plugins.offboard import PositionNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mavlink-tools-sitl")]  # one flight, then tests of its logs: one worker, in order
PLANS = ROOT / "deploy" / "missions" / "qgc"
LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0  # deploy/config/sitl.toml's origin


def latlon(north_m: float, east_m: float) -> tuple[float, float]:
    """Degrees of a point north/east of the origin (WGS84 radii of curvature, written here independently)."""
    a, e2 = 6378137.0, 6.69437999014e-3
    s = math.sin(math.radians(LAT0))
    m, n = a * (1 - e2) / (1 - e2 * s * s) ** 1.5, a / math.sqrt(1 - e2 * s * s)
    return LAT0 + math.degrees(north_m / m), LON0 + math.degrees(east_m / (n * math.cos(math.radians(LAT0))))


RELAY = """
import os, signal, socket, sys
on = [True]
signal.signal(signal.SIGUSR1, lambda *a: on.__setitem__(0, False))
signal.signal(signal.SIGUSR2, lambda *a: on.__setitem__(0, True))
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
to = ("127.0.0.1", int(sys.argv[1]))
while True:
    try:
        data = s.recv(2048)
    except InterruptedError:
        continue
    if on[0]:
        s.sendto(data, to)
"""


class Relay:
    """UDP from the simulator's mocap to the daemon's mocap port, in a process of its own (at the
    simulator's priority, so it adds no delay in lockstep), until `unplug()` (SIGUSR1)."""

    def __init__(self, to_port: int) -> None:
        self.proc = subprocess.Popen([str(BIN / "python"), "-c", RELAY, str(to_port)], stdout=subprocess.PIPE,
                                     text=True, preexec_fn=hardware_priority)
        self.port = int(first_line(self.proc))

    def unplug(self) -> None:
        self.proc.send_signal(signal.SIGUSR1)

    def plug(self) -> None:
        self.proc.send_signal(signal.SIGUSR2)

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=10)


class LockstepSim(Sim):
    """`mq-sim sitl --lockstep` as a child process (tests/test_mavlink_sitl.py's Sim, on the simulator's clock)."""

    def __init__(self, tmp: Path, duration_s: float, port: int) -> None:
        self.truth = tmp / "truth.csv"
        self.proc = subprocess.Popen(
            [str(BIN / "mq-sim"), "sitl", "--lockstep", "--world", str(WORLD), "--duration", str(duration_s),
             "--mocap-port", str(port), "--truth-log", str(self.truth)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, preexec_fn=hardware_priority)
        line = first_line(self.proc)
        assert line.startswith("serial: "), line + self.proc.stderr.read()
        self.pty = line.split(": ", 1)[1].strip()


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mavlink-tools")
    mocap, api, qgc = free_udp_port(), free_udp_port(), free_udp_port()
    config = daemon_config(tmp, [{"name": "api", "url": f"udpout:127.0.0.1:{api}"},
                                 {"name": "qgc", "url": f"udpout:127.0.0.1:{qgc}"}])
    config.write_text(config.read_text().replace('clock = "wall"', 'clock = "sensor"'))  # sitl.toml's own clock
    assert "geodetic_origin = true" in config.read_text()  # the SITL config's origin, as shipped
    (tmp / "params.toml").write_text("FS_GCS_TO = 600.0\nFS_OFFB_TO = 10.0\n")  # see the module docstring
    relay = Relay(mocap)
    sim = LockstepSim(tmp, 900.0, relay.port)
    daemon = start_daemon(config, sim.pty, mocap)
    state = {"tmp": tmp, "sim": sim, "daemon": daemon, "api": api, "qgc": qgc, "relay": relay}
    yield state
    if daemon.poll() is None:
        daemon.kill()
        daemon.communicate(timeout=10)
    sim.stop()
    relay.close()


class Ground:
    """A pymavlink ground station that keeps every STATUSTEXT while it waits for something else."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil_link(port)
        self.texts: list[str] = []
        self.seen: list = []
        self.beat = 0.0

    def recv(self, types: tuple[str, ...], timeout: float = 10.0, keep: tuple[str, ...] = ()):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if time.monotonic() > self.beat:  # a ground station's 1 Hz heartbeat
                self.beat = time.monotonic() + 1.0
                self.conn.mav.heartbeat_send(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, C.MAV_STATE_ACTIVE)
            m = self.conn.recv_msg()
            if m is None:
                time.sleep(0.005)
                continue
            kind = m.get_type()
            if kind == "STATUSTEXT":
                self.texts.append(m.text)
            if kind in keep:
                self.seen.append(m)
            if kind in types:
                return m
        return None

    def wait_ready(self) -> None:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            s = self.recv(("SYS_STATUS",))
            if s is not None and s.onboard_control_sensors_health & C.MAV_SYS_STATUS_PREARM_CHECK:
                return
        raise AssertionError(f"never ready to arm: {self.texts}")

    def command(self, command: int, *params: float):
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        while True:
            ack = self.recv(("COMMAND_ACK",))
            assert ack is not None, (command, self.texts)
            if ack.command == command:
                return ack.result

    def upload(self, items: list) -> int:
        """The mission protocol as a ground station speaks it; the MISSION_ACK's result."""
        self.conn.mav.mission_count_send(1, 1, len(items), C.MAV_MISSION_TYPE_MISSION)
        while True:
            m = self.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
            assert m is not None, self.texts
            if m.get_type() == "MISSION_ACK":
                return m.type
            self.conn.mav.send(items[m.seq])

    def download(self) -> list:
        self.conn.mav.mission_request_list_send(1, 1, C.MAV_MISSION_TYPE_MISSION)
        count = self.recv(("MISSION_COUNT",)).count
        got = []
        for seq in range(count):
            self.conn.mav.mission_request_int_send(1, 1, seq, C.MAV_MISSION_TYPE_MISSION)
            got.append(self.recv(("MISSION_ITEM_INT",)))
        self.conn.mav.mission_ack_send(1, 1, C.MAV_MISSION_ACCEPTED, C.MAV_MISSION_TYPE_MISSION)
        return got


def plan_items(path: Path) -> list:
    """A QGroundControl .plan (its JSON: mission.items of SimpleItems) as MISSION_ITEM_INT messages."""
    plan = json.loads(path.read_text())
    assert plan["fileType"] == "Plan" and plan["mission"]["version"] == 2
    out = []
    for seq, it in enumerate(plan["mission"]["items"]):
        p = [math.nan if v is None else float(v) for v in it["params"]]
        global_frame = it["frame"] in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_RELATIVE_ALT)
        scale = 1e7 if global_frame else 1.0  # MISSION_ITEM_INT: degrees × 10⁷ in global frames, params as is else
        x, y = (round(v * scale) if math.isfinite(v) else 0 for v in (p[4], p[5]))
        frame = {C.MAV_FRAME_GLOBAL: C.MAV_FRAME_GLOBAL_INT,
                 C.MAV_FRAME_GLOBAL_RELATIVE_ALT: C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}.get(it["frame"], it["frame"])
        out.append(C.MAVLink_mission_item_int_message(1, 1, seq, frame, it["command"], int(seq == 0),
                                                      int(it["autoContinue"]), p[0], p[1], p[2], p[3], x, y, p[6],
                                                      C.MAV_MISSION_TYPE_MISSION))
    return out


def _joined(texts: list[str]) -> str:
    return "".join(texts)


def test_a_qgc_plan_uploaded_with_pymavlink_is_flown_and_one_outside_the_fence_is_rejected(sitl) -> None:
    g = Ground(sitl["qgc"])
    g.wait_ready()
    # the out-of-fence plan: a MISSION_ACK error and the vehicle's reasons
    assert g.upload(plan_items(PLANS / "fold-hop-outside-fence.plan")) == C.MAV_MISSION_INVALID
    g.recv(("HEARTBEAT",), 2.0)
    reasons = _joined(g.texts)
    assert "mission rejected: item 2 (NAV_WAYPOINT): waypoint y = 4.00 m is outside the geofence" in reasons, g.texts
    assert "item 4 (NAV_LOITER_TIME)" in reasons
    # QGC asks for fence and rally on connect: empty lists
    for kind in (C.MAV_MISSION_TYPE_FENCE, C.MAV_MISSION_TYPE_RALLY):
        g.conn.mav.mission_request_list_send(1, 1, kind)
        assert g.recv(("MISSION_COUNT",)).count == 0
    items = plan_items(PLANS / "fold-hop.plan")
    assert g.upload(items) == C.MAV_MISSION_ACCEPTED, g.texts
    got = g.download()
    assert [(m.command, m.frame, m.x, m.y) for m in got] == [(m.command, m.frame, m.x, m.y) for m in items]
    assert [m.z for m in got] == pytest.approx([m.z for m in items], nan_ok=True)

    assert g.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1) == C.MAV_RESULT_ACCEPTED, g.texts
    assert g.command(C.MAV_CMD_MISSION_START) == C.MAV_RESULT_ACCEPTED, g.texts
    deadline, flew, states = time.monotonic() + 90, False, []
    while time.monotonic() < deadline:
        hb = g.recv(("HEARTBEAT", "MISSION_CURRENT"), keep=("MISSION_ITEM_REACHED",))
        if hb is None:
            continue
        if hb.get_type() == "MISSION_CURRENT":
            states.append((hb.seq, hb.mission_state))
            continue
        if hb.get_srcSystem() != 1:
            continue
        flew |= bool(hb.base_mode & C.MAV_MODE_FLAG_AUTO_ENABLED)
        if flew and not hb.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED:
            break  # landed by the plan's last item, disarmed
    reached = [m.seq for m in g.seen if m.get_type() == "MISSION_ITEM_REACHED"]
    assert flew and reached == sorted(set(reached)) and reached[-1] == len(items) - 1, (reached, g.texts)
    assert {0, 2, 4, 6, 7} <= set(reached)  # every item with a place or a wait
    assert (len(items), C.MISSION_STATE_COMPLETE) in states and (2, C.MISSION_STATE_ACTIVE) in states
    truth = sitl["sim"].truth_rows()
    flight = truth[truth.armed == 1]
    assert flight.z_m.max() == pytest.approx(1.04, abs=0.1)  # 1 m above home (its centre 4 cm up)
    near = ((flight.x_m - 0.5) ** 2 + (flight.y_m - 1.0) ** 2).pow(0.5)  # the waypoint: 0.5 m east, 1 m north
    assert near.min() < 0.1
    assert flight.fold_deg.max() == pytest.approx(70.0, abs=3.0)  # DO_SET_ACTUATOR +1 folded the arms
    assert flight.fold_deg.iloc[-50:].max() < 3.0  # and −1 stretched them again
    g.conn.close()


def test_a_mavsdk_script_flies_takeoff_goto_offboard_and_missions_and_health_follows_the_mocap(sitl) -> None:
    sim: Sim = sitl["sim"]
    report: dict = {"texts": []}

    async def w(coro, timeout: float = 10.0):
        return await asyncio.wait_for(coro, timeout)

    async def finish(mission_plugin, timeout: float = 60.0) -> list:
        progress = []

        async def follow():
            async for p in mission_plugin.subscribe_mission_progress():
                progress.append((p.current, p.total))
                if p.total > 0 and p.current == p.total:
                    return
        await w(follow(), timeout)
        for _ in range(20):  # as a script polls it
            if await w(mission_plugin.is_mission_finished()):
                return progress
            await asyncio.sleep(0.1)
        raise AssertionError(f"progress reached the end, but the mission is not finished: {progress}")

    async def scenario() -> None:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
            await w(m.add_any_connection(f"udpin://127.0.0.1:{sitl['api']}"))
            system = await w(m.first_autopilot(timeout_s=15.0), 20)
            assert system is not None
            tel, action = TelemetryAsync(system), ActionAsync(system)
            mission, raw, offboard = MissionAsync(system), MissionRawAsync(system), OffboardAsync(system)

            async def collect():
                async for text in tel.subscribe_status_text():
                    report["texts"].append(text.text)
            collector = asyncio.create_task(collect())

            # "Waiting for drone to have a global position estimate..." as the examples do
            await first(tel.subscribe_health_all_ok(), lambda ok: ok, 40)
            health = await first(tel.subscribe_health())
            report["health"] = health
            home = await first(tel.subscribe_home())
            report["home"] = home
            await w(action.set_takeoff_altitude(1.0))
            await w(action.arm())
            await w(action.takeoff())
            await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.TAKEOFF)
            await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD, 30)

            # go to a global position: 0.5 m north, 0.5 m east, 1.3 m above home (AMSL altitude, as goto_location takes)
            lat, lon = latlon(0.5, 0.5)
            await w(action.goto_location(lat, lon, home.absolute_altitude_m + 1.3, 90.0))
            mode = await first(tel.subscribe_flight_mode())
            report["goto_mode"] = mode

            await first(tel.subscribe_position_velocity_ned(),
                        lambda p: math.hypot(p.position.north_m - 0.5, p.position.east_m - 0.5) < 0.05, 30)
            await asyncio.sleep(2.0)
            report["goto_position"] = await first(tel.subscribe_position())
            report["goto_truth"] = sim.truth_rows().iloc[-30:]

            # offboard steps, as the offboard examples (position NED)
            await w(offboard.set_position_ned(PositionNedYaw(0.5, 0.5, -1.3, 0.0)))
            await w(offboard.start())
            await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.OFFBOARD)
            for north, east in ((0.0, 0.5), (0.0, 0.0)):
                await w(offboard.set_position_ned(PositionNedYaw(north, east, -1.2, 0.0)))
                await asyncio.sleep(4.0)
            report["offboard_ned"] = await first(tel.subscribe_position_velocity_ned())
            await w(offboard.stop())  # accepted while offboard is active: back to Hold
            report["after_offboard"] = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD)

            # a mission through the Mission plugin
            items = []
            for north, east, alt in ((0.6, -0.4, 1.2), (0.0, 0.0, 1.0)):
                la, lo = latlon(north, east)
                items.append(mission_types.MissionItem(
                    la, lo, alt, 0.6, False, math.nan, math.nan, mission_types.MissionItem.CameraAction.NONE,
                    1.0, math.nan, 0.1, math.nan, math.nan, mission_types.MissionItem.VehicleAction.NONE))
            await w(mission.set_return_to_launch_after_mission(False))
            await w(mission.upload_mission(mission_types.MissionPlan(items)), 20)
            await w(mission.start_mission())
            report["mission_progress"] = await finish(mission)
            report["mission_down"] = (await w(mission.download_mission(), 20)).mission_items
            report["mission_items"] = items

            # a fold mission through MissionRaw: DO_SET_ACTUATOR folds (+1) and stretches (−1) the arms
            la, lo = latlon(0.0, 0.0)
            x, y = round(la * 1e7), round(lo * 1e7)
            nan = math.nan
            raw_items = [
                raw_types.MissionItem(0, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_CMD_NAV_WAYPOINT, 1, 1,
                                      0.0, 0.1, 0.0, nan, x, y, 1.0, 0),
                raw_types.MissionItem(1, C.MAV_FRAME_MISSION, C.MAV_CMD_DO_SET_ACTUATOR, 0, 1,
                                      1.0, nan, nan, nan, 0, 0, 0.0, 0),
                raw_types.MissionItem(2, C.MAV_FRAME_MISSION, C.MAV_CMD_NAV_DELAY, 0, 1,
                                      2.0, -1.0, -1.0, -1.0, 0, 0, 0.0, 0),
                raw_types.MissionItem(3, C.MAV_FRAME_MISSION, C.MAV_CMD_DO_SET_ACTUATOR, 0, 1,
                                      -1.0, nan, nan, nan, 0, 0, 0.0, 0),
                raw_types.MissionItem(4, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                      0.5, 0.1, 0.0, nan, x, y, 1.1, 0)]
            await w(raw.upload_mission(raw_items), 20)
            await w(raw.start_mission())
            report["raw_progress"] = await finish(raw)
            report["raw_down"] = await w(raw.download_mission(), 20)
            report["raw_items"] = raw_items
            report["fold_truth"] = sim.truth_rows(2000).iloc[-2000:]

            await w(action.land())
            await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 40)
            await first(tel.subscribe_armed(), lambda a: not a, 10)

            # unplug the mocap: the health flags fall, and rise again when it is back
            sitl["relay"].unplug()
            report["mocap_lost"] = await first(tel.subscribe_health(), lambda h: not h.is_global_position_ok, 10)
            report["all_ok_lost"] = await first(tel.subscribe_health_all_ok(), lambda ok: not ok, 10)
            sitl["relay"].plug()
            report["all_ok_back"] = await first(tel.subscribe_health_all_ok(), lambda ok: ok, 30)
            collector.cancel()

    try:
        asyncio.run(asyncio.wait_for(scenario(), 240))
    except Exception as exc:
        raise AssertionError(f"{exc!r}; the vehicle said: {report.get('texts')}") from exc

    h = report["health"]
    assert h.is_global_position_ok and h.is_local_position_ok and h.is_home_position_ok and h.is_armable
    home = report["home"]
    assert (home.latitude_deg, home.longitude_deg) == pytest.approx(latlon(0.0, 0.0), abs=2e-7)  # stands at (0, 0)
    assert home.absolute_altitude_m == pytest.approx(ALT0 + 0.04, abs=0.03)
    assert report["goto_mode"] == FlightMode.HOLD  # PX4's reposition is Hold
    p, truth = report["goto_position"], report["goto_truth"]
    assert (p.latitude_deg, p.longitude_deg) == pytest.approx(latlon(truth.y_m.mean(), truth.x_m.mean()), abs=3e-7)
    assert truth.x_m.mean() == pytest.approx(0.5, abs=0.06) and truth.y_m.mean() == pytest.approx(0.5, abs=0.06)
    assert truth.z_m.mean() == pytest.approx(0.04 + 1.3, abs=0.08)
    assert p.absolute_altitude_m == pytest.approx(ALT0 + truth.z_m.mean(), abs=0.05)
    off = report["offboard_ned"]
    assert (off.position.north_m, off.position.east_m) == pytest.approx((0.0, 0.0), abs=0.1)
    assert report["after_offboard"] == FlightMode.HOLD

    progress = report["mission_progress"]
    assert progress[-1] == (2, 2) and all(0 <= c <= t == 2 for c, t in progress)
    down, up = report["mission_down"], report["mission_items"]
    assert len(down) == 2
    for a, b in zip(down, up):
        assert (a.latitude_deg, a.longitude_deg) == pytest.approx((b.latitude_deg, b.longitude_deg), abs=1.1e-7)
        assert a.relative_altitude_m == pytest.approx(b.relative_altitude_m, abs=1e-4)
        assert a.speed_m_s == pytest.approx(b.speed_m_s, abs=1e-4)
    raw_progress = report["raw_progress"]
    assert raw_progress[-1] == (5, 5)
    assert [(i.command, i.x, i.y, i.param1) for i in report["raw_down"]] == \
        [(i.command, i.x, i.y, i.param1) for i in report["raw_items"]]
    fold = report["fold_truth"]
    assert fold.fold_deg.max() == pytest.approx(70.0, abs=3.0)  # the fold item folded the real (simulated) arms

    assert not report["mocap_lost"].is_global_position_ok and not report["mocap_lost"].is_armable
    assert report["all_ok_lost"] is False and report["all_ok_back"] is True


def _tool(name: str, *args: str) -> str:
    done = subprocess.run([str(BIN / "python"), str(BIN / name), *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_pymavlink_tools_read_the_tlog_of_each_link_right(sitl) -> None:
    err = stop_daemon(sitl["daemon"])
    folder = run_dir(sitl["tmp"])
    flight = pd.read_csv(folder / "flight.csv", usecols=["time_s", "mode", "armed"])
    for link in ("qgc", "api"):
        tlog = folder / f"gcs-{link}.tlog"
        out = _tool("mavloss.py", "--dialect", "common", str(tlog))
        vehicle = re.search(r"^\s+1\s+1\s+(\d+)\s+(\d+)\s+([\d.]+)%", out, re.M)
        assert vehicle, out
        assert int(vehicle.group(1)) > 1000 and int(vehicle.group(2)) == 0, out  # every frame once, none lost
        assert re.search(r"(\d+) packets, 0 lost 0\.0%", out), out
    tlog = str(folder / "gcs-qgc.tlog")
    # mavflightmodes: the modes in order, as the core logged them (flight.csv), through PX4's names
    out = _tool("mavflightmodes.py", tlog)
    modes = re.findall(r"MAV\.flightmode=(\w+)", out)
    names = {"disarmed": "LOITER", "idle": "LOITER", "hold": "LOITER", "takeoff": "TAKEOFF", "mission": "MISSION",
             "land": "LAND", "offboard": "OFFBOARD", "descend": "LAND"}
    logged = [names[m] for m in flight["mode"]]
    expected = [m for k, m in enumerate(logged) if k == 0 or m != logged[k - 1]]
    # a mode shorter than a heartbeat period (1 s) may fall between two beats; the goto flies as Hold
    modes = [m for k, m in enumerate(modes) if k == 0 or m != modes[k - 1]]  # the tool repeats a mode at times
    assert "UNKNOWN" not in modes and modes[0] == "LOITER"
    it = iter(expected)
    assert all(m in it for m in modes), (modes, expected)  # the tlog's modes, in the core's order
    assert {"TAKEOFF", "MISSION", "OFFBOARD", "LAND"} <= set(modes)
    spent = {name: int(h) * 3600 + int(m) * 60 + int(sec)
             for name, h, m, sec in re.findall(r"^(\w+)\s+(\d+):(\d\d):(\d\d) ", out, re.M)}
    dt = flight.time_s.diff().fillna(0.0)
    for core_mode, name in (("takeoff", "TAKEOFF"), ("offboard", "OFFBOARD"), ("land", "LAND")):
        assert spent[name] == pytest.approx(dt[flight["mode"] == core_mode].sum(), abs=2.0), (name, out)
    # mavsummarize: "autonomous" (GUIDED or AUTO) time is the armed time, nothing while disarmed
    out = _tool("mavsummarize.py", tlog)
    auto = re.search(r"Autonomous time \(mm:ss\):\s+(\d+):(\d+)", out)
    assert auto, out
    armed_s = _armed_seconds(flight)
    assert _mavsummarize_seconds(int(auto.group(1)), int(auto.group(2))) == pytest.approx(armed_s, abs=3.0), (out, armed_s)
    assert re.search(r"Autonomous sections: 2", out), out  # the plan flight and the MAVSDK flight
    assert "mavlink qgc:" in err
    # the flight's ULog opens in PX4's reader with the documented topics, tick for tick with flight.csv
    from pyulog import ULog

    from companion.daemon.logs import ULOG_TOPICS
    ulog = ULog(str(folder / "flight.ulg"))
    topics = {d.name: d.data for d in ulog.data_list}
    assert {t.name for t in ULOG_TOPICS} - {"mq_truth"} == set(topics)  # no truth on a daemon
    state = topics["mq_state"]
    assert len(state["timestamp"]) == len(flight)
    assert state["timestamp"][-1] == round(flight.time_s.iloc[-1] * 1e6)
    assert list(state) >= ["timestamp", "x_m", "y_m", "z_m"] and "rotor_rad_s[3]" in topics["mq_control"]
    assert any(m.message == "armed" for m in ulog.logged_messages)


def _mavsummarize_seconds(minutes: int, seconds: int) -> int:
    """The seconds behind mavsummarize's "m:ss": it prints the minutes as `{:3.0f}` of t / 60, so
    they are rounded, not floored, and 95 s reads "2:35" (a flight slowed by a loaded machine
    crossed the half minute and this test read 155 s). Seconds of 30 and above come with a rounded-up
    minute (within the second around the half minute either can happen: the test's 3 s tolerance)."""
    return (minutes - 1) * 60 + seconds if seconds >= 30 else minutes * 60 + seconds


def _armed_seconds(flight: pd.DataFrame) -> float:
    t = flight["time_s"].to_numpy()
    armed = flight["armed"].to_numpy().astype(bool)
    dt = pd.Series(t).diff().fillna(0.0).to_numpy()
    return float(dt[armed].sum())
