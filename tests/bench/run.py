"""`make bench`: every benchmark, printed as figures (never asserted in tests)."""

from __future__ import annotations

import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench import (bench_daemon, bench_faults, bench_firmware, bench_flight, bench_logs, bench_mavlink,  # noqa: E402
                         bench_plant, bench_zenoh)

SECTIONS = [("Simulated airframe (issue 2)", bench_plant.run),
            ("Flight core and the four experiments (issue 3)", bench_flight.run),
            ("The daemon in SITL real time (issue 4)", bench_daemon.run),
            ("MAVLink for ground tools (issue 5)", bench_mavlink.run),
            ("Zenoh: missions, telemetry and the panel (issue 6)", bench_zenoh.run),
            ("Fault detection and reaction per fault (issue 7)", bench_faults.run),
            ("The Nano firmware at its pins, in the emulated ATmega328P (issue 12)", bench_firmware.run),
            ("Flight logs: ULog against CSV (issue 14)", bench_logs.run)]


def main() -> int:
    print(f"morphquad benchmarks — Python {platform.python_version()} on {platform.machine()}, "
          f"{platform.processor() or 'unknown CPU'}")
    for title, run in SECTIONS:
        print(f"\n## {title}")
        rows = run()
        width = max(len(label) for label, _ in rows)
        for label, value in rows:
            print(f"  {label.ljust(width)}  {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
