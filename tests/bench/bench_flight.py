"""Flight-core benchmark: the cost of one `FlightCore.step`, the closed loop's real-time factor,
and the four experiments' metrics for all three controllers side by side.

`FlightCore.step` is timed inside real closed-loop runs (the estimator, executor, controller
and mixer as they fly), and compared with the 2.5 ms tick of the 400 Hz loop and with the
plant's own step measured in the same run.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from companion.flight import FlightCore
from sim_bridge import scenarios
from sim_bridge.plant import Plant


def _timed(cls, name):
    original = getattr(cls, name)
    samples: list[float] = []

    def wrapper(self, *args, **kwargs):
        start = time.perf_counter()
        value = original(self, *args, **kwargs)
        samples.append(time.perf_counter() - start)
        return value

    return original, wrapper, samples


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
