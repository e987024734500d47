"""Flight-log benchmark (issue 14): flight.ulg (PX4 ULog) against flight.csv — bytes per tick, size of an
hour at 400 Hz, and the write cost per tick — on the ticks of a real FlightCore taking off and hovering
(the controller's topic logged every tick, as in flight)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np


def _ticks(n: int) -> list:
    """The FlightCore outputs of the hover-morph experiment flown in-process (sim_bridge.scenarios)."""
    from companion.flight import FlightCore
    from sim_bridge import scenarios

    out: list = []
    original = FlightCore.step

    def step(self, now, inputs):
        o = original(self, now, inputs)
        if len(out) < n:
            out.append(o)
        return o
    FlightCore.step = step
    try:
        scenarios.run_scenario("hover-morph", "asmc", 0)
    finally:
        FlightCore.step = original
    return out


def run() -> list[tuple[str, str]]:
    from companion.daemon.logs import FlightLogWriter, UlogFlightWriter

    ticks = _ticks(8000)
    flying = sum(o.telemetry.control is not None for o in ticks)
    rows = [("ticks written (the controller flying in)", f"{len(ticks)} ({flying})")]
    with tempfile.TemporaryDirectory() as tmp:
        for label, cls, name in (("flight.csv", FlightLogWriter, "flight.csv"), ("flight.ulg", UlogFlightWriter,
                                                                                    "flight.ulg")):
            path = Path(tmp) / name
            costs = []
            with cls(path) as log:
                for o in ticks:
                    start = time.perf_counter()
                    log.write(o.telemetry, None, o.events)
                    costs.append(time.perf_counter() - start)
            size = path.stat().st_size
            c = np.array(costs) * 1e6
            per_tick = size / len(ticks)
            rows.append((f"{label}: bytes per tick, an hour at 400 Hz",
                         f"{per_tick:6.0f} B, {per_tick * 400 * 3600 / 1e9:.2f} GB/h"))
            rows.append((f"{label}: write() per tick (this machine, incl. the flush each second)",
                         f"p50 {np.percentile(c, 50):.1f} µs, p99 {np.percentile(c, 99):.1f} µs, "
                         f"mean {c.mean():.1f} µs"))
    return rows
