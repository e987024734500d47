"""Offboard position steps from a real client: MAVSDK against the real daemon in real-time SITL.

MAVSDK's offboard position control as its documentation shows it: start offboard from a hover,
then send a position setpoint 1 m higher (MAVSDK re-sends the last setpoint at 20 Hz). Before
the reference generator (companion/reference.py) the first ticks commanded full thrust and the
vehicle climbed at 3 m/s to 4.5 m, into a fly-away terminate. Here: +1 m, back, −0.5 m, each
reached within the vertical speed limit and without overshoot; a target outside the geofence
is clipped to the flyable volume and the client is told (STATUSTEXT), and the vehicle does not
hold as if the client had gone silent; then it lands softly.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from companion.flight import FlightConfig
from tests.test_mavlink_sitl import Sim, daemon_config, first, free_udp_port, start_daemon, stop_daemon

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import PositionNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402

pytestmark = pytest.mark.slow

LIMITS = FlightConfig()


def test_mavsdk_offboard_steps_reach_their_targets_within_the_limits_and_out_of_fence_is_clipped(tmp_path):
    mocap, api = free_udp_port(), free_udp_port()
    config = daemon_config(tmp_path, [{"name": "api", "url": f"udpout:127.0.0.1:{api}"}])
    sim = Sim(tmp_path, 90.0, mocap)
    started = time.monotonic()  # the simulator steps in real time from its first line on: sim time ≈ wall time since
    daemon = start_daemon(config, sim.pty, mocap)
    report: dict = {"texts": [], "marks": {}}

    async def scenario() -> None:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
            await asyncio.wait_for(m.add_any_connection(f"udpin://127.0.0.1:{api}"), 10)
            system = await asyncio.wait_for(m.first_autopilot(timeout_s=15.0), 20)
            assert system is not None, "MAVSDK found no autopilot"
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

            async def collect() -> None:
                async for text in tel.subscribe_status_text():
                    report["texts"].append(text.text)

            collector = asyncio.create_task(collect())
            await first(tel.subscribe_position_velocity_ned(), lambda v: math.isfinite(v.position.north_m), 15)
            for attempt in range(30):  # until the estimator has converged (the vehicle says so when refusing)
                try:
                    await asyncio.wait_for(action.arm(), 10)
                    break
                except Exception:
                    if attempt == 29:
                        raise
                    await asyncio.sleep(0.5)
            await asyncio.wait_for(action.takeoff(), 10)
            await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD, 30)
            await asyncio.sleep(1.0)
            pv = await first(tel.subscribe_position_velocity_ned())
            heading = (await first(tel.subscribe_heading())).heading_deg
            n0, e0, d0 = pv.position.north_m, pv.position.east_m, pv.position.down_m
            report["hover_down"] = d0

            async def go(name: str, north: float, east: float, down: float, seconds: float) -> None:
                report["marks"][name] = (time.monotonic() - started, (north, east, down))
                await asyncio.wait_for(offboard.set_position_ned(PositionNedYaw(north, east, down, heading)), 5)
                await asyncio.sleep(seconds)

            await asyncio.wait_for(offboard.set_position_ned(PositionNedYaw(n0, e0, d0, heading)), 5)
            await asyncio.wait_for(offboard.start(), 10)
            report["mode_offboard"] = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.OFFBOARD, 10)
            await go("up 1 m", n0, e0, d0 - 1.0, 6.0)
            await go("back", n0, e0, d0, 5.0)
            await go("down 0.5 m", n0, e0, d0 + 0.5, 5.0)
            await go("out of the fence", n0 + 10.0, e0, d0 + 0.5, 7.0)
            report["mode_after_fence"] = await first(tel.subscribe_flight_mode())
            await asyncio.wait_for(action.land(), 10)
            report["landed"] = await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 40)
            await asyncio.sleep(2.0)
            collector.cancel()

    try:
        asyncio.run(asyncio.wait_for(scenario(), 150))
        truth = sim.truth_rows(4000)
    except Exception as exc:
        if daemon.poll() is None:
            daemon.kill()
        raise AssertionError(f"{exc!r}; the vehicle said: {report.get('texts')}; daemon: {daemon.communicate()[1][-3000:]}") from exc
    finally:
        sim.stop()
    err = stop_daemon(daemon)
    assert report["mode_offboard"] == FlightMode.OFFBOARD, err

    t = truth.time_s.to_numpy()
    z = truth.z_m.to_numpy()
    vz = np.gradient(z, t)
    hover_z = -report["hover_down"]
    marks = report["marks"]
    names = list(marks)
    for k, name in enumerate(names):
        start = marks[name][0]
        end = marks[names[k + 1]][0] if k + 1 < len(names) else marks[name][0] + 7.0
        window = (t >= start) & (t < end)
        north, east, down = marks[name][1]
        target_z = -down
        if name == "out of the fence":
            continue
        # the truth log is of the centre frame; the NED setpoint is of the estimate (same frame, same origin)
        settled = window & (t >= end - 1.0)
        assert abs(z[settled].mean() - target_z) < 0.05, (name, z[settled].mean(), target_z)
        step = target_z - z[window][0]
        overshoot = (z[window] - target_z).max() if step > 0 else (target_z - z[window]).max()
        assert overshoot <= 0.1 * abs(step) + 0.02, (name, overshoot, step)
        assert np.abs(vz[window]).max() <= 1.1 * LIMITS.max_vertical_speed_m_s, (name, np.abs(vz[window]).max())
    # out of the fence: clipped to the flyable volume (north = world y), told, still in offboard
    start = marks["out of the fence"][0]
    late = t >= start + 5.0
    assert truth.y_m[late].max() <= LIMITS.geofence_max_w_m[1], truth.y_m[late].max()
    assert truth.y_m[late].mean() > LIMITS.geofence_max_w_m[1] - 0.5  # it went as far as it may
    assert any("outside the flyable volume" in s and "clipped" in s for s in report["texts"]), report["texts"]
    assert report["mode_after_fence"] == FlightMode.OFFBOARD, report["texts"]
    assert not any("offboard setpoints stopped" in s for s in report["texts"]), report["texts"]
    assert not any("terminate" in s for s in report["texts"]), report["texts"]
    # and the landing is soft: the last second before the touchdown
    assert report["landed"] == LandedState.ON_GROUND
    on_ground = truth.on_ground.to_numpy().astype(bool)
    touchdown = np.argmax(on_ground & (t > start))
    assert touchdown > 0
    assert abs(vz[max(0, touchdown - 20):touchdown]).max() < 1.0
    assert hover_z == pytest.approx(1.04, abs=0.1)
