"""The compiled build of the simulator's hot path (mypyc), and whether this process runs it.

The simulator is pure Python, as the flight core is, and every test runs it so. `make compiled`
(tests/compiled.py) compiles these modules beside the checkout together with the flight core's
(companion/native.py), from the annotations they carry: mypy checks them strictly
(pyproject.toml). They compute the same numbers, to the last bit (`tests/test_compiled.py` flies
both builds and compares them, faults included), and a closed-loop lockstep flight runs more
than twice as fast as with the compiled flight core alone (`make bench`, "lockstep"). Run a
compiled simulator with PYTHONPATH=<the folder `make compiled` prints>. The Pi never runs the
simulator: `deploy/install.sh --compiled` compiles only the flight core.

What a plant step and a lockstep tick run compiles: the plant, its aerodynamics and noise
streams, the sensors, the board's watchdog and battery, the ESC outputs, the fault injector
(which plays the board and the links every step) and the lockstep loop. (The world file binds
`BatteryConfig` by its annotations; it has only numbers, which a compiled class's annotations
keep.) Pure Python stay: the plant's settings (sim_bridge/config.py) and the faults themselves
(sim_bridge/faults.py), whose dataclasses the world-file loader binds by annotations that a
compiled class would not keep (`tuple[float, float, float]` becomes the bare class `type`;
mypyc would also take the faults' class constants for fields); the scenario runner and its
metrics; SITL's sockets and serial port; and the tools.
"""

from __future__ import annotations

from companion import native

#: The modules a compiled build of the simulator compiles (paths from the repository root).
COMPILED_MODULES: tuple[str, ...] = (
    "sim_bridge/aero.py",
    "sim_bridge/noise.py",
    "sim_bridge/board.py",
    "sim_bridge/battery.py",
    "sim_bridge/actuation.py",
    "sim_bridge/injector.py",
    "sim_bridge/plant.py",
    "sim_bridge/sensors.py",
    "sim_bridge/lockstep.py",
)


def compiled_modules() -> list[str]:
    """The modules of `COMPILED_MODULES` this process imported compiled (dotted names)."""
    return native.compiled_modules(COMPILED_MODULES)


def describe() -> str:
    """Which build of the simulator this process runs (it imports every module of the list)."""
    return native.describe("simulator", COMPILED_MODULES)
