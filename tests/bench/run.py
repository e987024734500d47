"""`make bench`: every benchmark, printed as figures (never asserted in tests)."""

from __future__ import annotations

import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench import bench_daemon, bench_flight, bench_plant  # noqa: E402

SECTIONS = [("Simulated airframe (issue 2)", bench_plant.run),
            ("Flight core and the four experiments (issue 3)", bench_flight.run),
            ("The daemon in SITL real time (issue 4)", bench_daemon.run)]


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
