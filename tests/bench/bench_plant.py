"""Plant benchmark: cost of one 1 kHz RK4 step with every effect on, and the real-time factor.

The baseline, measured in the same run, is the textbook implementation of the same rigid
body (state as a numpy vector, RK4 with numpy operations), so the ratio says what the
plain-float hot path buys on this machine, whatever its speed.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from companion import vehicle as vm
from companion.messages import ActuatorCommand
from sim_bridge.config import AeroConfig, EscConfig, LoopTiming, PlantConfig
from sim_bridge.lockstep import LockstepSim, hold_command
from sim_bridge.plant import Plant
from sim_bridge.world import PayloadSpec, World, wall_with_gap

PARAMS = vm.VehicleParams()
HOVER = vm.hover_rotor_speed_rad_s(PARAMS)


def _every_effect() -> PlantConfig:
    return PlantConfig(seed=1, aero=AeroConfig(wind_mean_w_m_s=(0.5, 0.2, 0.0), wind_gust_std_m_s=0.3))


def _world() -> World:
    return World(obstacles=wall_with_gap("wall", (0.6, 0.0, 1.0), 0.43),
                 payloads=(PayloadSpec("box", (0.0, 0.8, 0.0), (0.12, 0.15, 0.19), 0.077),))


def numpy_baseline_step_us(steps: int = 2000, repeats: int = 3) -> float:
    """The same rigid body, integrated the obvious way with numpy arrays."""
    props = vm.mass_properties(PARAMS, 0.0)
    j, j_inv, m = props.inertia_kgm2, np.linalg.inv(props.inertia_kgm2), props.mass_kg
    alloc = vm.allocation_matrix(PARAMS, 0.0)
    thrusts = np.full(4, PARAMS.rotor.thrust_coeff_n_s2 * HOVER**2)
    wrench = alloc @ thrusts
    f_b, tau = np.array([0.0, 0.0, wrench[0]]), wrench[1:]

    def rot(q):
        w, x, y, z = q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])

    def deriv(s):
        q, w = s[6:10], s[10:13]
        qdot = 0.5 * np.array([-q[1:] @ w, *(q[0] * w + np.cross(q[1:], w))])
        wdot = j_inv @ (tau - np.cross(w, j @ w))
        a = rot(q) @ f_b / m - np.array([0.0, 0.0, vm.GRAVITY_M_S2])
        return np.concatenate([s[3:6], a, qdot, wdot])

    h = 0.001
    runs = []
    for _ in range(repeats):
        s = np.zeros(13)
        s[2], s[6] = 1.0, 1.0
        start = time.perf_counter()
        for _ in range(steps):
            k1 = deriv(s)
            k2 = deriv(s + h / 2 * k1)
            k3 = deriv(s + h / 2 * k2)
            k4 = deriv(s + h * k3)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            s[6:10] /= np.linalg.norm(s[6:10])
        runs.append((time.perf_counter() - start) / steps * 1e6)
    return min(runs)


def _folding_every(period_steps: int):
    servo = vm.servo_from_fold(PARAMS, math.radians(70.0))
    return lambda k: ActuatorCommand((HOVER,) * 4, servo if (k // period_steps) % 2 else 0.0, True)


# (label, start position, fold schedule): the first is the headline figure.
CASES = [
    ("hover at 1 m, every effect on, a fold every 2.5 s", (0.0, 0.0, 1.0), _folding_every(2500)),
    ("while folding all the time (J(α), CoG, rotors each step)", (0.0, 0.0, 1.0), _folding_every(125)),
    ("hover at 0.15 m (per-rotor ground effect, floor checks)", (0.0, 0.0, 0.15), _folding_every(2500)),
    ("beside the wall (contact narrow phase each step)", (0.5, 0.0, 1.0), _folding_every(2500)),
]


def case_step_us(position, schedule, between=None) -> float:
    """The mean step of one case over whole fold cycles (not a median of blocks, which would hide
    the folds); the best of five such runs, as timeit does, since this shared machine is noisy.
    Open loop the vehicle would drift off: every 100 steps it is put back, untimed. `between()`
    runs before each of the five (the baseline, timed in the same minute)."""
    plant = Plant(PARAMS, _every_effect(), _world(), on_ground=False, rotor_speed_rad_s=HOVER, position_w_m=position)
    total = 5_000
    cog = tuple(p + c for p, c in zip(position, plant.cog_c_m))
    runs = []
    for _ in range(5):
        if between is not None:
            between()
        elapsed = 0.0
        for block in range(total // 100):
            plant.set_state(position_w_m=cog, velocity_w_m_s=(0.0, 0.0, 0.0), attitude_wxyz=(1.0, 0.0, 0.0, 0.0),
                            rate_b_rad_s=(0.0, 0.0, 0.0))
            start = time.perf_counter()
            for k in range(block * 100, block * 100 + 100):
                plant.step(schedule(k))
            elapsed += time.perf_counter() - start
        runs.append(elapsed / total * 1e6)
    return min(runs)


# The headline case in a fresh process: the pure build, or the compiled one (tests/compiled.py)
# when PYTHONPATH names it.
_HEADLINE = """
import json
from sim_bridge import native
from tests.bench.bench_plant import CASES, case_step_us
_, position, schedule = CASES[0]
print(json.dumps({"us": case_step_us(position, schedule), "build": native.describe()}))
"""


def compiled_rows() -> list[tuple[str, str]]:
    """The headline plant step, pure and compiled (sim_bridge/native.py), in turn."""
    from tests.bench.bench_flight import best_in_turn

    best = best_in_turn(_HEADLINE, "us")
    rows = [(f"plant step, hover at 1 m, {name} build, fresh process",
             f"{r['us']:6.1f} µs mean  ({1000.0 / r['us']:5.1f}× real time at 1 kHz; {r['build']})") for name, r in best.items()]
    rows.append(("  compiled against pure, same run", f"{best['pure']['us'] / best['compiled']['us']:4.2f}× faster a step"))
    rows.append(("  goal (issue 2), compiled build: plant ≥ 50× real time",
                 "met" if 1000.0 / best["compiled"]["us"] >= 50.0 else "NOT met"))
    return rows


def run() -> list[tuple[str, str]]:
    rows = []
    main_us = None
    baselines: list[float] = []
    for label, position, schedule in CASES:
        between = (lambda: baselines.append(numpy_baseline_step_us(steps=1000, repeats=1))) if main_us is None else None
        us = case_step_us(position, schedule, between)  # the headline case: the baseline is timed between its runs
        main_us = main_us or us
        rows.append((f"plant step, {label}", f"{us:6.1f} µs mean  ({1000.0 / us:5.1f}× real time at 1 kHz)"))
    plant = Plant(PARAMS, _every_effect(), _world(), position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER)
    sim = LockstepSim(plant, hold_command(ActuatorCommand((HOVER,) * 4, 0.0, True)))
    start = time.perf_counter()
    sim.run(5.0)
    wall = time.perf_counter() - start
    rows.append(("lockstep runner (plant + mocap + IMU + log, open loop)", f"{5.0 / wall:5.1f}× real time"))
    # The robustness campaign's path: the board's 50 Hz ESC frames with 1 µs pulses and loop jitter (issue 11).
    perturbed = dataclasses.replace(_every_effect(), esc=EscConfig(50.0, 1.0), loop=LoopTiming(late_max_s=0.0025))
    plant = Plant(PARAMS, perturbed, _world(), position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER)
    sim = LockstepSim(plant, hold_command(ActuatorCommand((HOVER,) * 4, 0.0, True)))
    start = time.perf_counter()
    sim.run(5.0)
    rows.append(("lockstep runner with 50 Hz ESC frames, 1 µs pulses and loop jitter", f"{5.0 / (time.perf_counter() - start):5.1f}× real time"))
    baseline = min(baselines)  # interleaved with the headline runs: the same machine, the same minute
    rows.append(("baseline: textbook numpy RK4, rigid body only (timed between the headline runs)", f"{baseline:6.1f} µs a step"))
    rows.append(("ratio: baseline / our plant with every effect on", f"{baseline / main_us:5.2f}×"))
    rows.append(("goal (issue 2): plant ≥ 50× real time", "met" if 1000.0 / main_us >= 50.0 else "NOT met"))
    rows.extend(compiled_rows())
    return rows
