"""The compiled build of the vehicle's hot path (mypyc), and whether this process runs it.

The flight core is pure Python and stays so: every test runs it as such. The same modules can
also be compiled to C extensions by mypyc (part of mypy, which has aarch64 wheels on PyPI), from
the type annotations they already carry: `sudo deploy/install.sh --compiled` on the Pi, or
`make compiled` for a build beside the checkout. The compiled modules compute the same numbers
(`tests/test_compiled.py` flies both and compares them): `FlightCore.step` 5.5× faster than the
pure one, the daemon's `core` stage a third of the pure one's (`make bench`, "compiled"). Compiled code checks the declared types of what pure code hands
it at run time: a list where a tuple is declared is a TypeError, which the tests would find.

This file is read by `setup.py` without importing the package: keep it free of imports.
"""

#: The modules a compiled build compiles (paths from the repository root): what the loop thread
#: runs every tick, measured by `make bench`. Their classes carry `mypyc_attr(serializable=True)`,
#: so that a compiled core deep-copies (the margins tool and the command-table test copy one).
#: The messages (companion/messages.py) and the controller's types (companion/control/types.py)
#: are frozen dataclasses built several times a tick: compiled, they are native classes, and the
#: step ran 55 µs instead of 59 (the median of a circle-morph, two runs each in turn).
#: The mission executor, its trajectories and the fold table run every tick too: interpreted,
#: they ran as bytecode under the compiled step; compiled, the step runs 8 %
#: fewer instructions (callgrind, circle-morph: 276 k → 254 k a step).
#: The frozen dataclasses built every tick write their `__init__` out (`init=False`, one
#: `object.__setattr__` a field): mypyc compiles those calls into stores in the class's slots,
#: where the dataclasses module's generated `__init__` ran as bytecode (44 % of the compiled
#: step): 254 k → 101 k instructions a step (tests/test_value_types.py holds each to its fields).
#: The failsafe table (companion/safety.py) runs at 100 Hz inside the step, on a `Health` value
#: the step builds: interpreted, the two were 29 % of the compiled step's instructions; compiled,
#: with `Health`'s `__init__` written out, the step runs 24 % fewer (callgrind, hover-morph:
#: 102 k → 77 k a step). The settings file still binds its `SafetyConfig`: the config loader
#: reads a compiled class's annotations, which keep `float` and `int` (all that SafetyConfig
#: has) but not `tuple[float, float, float]` (a compiled build leaves the bare class `type`).
#: The scripted pilot (companion/pilot.py) runs each tick of `--autostart` and of every
#: simulated flight.
#: Pure Python stay: the daemon's shells (companion/daemon/), the MAVLink code (pymavlink is
#: untyped), the Arduino link (mypyc takes its messages' ClassVar constants for dataclass fields),
#: the rest of the mission package (the schema and the loader: the ground station's), and the
#: modules whose dataclasses the config loader binds by annotations with tuples in them
#: (settings, vehicle, gains).
COMPILED_MODULES: tuple[str, ...] = (
    "companion/quaternion.py",
    "companion/messages.py",
    "companion/control/types.py",
    "companion/estimation.py",
    "companion/reference.py",
    "companion/cog_frame.py",
    "companion/fold_profile.py",
    "companion/fold_table.py",
    "companion/mission/trajectory.py",
    "companion/mission/executor.py",
    "companion/control/attitude.py",
    "companion/control/observer.py",
    "companion/control/asmc.py",
    "companion/control/mixer.py",
    "companion/control/controller.py",
    "companion/offboard.py",
    "companion/payload_monitor.py",
    "companion/safety.py",
    "companion/pilot.py",
    "companion/mission_run.py",
    "companion/flight.py",
)


def module_name(path: str) -> str:
    """The dotted name of a module listed by its path: `companion/flight.py` → `companion.flight`."""
    return path[:-3].replace("/", ".")


def compiled_modules(paths: tuple[str, ...] = COMPILED_MODULES) -> list[str]:
    """The modules of `paths` (`COMPILED_MODULES`) this process imported compiled (dotted names)."""
    import sys

    found = []
    for path in paths:
        name = module_name(path)
        module = sys.modules.get(name)
        if module is not None and not str(getattr(module, "__file__", "")).endswith(".py"):
            found.append(name)
    return found


def describe(what: str = "flight core", paths: tuple[str, ...] = COMPILED_MODULES) -> str:
    """Which build of `what` (the modules `paths`) this process runs, once it has imported every one
    of them: what the daemon says at start (sim_bridge/native.py asks it for the simulator)."""
    import importlib

    for path in paths:
        importlib.import_module(module_name(path))
    done = compiled_modules(paths)
    if not done:
        return f"{what}: pure Python"
    return f"{what}: compiled by mypyc ({len(done)} of {len(paths)} modules)"
