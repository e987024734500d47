"""Fault benchmark: detection latency and reaction time per fault, over three seeds.

Each case of sim_bridge/safety_report.py is flown in lockstep: detection is the time from the
injection to the failsafe in telemetry; reaction is the time from the injection to the first
motor command that differs from the twin flight without that failsafe (the first changed
motor command). Also: what the fault injector (board, battery, links) costs per plant step.
"""

from __future__ import annotations

import math
import statistics
import time

from companion import vehicle as vm
from companion.messages import ActuatorCommand
from sim_bridge import safety_report as sr
from sim_bridge.config import PlantConfig
from sim_bridge.injector import FaultInjector
from sim_bridge.lockstep import LockstepSim, hold_command
from sim_bridge.plant import Plant

SEEDS = (0, 1, 2)


def _span(values: list[float]) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "       —"
    med = statistics.median(finite) * 1000
    lo, hi = min(finite) * 1000, max(finite) * 1000
    missing = len(values) - len(finite)
    return f"{med:7.0f} ms ({lo:.0f}–{hi:.0f})" + (f", {missing} never" if missing else "")


def _injector_cost() -> tuple[float, float]:
    params = vm.VehicleParams()
    omega = vm.hover_rotor_speed_rad_s(params)
    command = hold_command(ActuatorCommand((omega,) * 4, 0.0, True))
    costs = []
    for with_injector in (False, True):
        plant = Plant(params, PlantConfig(seed=0), position_w_m=(0.0, 0.0, 1.0), rotor_speed_rad_s=omega)
        sim = LockstepSim(plant, command, injector=FaultInjector((), plant) if with_injector else None)
        start = time.perf_counter()
        sim.run(5.0)
        costs.append((time.perf_counter() - start) / plant.steps * 1e6)
    return costs[0], costs[1]


def run() -> list[tuple[str, str]]:
    rows = [("fault (median over seeds 0–2, range)", "detected after        motors changed after   reached")]
    for case in sr.CASES:
        outcomes = [sr.measure(case, seed)[0] for seed in SEEDS]
        reached = ",".join(sorted({o.reached for o in outcomes}))
        rows.append((case.name, f"{_span([o.detection_s for o in outcomes]):22s} "
                                f"{_span([o.reaction_s for o in outcomes]):22s} {reached}"))
    bare, injected = _injector_cost()
    rows.append(("lockstep step, open loop, without / with the injector", f"{bare:.1f} µs / {injected:.1f} µs "
                                                                         f"(+{injected - bare:.1f} µs a plant step)"))
    return rows
