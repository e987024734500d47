"""A 10-minute soak in lockstep: missions back to back, faults at random (seeded), re-armed after each landing.

One closed loop (plant, sensors, board, battery, simulated ground station, the real
FlightCore) flies 600 simulated seconds. After every landing (or crash) the pack is swapped,
the vehicle waits on the floor, re-arms and flies the next mission; a vehicle that cannot
arm where it came down (outside the fence, say) is carried back to the pad, as a person
would. Faults are drawn from a seeded generator, one per flight at a random moment.

Checked:
- nothing raises, and the loop ticked 400 times a second for the whole 600 s;
- memory does not keep growing: the live allocator blocks (`sys.getallocatedblocks()`, after
  a collection; what tracemalloc's current size counts, without its cost) at 60 s, 330 s and
  600 s: the second half's growth may not exceed the first's (a leak of one object a tick is
  100 000 blocks a half). tracemalloc itself slows this allocation-heavy loop some 30×, so it
  only traces a short window in each half, to name where a window's surviving allocations
  come from and to compare the two windows;
- every `FlightCore.step` fits the 2.5 ms tick of the 400 Hz loop. The deadline is checked on
  the step's CPU time (`time.thread_time`), which a shared CI machine cannot inflate by
  descheduling the process: at most 0.1 % of the ticks (garbage-collector spikes) may
  exceed it. Wall-clock figures are printed beside it.
"""

from __future__ import annotations

import gc
import math
import random
import sys
import time
import tracemalloc

import pytest

from companion import vehicle as vm
from companion.flight import FlightCore, FlightInputs
from companion.messages import EventKind
from companion.mission.schema import Circle, Goto, Hover, Land, Mission, Morph, Takeoff
from companion.pilot import Phase, Pilot, drive
from companion.safety import FAILSAFE_RULES
from sim_bridge import faults as fl
from sim_bridge.injector import FaultInjector
from sim_bridge.config import PlantConfig
from sim_bridge.lockstep import LockstepSim
from sim_bridge.plant import Plant

SOAK_S = 600.0
SEED = 7
DEADLINE_S = 0.0025
WINDOW_S = 0.25  # each traced window
WINDOWS_AT_S = (150.0, 450.0)  # one in each half
BLOCKS_AT_S = (60.0, 330.0, 600.0 - 1.0)
BIN_S = 10e-6  # step-time histogram bins (a list that grows per tick would itself look like a leak)

MISSIONS = (
    Mission("box", (Takeoff(1.0), Goto((0.8, 0.0, 1.0)), Goto((0.8, 0.8, 1.2)), Goto((0.0, 0.8, 1.0)),
                    Goto((0.0, 0.0, 1.0)), Hover(1.0), Land())),
    Mission("circle-morph", (Takeoff(1.2), Circle((0.0, 0.6), 1.2, 0.6, 5.0, 1.5, start_phase_rad=-math.pi / 2),
                             Morph(fold_rad=math.radians(70.0), parallel=True, at_s=6.0),
                             Morph(fold_rad=0.0), Hover(0.5), Land())),
    Mission("hover-fold", (Takeoff(0.8), Hover(2.0), Morph(fold_rad=math.radians(70.0)), Hover(2.0),
                           Morph(fold_rad=0.0), Hover(1.0), Land())),
)


def random_fault(rng: random.Random, at_s: float) -> fl.Fault:
    """One fault a lab flight could meet, with a random size and length."""
    kind = rng.choice(("mocap_dropout", "mocap_dropout_short", "mocap_jump", "imu_dropout", "serial_cut",
                       "ground_link_loss", "battery_low", "battery_critical", "servo_stall", "rotor_weak",
                       "geofence_push", "estimator_divergence", "none"))
    d = rng.uniform(0.5, 4.0)
    return {
        "mocap_dropout": lambda: fl.MocapDropout(at_s, d),
        "mocap_dropout_short": lambda: fl.MocapDropout(at_s, 0.1),  # below the timeout: nothing should happen
        "mocap_jump": lambda: fl.MocapJump(at_s, d, offset_w_m=(rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0)),
        "imu_dropout": lambda: fl.ImuDropout(at_s, 0.2),
        "serial_cut": lambda: fl.SerialCut(at_s, rng.uniform(0.05, 1.0), rng.choice(fl.SERIAL_DIRECTIONS)),
        "ground_link_loss": lambda: fl.GroundLinkLoss(at_s, rng.uniform(3.0, 8.0)),
        "battery_low": lambda: fl.BatteryLow(at_s, d, sag_v=1.0),
        "battery_critical": lambda: fl.BatteryCritical(at_s, d, sag_v=1.6),
        "servo_stall": lambda: fl.ServoStall(at_s, d),
        "rotor_weak": lambda: fl.RotorWeak(at_s, d, rotor=rng.randrange(4), thrust_scale=rng.uniform(0.2, 0.8)),
        "geofence_push": lambda: fl.GeofencePush(at_s, min(d, 1.5), wind_w_m_s=(rng.uniform(-8, 8), rng.uniform(-8, 8), 0.0)),
        "estimator_divergence": lambda: fl.EstimatorDivergence(at_s, d, gyro_bias_b_rad_s=(0.0, 0.0, rng.uniform(-8, 8))),
        "none": lambda: fl.MocapDropout(at_s, 0.001),
    }[kind]()


class Soak:
    """The pilot and the ground crew of the soak: arm, fly, land, swap the pack, again."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.params = vm.VehicleParams()
        self.core = FlightCore(self.params)
        self.plant = Plant(self.params, PlantConfig(seed=seed), position_w_m=(0.0, 0.0, 0.0))
        self.injector = FaultInjector((), self.plant, ground_station=True)
        self.histogram = [0] * 1000  # CPU time, 10 µs bins up to 10 ms; the last bin holds everything slower
        self.wall_histogram = [0] * 1000
        self.ticks = 0
        self.late = 0
        self.late_wall = 0
        self.worst_s = 0.0
        self.flights = 0
        self.faults: list[str] = []
        self.carried_back = 0
        self.failsafes: dict[str, int] = {}
        self.on_floor_since = 0.0
        self.next_try = 0.0
        self.flying = False
        self.windows: list[int] = []  # bytes allocated in each traced window and alive at its end
        self.window_sites: list[str] = []
        self.tracing_until = -math.inf
        self.blocks: list[int] = []

    def controller(self, now: float, obs):
        self.ticks += 1
        start, cpu = time.perf_counter(), time.thread_time()
        out = self.core.step(now, FlightInputs(obs.mocap, obs.imu, obs.links))
        took, wall = time.thread_time() - cpu, time.perf_counter() - start
        if not tracemalloc.is_tracing():
            self.histogram[min(int(took / BIN_S), len(self.histogram) - 1)] += 1
            self.wall_histogram[min(int(wall / BIN_S), len(self.histogram) - 1)] += 1
            self.late += took > DEADLINE_S
            self.late_wall += wall > DEADLINE_S
            self.worst_s = max(self.worst_s, took)
        self._memory(now)
        for event in out.events:
            if event.kind == EventKind.FAILSAFE:
                action = next(r for r in FAILSAFE_RULES if r.name == event.subject).action.label
                self.failsafes[action] = self.failsafes.get(action, 0) + 1
        tel = out.telemetry
        if self.flying and not tel.armed:
            self.flying = False
            self.on_floor_since = now
            self.next_try = now + 2.0
        if not tel.armed and self.plant.on_ground and now >= self.next_try:
            self._next_flight(now, tel)
        return out.actuators

    def _memory(self, now: float) -> None:
        if tracemalloc.is_tracing() and now >= self.tracing_until:
            self.windows.append(tracemalloc.get_traced_memory()[0])
            top = tracemalloc.take_snapshot().statistics("lineno")[:3]
            self.window_sites.append("; ".join(f"{s.traceback[0].filename.rsplit('/', 1)[-1]}:{s.traceback[0].lineno} "
                                               f"{s.size / 1000:.0f} kB" for s in top))
            tracemalloc.stop()
        elif len(self.windows) < len(WINDOWS_AT_S) and not tracemalloc.is_tracing() \
                and now >= WINDOWS_AT_S[len(self.windows)]:
            gc.collect()
            tracemalloc.start()
            self.tracing_until = now + WINDOW_S
        if len(self.blocks) < len(BLOCKS_AT_S) and now >= BLOCKS_AT_S[len(self.blocks)]:
            gc.collect()
            self.blocks.append(sys.getallocatedblocks())

    def percentile(self, q: float, wall: bool = False) -> float:
        histogram = self.wall_histogram if wall else self.histogram
        total, seen = sum(histogram), 0
        for k, n in enumerate(histogram):
            seen += n
            if seen >= q * total:
                return (k + 1) * BIN_S
        return math.inf

    def _next_flight(self, now: float, telemetry) -> None:
        core = self.core
        if core.arming_report(now):
            if now - self.on_floor_since > 10.0:  # it came down where it cannot arm: carry it back
                cog = self.plant.cog_c_m
                self.plant.set_state(position_w_m=(cog[0], cog[1], cog[2] + 0.01), velocity_w_m_s=(0, 0, 0),
                                     attitude_wxyz=(1, 0, 0, 0), rate_b_rad_s=(0, 0, 0))
                self.carried_back += 1
                self.on_floor_since = now
            self.next_try = now + 0.5
            return
        self.injector.battery.swap()
        pilot = Pilot(self.rng.choice(MISSIONS))  # arm and start it (the mission takes off itself)
        drive(pilot, core, now, telemetry)
        if pilot.phase == Phase.FLY:
            self.flying = True
            self.flights += 1
            fault = random_fault(self.rng, now + self.rng.uniform(2.0, 12.0))
            self.injector.add(fault)
            self.faults.append(fault.KIND)
        else:
            self.next_try = now + 0.5


@pytest.mark.slow
def test_ten_minute_soak_missions_and_random_faults():
    gc.collect()
    soak = Soak(SEED)
    sim = LockstepSim(soak.plant, soak.controller, injector=soak.injector, log_rate_hz=1.0)
    try:
        sim.run(SOAK_S)
    finally:
        if tracemalloc.is_tracing():
            tracemalloc.stop()
    timed = sum(soak.histogram)
    b0, b1, b2 = soak.blocks
    print(f"\nsoak: {SOAK_S:.0f} s simulated, {soak.flights} flights, faults {sorted(set(soak.faults))}, "
          f"failsafe actions {soak.failsafes}, carried back {soak.carried_back}×")
    print(f"soak: FlightCore.step CPU time p50 {soak.percentile(0.5) * 1e6:.0f} µs, p99 {soak.percentile(0.99) * 1e6:.0f} µs, "
          f"p99.9 {soak.percentile(0.999) * 1e6:.0f} µs, worst {soak.worst_s * 1e3:.2f} ms; {soak.late} of {timed} ticks over "
          f"{DEADLINE_S * 1e3:.1f} ms (wall clock: p50 {soak.percentile(0.5, True) * 1e6:.0f} µs, p99 "
          f"{soak.percentile(0.99, True) * 1e6:.0f} µs, {soak.late_wall} over)")
    print(f"soak: live allocator blocks {b0} at {BLOCKS_AT_S[0]:.0f} s, {b1} at {BLOCKS_AT_S[1]:.0f} s, {b2} at "
          f"{BLOCKS_AT_S[2]:.0f} s; traced {WINDOW_S:g} s windows at {WINDOWS_AT_S} s kept {soak.windows} B "
          f"(top sites: {' | '.join(soak.window_sites)})")
    assert soak.ticks == pytest.approx(SOAK_S * 400, abs=2)  # the loop never stopped
    assert soak.flights >= 10 and len(set(soak.faults)) >= 6
    assert sum(soak.failsafes.values()) >= 5  # the faults did something
    assert soak.late <= 0.001 * timed, f"{soak.late} ticks over the 2.5 ms deadline"
    assert b2 - b1 <= max(b1 - b0, 0) + 2_000, f"memory kept growing: {b1 - b0} blocks in the first half, {b2 - b1} in the second"
    first, second = soak.windows
    assert second <= 2 * first + 64_000, f"a traced window kept {first} B in the first half, {second} B in the second"
