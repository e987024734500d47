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

if os.environ.get("MQ_EXPECT_COMPILED"):  # tests/test_compiled.py runs units against the compiled build
    from companion import native as core_native
    from sim_bridge import native as sim_native

    for native in (core_native, sim_native):
        native.describe()  # imports every module of its list
        if len(native.compiled_modules()) != len(native.COMPILED_MODULES):
            raise RuntimeError(f"MQ_EXPECT_COMPILED is set, but only {native.compiled_modules()} of {native.__name__}'s"
                               " modules are compiled here")


# Modules whose tests start real parts: the daemon and the simulator as processes, the firmware in
# simavr, headless Chromium, pymavlink's and MAVSDK's tools, the install script. `make test` runs
# them all; `make test-fast` (units and in-process closed loops) leaves them out, and the ones
# marked `slow` too.
INTEGRATION_MODULES = frozenset({
    "test_attack_sitl", "test_board_faults_sitl", "test_compiled", "test_cpu_hogs_sitl", "test_deploy", "test_faults", "test_firmware",
    "test_firmware_missions", "test_firmware_sitl", "test_groundstation_cli", "test_mavlink_sitl",
    "test_mavlink_tools_sitl", "test_offboard_sitl", "test_panel", "test_panel_operator", "test_panel_security",
    "test_sitl", "test_stack_firmware", "test_stall_sitl", "test_zenoh_sitl",
})


# And single tests elsewhere that start a process (a CLI, g++, mavlogdump, a daemon killed with -9):
# found by recording which tests of `make test-fast` spawned one.
INTEGRATION_TESTS = frozenset({
    "test_arduino_link::test_cpp_frame_code_passes_every_shared_vector",
    "test_arduino_link::test_cpp_watchdog_stops_motors_within_100_ms",
    "test_bad_files::test_a_log_directory_that_cannot_be_written_is_named_with_the_reason",
    "test_bad_files::test_mq_companion_check_refuses_a_bad_config_with_file_line_and_key",
    "test_bad_files::test_mq_companion_mission_that_is_not_utf8_is_a_clear_error",
    "test_bad_files::test_mq_gcs_run_refuses_a_latin1_mission_before_anything_is_sent",
    "test_bad_files::test_mq_gcs_validate_names_the_file_line_and_byte_of_a_file_that_is_not_utf8",
    "test_bad_files::test_mq_sim_refuses_a_world_file_value_that_would_crash_the_plant",
    "test_bad_files::test_mq_sim_refuses_dev_zero_and_a_binary_file_as_world_or_vehicle",
    "test_import_rules::test_a_command_that_needs_an_extra_says_which_before_it_starts",
    "test_import_rules::test_every_companion_module_and_the_daemon_run_without_the_extras",
    "test_logs::test_kill_9_loses_at_most_the_last_second",
    "test_logs::test_tlog_is_read_by_mavlogdump",
    "test_panel_logic::test_mq_gcs_replay_refuses_a_file_that_is_not_a_flight_log",
    "test_ulog::test_a_killed_writer_leaves_whole_messages_and_the_run_folder_has_both",
    "test_ulog::test_mq_sim_plot_reads_the_ulog_as_it_reads_the_csv",
    "test_vehicle_model::test_mq_sim_model_json",
    "test_vehicle_model::test_mq_sim_model_rejects_a_fold_outside_the_range",
})


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.module.__name__.rpartition(".")[2]
        if module in INTEGRATION_MODULES or f"{module}::{item.originalname}" in INTEGRATION_TESTS:
            item.add_marker(pytest.mark.integration)
