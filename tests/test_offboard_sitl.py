"""Offboard position steps from a real client: MAVSDK against the real daemon in SITL.

MAVSDK's offboard position control as its documentation shows it: start offboard from a hover,
then send a position setpoint 1 m higher (MAVSDK re-sends the last setpoint at 20 Hz). Before
the reference generator (companion/reference.py) the first ticks commanded full thrust and the
vehicle climbed at 3 m/s to 4.5 m, into a fly-away terminate. Here: +1 m, back, −0.5 m, each
reached within the vertical speed limit and without overshooting by more than 10 % of the step;
a target outside the geofence is clipped to the flyable volume and the client is told
(STATUSTEXT), and the vehicle does not hold as if the client had gone silent; then it lands
softly.

Lockstep (`mq-sim sitl --lockstep`, the daemon on the simulator's clock), so that a loaded
machine cannot starve the flight into a failsafe; MAVSDK re-sends its setpoint on the wall
clock, which lockstep outruns, so the offboard and ground-link timeouts are raised in the
parameter overlay (they are tests/test_safety.py's business). Nothing here asserts timing: each
step waits until MAVSDK's telemetry shows the vehicle at the target, and the limits are checked
on the simulator's truth log.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from companion.flight import FlightConfig
from tests.helpers import free_udp_port
from tests.test_mavlink_sitl import daemon_config, first, start_daemon, stop_daemon
from tests.test_mavlink_tools_sitl import LockstepSim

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
    config.write_text(config.read_text().replace('clock = "wall"', 'clock = "sensor"'))
    (tmp_path / "params.toml").write_text("FS_GCS_TO = 600.0\nFS_OFFB_TO = 10.0\n")  # see the module docstring
    sim = LockstepSim(tmp_path, 600.0, mocap)
    daemon = start_daemon(config, sim.pty, mocap)
    report: dict = {"texts": [], "reached": {}}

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
            for attempt in range(60):  # until the estimator has converged (the vehicle says so when refusing)
                try:
                    await asyncio.wait_for(action.arm(), 10)
                    break
                except Exception:
                    if attempt == 59:
                        raise
                    await asyncio.sleep(0.5)
            await asyncio.wait_for(action.takeoff(), 10)
            await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD, 60)
            pv = await first(tel.subscribe_position_velocity_ned())
            heading = (await first(tel.subscribe_attitude_euler())).yaw_deg
            n0, e0, d0 = pv.position.north_m, pv.position.east_m, pv.position.down_m
            report["hover_down"] = d0

            async def go(name: str, north: float, east: float, down: float) -> None:
                await asyncio.wait_for(offboard.set_position_ned(PositionNedYaw(north, east, down, heading)), 5)

                def there(v) -> bool:
                    p, s = v.position, v.velocity
                    return (math.dist((p.north_m, p.east_m, p.down_m), (north, east, down)) < 0.03
                            and math.hypot(s.north_m_s, s.east_m_s, s.down_m_s) < 0.05)
                report["reached"][name] = await first(tel.subscribe_position_velocity_ned(), there, 60)

            await asyncio.wait_for(offboard.set_position_ned(PositionNedYaw(n0, e0, d0, heading)), 5)
            await asyncio.wait_for(offboard.start(), 10)
            report["mode_offboard"] = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.OFFBOARD, 10)
            await go("up 1 m", n0, e0, d0 - 1.0)
            await go("back", n0, e0, d0)
            await go("down 0.5 m", n0, e0, d0 + 0.5)
            # 10 m north (world +y): far outside the fence; it flies to the flyable volume's edge and stays
            fence_north = LIMITS.geofence_max_w_m[1] - LIMITS.safety.geofence_margin_m - 0.05
            await asyncio.wait_for(offboard.set_position_ned(PositionNedYaw(n0 + 10.0, e0, d0 + 0.5, heading)), 5)
            report["at_fence"] = await first(tel.subscribe_position_velocity_ned(),
                                             lambda v: v.position.north_m > fence_north - 0.05
                                             and abs(v.velocity.north_m_s) < 0.05, 60)
            report["mode_after_fence"] = await first(tel.subscribe_flight_mode())
            await asyncio.wait_for(action.land(), 10)
            report["landed"] = await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 60)
            collector.cancel()

    try:
        asyncio.run(asyncio.wait_for(scenario(), 400))
    except Exception as exc:
        if daemon.poll() is None:
            daemon.kill()
        sim.stop()
        raise AssertionError(f"{exc!r}; the vehicle said: {report.get('texts')}; "
                             f"daemon: {daemon.communicate()[1][-3000:]}") from exc
    truth = sim.truth_rows(1000)
    err = stop_daemon(daemon)
    sim.stop()
    assert report["mode_offboard"] == FlightMode.OFFBOARD, err

    t, y, z = truth.time_s.to_numpy(), truth.y_m.to_numpy(), truth.z_m.to_numpy()
    vz = np.gradient(z, t)
    hover_z = -report["hover_down"]
    assert hover_z == pytest.approx(1.04, abs=0.1)  # 1 m above home (its centre ~4 cm up)
    airborne = ~truth.on_ground.to_numpy().astype(bool)
    # every step reached (MAVSDK saw it within 3 cm), and on the truth: no overshoot beyond 10 % of
    # the step, never faster than the vertical speed limit + 10 %
    assert set(report["reached"]) == {"up 1 m", "back", "down 0.5 m"}
    assert z.max() == pytest.approx(hover_z + 1.0, abs=0.1 * 1.0 + 0.03), z.max()
    flyable_y = LIMITS.geofence_max_w_m[1] - LIMITS.safety.geofence_margin_m - 0.05
    before_landing = (t > t[np.argmax(z)]) & (t < t[np.argmax(y > flyable_y - 0.02)])  # the fence leg ends at the edge
    assert z[before_landing].min() >= hover_z - 0.5 - 0.1 * 0.5 - 0.03, z[before_landing].min()
    assert z[before_landing].min() <= hover_z - 0.5 + 0.03  # the −0.5 m step happened
    assert np.abs(vz[airborne]).max() <= 1.1 * LIMITS.max_vertical_speed_m_s, np.abs(vz[airborne]).max()
    # out of the fence: clipped to the flyable volume (north = world y), told once, still in offboard
    assert y.max() <= flyable_y + 0.05, y.max()
    assert report["at_fence"].position.north_m == pytest.approx(flyable_y, abs=0.05)
    told = [s for s in report["texts"] if "outside the flyable volume" in s and "clipped" in s]
    assert len(told) == 1, report["texts"]
    assert report["mode_after_fence"] == FlightMode.OFFBOARD, report["texts"]
    assert not any("offboard setpoints stopped" in s or "terminate" in s or "fly-away" in s for s in report["texts"])
    # and the landing is soft: the last 0.2 s before the touchdown
    assert report["landed"] == LandedState.ON_GROUND
    touchdown = int(np.argmax(~airborne & (t > t[np.argmax(y)])))
    assert touchdown > 0 and np.abs(vz[touchdown - 20:touchdown]).max() < 1.0
