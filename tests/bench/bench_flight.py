"""Flight-core benchmark: the cost of one `FlightCore.step`, the closed loop's real-time factor,
and the four experiments' metrics for all three controllers side by side.

`FlightCore.step` is timed inside real closed-loop runs (the estimator, executor, controller
and mixer as they fly), and compared with the 2.5 ms tick of the 400 Hz loop and with the
plant's own step measured in the same run.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np

from companion.flight import FlightCore
from sim_bridge import scenarios
from sim_bridge.plant import Plant

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _timed(cls, name):
    original = getattr(cls, name)
    samples: list[float] = []

    def wrapper(self, *args, **kwargs):
        start = time.perf_counter()
        value = original(self, *args, **kwargs)
        samples.append(time.perf_counter() - start)
        return value

    return original, wrapper, samples


# FlightCore.step and the closed loop's speed in a fresh process: the pure build, or the compiled
# one (tests/compiled.py: the flight core and the simulator) when PYTHONPATH names it. Both are
# measured the same way, in turn.
_TIMING = """
import json, statistics, time
import numpy as np
from companion import native
from companion.flight import FlightCore
from sim_bridge import native as sim_native
from sim_bridge import scenarios
original, samples = FlightCore.step, []
def timed(self, *args):
    start = time.perf_counter()
    value = original(self, *args)
    samples.append(time.perf_counter() - start)
    return value
FlightCore.step = timed
sim = wall = 0.0
for name in ("hover-morph", "circle-morph"):
    r = scenarios.run_scenario(name, "asmc", 0)
    sim, wall = sim + r.sim_s, wall + r.wall_s
us = np.array(samples) * 1e6
print(json.dumps({"median": float(np.median(us)), "p99": float(np.percentile(us, 99)), "rtf": sim / wall,
                  "build": native.describe() + "; " + sim_native.describe()}))
"""


def fresh_process(script: str, tree=None) -> dict:
    """Run ``script`` (it prints one JSON object) in a fresh interpreter: the pure build, or the
    compiled one in ``tree`` (tests/compiled.py)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | ({"PYTHONPATH": str(tree)} if tree else {})
    run = subprocess.run([sys.executable, "-c", script], cwd=tree or ROOT, env=env, capture_output=True, text=True,
                         check=True, timeout=600)
    return json.loads(run.stdout)


def best_in_turn(script: str, key: str, repeats: int = 2) -> dict[str, dict]:
    """`script` (see `fresh_process`) in the pure and the compiled build (tests/compiled.py), in
    turn so that a change of load falls on both, `repeats` times each: each build's run with the
    least `key`."""
    from tests.compiled import compiled_tree

    tree = compiled_tree()
    runs: dict[str, list[dict]] = {"pure": [], "compiled": []}
    for _ in range(repeats):
        runs["pure"].append(fresh_process(script))
        runs["compiled"].append(fresh_process(script, tree))
    return {k: min(v, key=lambda r: r[key]) for k, v in runs.items()}


def compiled_rows() -> list[tuple[str, str]]:
    """The pure and the compiled build (flight core and simulator) side by side (issue 13: step
    median ≤ 30 µs, lockstep ≥ 40×)."""
    best = best_in_turn(_TIMING, "median")
    rows = []
    for name, r in best.items():
        rows.append((f"FlightCore.step, {name} build, fresh process", f"median {r['median']:5.1f} µs, p99 {r['p99']:5.1f} µs; "
                                                                      f"lockstep {r['rtf']:5.1f}× real time ({r['build']})"))
    ratio = best["pure"]["median"] / best["compiled"]["median"]
    rows.append(("  compiled against pure, same run", f"{ratio:4.2f}× faster a step, "
                                                     f"{best['compiled']['rtf'] / best['pure']['rtf']:4.2f}× the lockstep speed"))
    for name, r in best.items():
        rows.append((f"  goal (issue 13), {name}: step median ≤ 30 µs; lockstep ≥ 40×",
                     f"{'met' if r['median'] <= 30.0 else 'NOT met'}; {'met' if r['rtf'] >= 40.0 else 'NOT met'}"))
    return rows


def run() -> list[tuple[str, str]]:
    rows = []
    core_orig, core_wrap, core_samples = _timed(FlightCore, "step")
    plant_orig, plant_wrap, plant_samples = _timed(Plant, "step")
    FlightCore.step, Plant.step = core_wrap, plant_wrap
    try:
        for name in ("hover-morph", "circle-morph"):
            scenarios.run_scenario(name, "asmc", 0)
    finally:
        FlightCore.step, Plant.step = core_orig, plant_orig
    us = np.array(core_samples) * 1e6
    plant_us = statistics.median(plant_samples) * 1e6
    median, p99 = float(np.median(us)), float(np.percentile(us, 99))
    rows.append(("FlightCore.step (asmc), closed loop", f"median {median:5.1f} µs, p99 {p99:5.1f} µs over {len(us)} ticks"))
    rows.append(("  share of the 2.5 ms tick at 400 Hz", f"{median / 2500 * 100:4.1f} % (median), {p99 / 2500 * 100:4.1f} % (p99)"))
    rows.append(("  ratio to one plant step in the same run", f"{median / plant_us:4.2f}× ({plant_us:.1f} µs a plant step)"))
    rows.append(("  goal (issue 3): ≤ 50 µs median", "met" if median <= 50.0 else "NOT met"))

    table = {}
    walls, sims = [], []
    for name in scenarios.SCENARIOS:
        for controller in scenarios.CONTROLLERS:
            result = scenarios.run_scenario(name, controller, 0)
            table[(name, controller)] = result.metrics
            walls.append(result.wall_s)
            sims.append(result.sim_s)
    rtf = sum(sims) / sum(walls)
    rows.append(("closed-loop lockstep (plant + sensors + FlightCore)", f"{rtf:5.1f}× real time over {sum(sims):.0f} s flown"))
    rows.append(("  goal (issue 3): ≥ 20× real time", "met" if rtf >= 20.0 else "NOT met"))
    rows.append(("", ""))
    rows.extend(compiled_rows())
    keys = {"hover-morph": ("max_pos_err_m", "rms_pos_err_m"), "circle-morph": ("max_track_err_m", "rms_track_err_m"),
            "grasp": ("grasped", "alt_err_peak_m", "alt_settle_s", "max_xy_err_m", "mass_estimate_err"),
            "traverse-gap": ("contacts", "min_clearance_m", "passed")}
    rows.append(("", ""))
    rows.append(("scenario metric (seed 0)", "      asmc  asmc-nodob         pid"))
    for name, metric_names in keys.items():
        for metric in metric_names:
            cells = []
            for controller in scenarios.CONTROLLERS:
                value = table[(name, controller)].get(metric)
                cells.append(f"{value:>10.4f}" if isinstance(value, float) else f"{str(value):>10s}")
            rows.append((f"{name}: {metric}", "  ".join(cells)))
    return rows
