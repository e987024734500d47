"""The compiled build of the flight core (companion/native.py) and of the simulator
(sim_bridge/native.py) flies exactly as the pure one.

mypyc compiles both `COMPILED_MODULES` from the annotations they carry (tests/compiled.py builds
them beside the checkout; `deploy/install.sh --compiled` builds the flight core's on the Pi).
Compiled code checks the declared types of what it is handed at run time, so a wrong annotation,
harmless in pure Python, is a TypeError there: these tests fly the closed loops that reach every
compiled module in a process that imports the compiled build, and compare each number with the
pure build's. The faults reach the compiled plant from the pure fault injector.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from companion.native import COMPILED_MODULES, module_name
from sim_bridge import native as sim_native
from sim_bridge import safety_report
from sim_bridge.scenarios import run_scenario
from sim_bridge.steps import run_step
from tests.compiled import compiled_tree
from tests.helpers import free_udp_port
from tests.test_sitl import Sim, assert_sitl_agrees, circle_metrics, daemon_config, run_dirs, start_daemon

# A build of about a minute (then cached in build/compiled/), shared by the module's tests: one
# worker builds it (make test: --dist loadgroup).
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("compiled")]

FLIGHTS = """
import json, sys
import numpy as np
from companion import native
from sim_bridge import native as sim_native
from sim_bridge.scenarios import run_scenario
from sim_bridge.steps import run_step

scenario = run_scenario(sys.argv[1], "asmc", 0)
step = run_step(sys.argv[2])
print(json.dumps({"compiled": native.compiled_modules(), "describe": native.describe(),
                  "simulator": sim_native.compiled_modules(), "describe_simulator": sim_native.describe(),
                  "scenario": scenario.metrics, "scenario_path": scenario.log.position_w_m.tolist(),
                  "mass": scenario.log.mass_estimate_kg.tolist(),
                  "step": step.metrics, "step_path": step.position_w_m.tolist()}))
"""


@pytest.fixture(scope="module")
def tree():
    return compiled_tree()


def _fly_compiled(tree, scenario: str, step: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    run = subprocess.run([sys.executable, "-c", FLIGHTS, scenario, step], cwd=tree, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout)


@pytest.mark.parametrize("scenario, step", [("circle-morph", "z+1@70"), ("grasp", "x+1@0>70")])
def test_the_compiled_core_flies_every_number_as_the_pure_one(tree, scenario, step):
    compiled = _fly_compiled(tree, scenario, step)
    assert compiled["compiled"] == list(map(module_name, COMPILED_MODULES)), compiled["describe"]
    assert compiled["describe"].startswith("flight core: compiled by mypyc")
    assert compiled["simulator"] == list(map(module_name, sim_native.COMPILED_MODULES)), compiled["describe_simulator"]
    assert sim_native.describe() == "simulator: pure Python"  # this process: the checkout's
    pure_scenario, pure_step = run_scenario(scenario, "asmc", 0), run_step(step)
    assert compiled["scenario"] == pure_scenario.metrics
    assert compiled["step"] == pure_step.metrics
    # The same IEEE operations in the same order: the paths agree to the last bit, not to a tolerance.
    assert np.array_equal(np.array(compiled["scenario_path"]), pure_scenario.log.position_w_m, equal_nan=True)
    assert np.array_equal(np.array(compiled["mass"]), pure_scenario.log.mass_estimate_kg, equal_nan=True)  # NaN: no estimate yet
    assert np.array_equal(np.array(compiled["step_path"]), pure_step.position_w_m, equal_nan=True)


FAULTS = """
import dataclasses, json, sys
from sim_bridge import safety_report
cases = {case.name: case for case in safety_report.CASES}
print(json.dumps({name: dataclasses.asdict(safety_report.measure(cases[name])[0]) for name in sys.argv[1:]}))
"""

# The faults that change the plant from the (pure) injector: a thrust scale per rotor, the wind in
# its config, a payload slipping out of the gripper (the inertia off its diagonal while carried),
# a stalled servo.
FAULT_CASES = ("weak rotor", "gust toward the geofence", "payload drop", "fold servo stall")


def test_the_compiled_build_flies_the_faults_as_the_pure_one(tree):
    env = {**os.environ, "PYTHONPATH": str(tree)}
    run = subprocess.run([sys.executable, "-c", FAULTS, *FAULT_CASES], cwd=tree, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    compiled = json.loads(run.stdout)
    cases = {case.name: case for case in safety_report.CASES}
    for name in FAULT_CASES:
        pure = json.loads(json.dumps(dataclasses.asdict(safety_report.measure(cases[name])[0])))  # NaN as JSON has it
        assert json.dumps(compiled[name]) == json.dumps(pure), name


def test_the_command_table_and_the_settings_hold_on_the_compiled_core(tree):
    """Every command in every mode against the compiled build: the test copies a core in each mode
    (compiled classes are copied through mypyc_attr(serializable)). And every bad settings file is
    refused as the pure build refuses it: the loader binds the compiled `SafetyConfig` by its
    annotations. `make test-fast` passes whole against the compiled build too (PYTHONPATH=<make
    compiled's folder>, MQ_EXPECT_COMPILED=1); CI runs this part of it."""
    env = {**os.environ, "PYTHONPATH": str(tree), "MQ_FUZZ_SCALE": "0.25", "MQ_EXPECT_COMPILED": "1"}
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:randomly",
                          "tests/test_flight_commands.py", "tests/test_bad_files.py"],
                         cwd=tree, env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-4000:]
    assert " passed" in run.stdout and "failed" not in run.stdout


def test_the_daemon_flies_the_lockstep_circle_on_the_compiled_core(tree, tmp_path, monkeypatch):
    """What the Pi runs after `install.sh --compiled`: the daemon and its shells (pure) over the
    compiled core, in lockstep SITL: take off, circle, land, as the pure daemon does (tests/test_sitl.py)."""
    monkeypatch.setenv("PYTHONPATH", str(tree))  # the simulator's and the daemon's processes inherit it
    port = free_udp_port()
    sim = Sim(tmp_path, "lockstep", 36.0, port)
    daemon = start_daemon(daemon_config(tmp_path, "sensor"), sim, port)
    _, sim_err = sim.finish(timeout=240)
    _, err = daemon.communicate(timeout=30)
    assert sim.proc.returncode == 0, sim_err
    assert daemon.returncode == 0, err
    assert f"flight core: compiled by mypyc ({len(COMPILED_MODULES)} of {len(COMPILED_MODULES)} modules)" in err, err[:600]
    for event in ("armed", "step 3/9: circle", "landed"):
        assert f"mq-companion: info: {event}\n" in err
    sitl = circle_metrics(pd.read_csv(run_dirs(tmp_path)[-1] / "flight.csv"), pd.read_csv(sim.truth))
    assert_sitl_agrees(sitl, run_scenario("circle-morph", "asmc", 0).metrics)  # as test_sitl asks of the pure daemon
