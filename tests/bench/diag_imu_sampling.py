"""Diagnostic for issue 12's open gap (deploy/arduino/PROTOCOL.md section 8), run by hand:

    .venv/bin/python tests/bench/diag_imu_sampling.py [--cutoffs 100 188 400]

Flies circle-morph in-process (sim_bridge/scenarios.py, the flight core in lockstep) with a
noise-free IMU, sampled three ways:

- ``mean``: the simulator's model (sim_bridge/sensors.py): each 400 Hz sample is the mean of the
  truth over its period;
- ``held``: as an MPU-6050 gives it: point samples on the chip's 1 kHz grid, the previous one
  held until the 400 Hz read;
- ``held+DLPF fc``: the same through a 2nd-order Butterworth at fc (the chip's DLPF; the sketch
  sets 188 Hz), as sim_bridge/harness/mqfw.c models it.

Not part of `make bench` (each flight takes 10–40 s): it swaps the in-process runner's IMU
class (sim_bridge.lockstep.Imu) for the variant, for this process only.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import sim_bridge.lockstep as lockstep  # noqa: E402
from companion.messages import ImuSample  # noqa: E402
from sim_bridge.scenarios import run_scenario  # noqa: E402
from sim_bridge.sensors import Imu  # noqa: E402


def _quiet(config):
    return dataclasses.replace(config, gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_walk=0.0,
                               accel_bias_walk=0.0, gyro_bias_initial_std=0.0, accel_bias_initial_std=0.0)


class QuietImu(Imu):
    """The simulator's IMU without noise or bias (``mean``)."""

    def __init__(self, config, noise) -> None:
        super().__init__(_quiet(config), noise)


def chip_imu(cutoff_hz: float | None) -> type:
    """An IMU class sampling like the MPU-6050 (1 kHz grid, held), optionally through its DLPF."""
    if cutoff_hz is not None:
        k = math.tan(math.pi * cutoff_hz / 1000.0)
        n = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
        b0, b1, b2 = k * k * n, 2.0 * k * k * n, k * k * n
        a1, a2 = 2.0 * (k * k - 1.0) * n, (1.0 - math.sqrt(2.0) * k + k * k) * n

    class ChipImu(QuietImu):
        def __init__(self, config, noise) -> None:
            super().__init__(config, noise)
            self._state: list[list[float]] | None = None
            self._previous: list[float] | None = None
            self._due_s = 0.0

        def poll(self, plant) -> list[ImuSample]:  # called every 1 ms plant step
            x = [*plant.specific_force_b(), *plant.rate_b_rad_s]
            if cutoff_hz is not None:
                if self._state is None:
                    self._state = [[v, v, v, v] for v in x]
                for i, v in enumerate(x):
                    x1, x2, y1, y2 = self._state[i]
                    y = b0 * v + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
                    self._state[i] = [v, x1, y, y1]
                    x[i] = y
            held, self._previous = self._previous or x, x
            if plant.time_s + 1e-12 < self._due_s:
                return []
            self._due_s += 0.0025
            return [ImuSample(plant.time_s, tuple(held[:3]), tuple(held[3:]))]

    return ChipImu


def fly(imu_class: type) -> dict:
    lockstep.Imu = imu_class
    try:
        return run_scenario("circle-morph", "asmc", 0).metrics
    finally:
        lockstep.Imu = Imu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cutoffs", type=float, nargs="*", default=[100.0, 188.0, 400.0])
    args = parser.parse_args()
    runs = [("mean", QuietImu), ("held", chip_imu(None))] + [(f"held+DLPF {fc:g} Hz", chip_imu(fc)) for fc in args.cutoffs]
    for label, cls in runs:
        try:
            m = fly(cls)
            print(f"{label:18s} max {m['max_track_err_m'] * 1000:7.1f} mm  rms {m['rms_track_err_m'] * 1000:6.1f} mm", flush=True)
        except RuntimeError as exc:
            print(f"{label:18s} did not finish: {exc}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
