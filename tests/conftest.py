"""What every test shares: the Hypothesis profile, and the `integration` marker.

`make test` (and CI) fuzz with a fixed seed (profile ``ci``: derandomized, no example database),
so a failure in CI is the same failure on any machine, replayed by running the test again.
``HYPOTHESIS_PROFILE=dev`` draws new inputs on every run and keeps the failing ones in
``.hypothesis/`` (exploring locally: ``make fuzz`` uses it).
"""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("dev", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# Modules whose tests start real parts: the daemon and the simulator as processes, the firmware in
# simavr, headless Chromium, pymavlink's and MAVSDK's tools, the install script. `make test` runs
# them all; `make test-fast` (units and in-process closed loops) leaves them out, and the ones
# marked `slow` too.
INTEGRATION_MODULES = frozenset({
    "test_attack_sitl", "test_board_faults_sitl", "test_cpu_hogs_sitl", "test_deploy", "test_faults", "test_firmware",
    "test_firmware_missions", "test_firmware_sitl", "test_groundstation_cli", "test_mavlink_sitl",
    "test_mavlink_tools_sitl", "test_offboard_sitl", "test_panel", "test_panel_operator", "test_panel_security",
    "test_sitl", "test_stack_firmware", "test_stall_sitl", "test_zenoh_sitl",
})


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rpartition(".")[2] in INTEGRATION_MODULES:
            item.add_marker(pytest.mark.integration)
