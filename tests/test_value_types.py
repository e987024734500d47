"""The flight core's frozen dataclasses whose `__init__` is written out are still what the
dataclass says: the same parameters in the same order, kinds and defaults as their fields, each
argument stored in its own field, and frozen.

Why they are written out: mypyc compiles a written-out `__init__` (`object.__setattr__` per
field) into stores in the class's own slots, while the `__init__` that the dataclasses module
generates runs as bytecode in the compiled build too; ten of these values are built every tick,
and building them was 44 % of the compiled `FlightCore.step` (README, "The fourth pass": 254 k
→ 101 k instructions a step once written out). In pure Python the two are the same code. What a hand-written `__init__` can get wrong
(a field left out or added, a default or an order that differs, one argument stored in another
field) is what this checks, for every such class in the compiled modules.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import inspect

import pytest

from companion import native
from companion.native import module_name
from sim_bridge.native import COMPILED_MODULES as SIMULATOR

COMPILED_MODULES = (*native.COMPILED_MODULES, *SIMULATOR)  # the flight core's and the simulator's (make compiled builds both)

native.describe()  # imports every module of the flight core's list, so that compiled_modules() sees them
if native.compiled_modules():  # a compiled class's __init__ has no signature to read; tests/test_compiled.py flies that build
    pytest.skip("the written-out inits are read from the pure build's source", allow_module_level=True)


def _written_out() -> list[type]:
    """Every frozen dataclass of the compiled modules with an `__init__` of its own source."""
    found = []
    for path in COMPILED_MODULES:
        name = module_name(path)
        module = importlib.import_module(name)
        for cls in vars(module).values():
            if not (isinstance(cls, type) and cls.__module__ == name and dataclasses.is_dataclass(cls)):
                continue
            init = cls.__dict__.get("__init__")
            if init is not None and init.__code__.co_filename == module.__file__:
                found.append(cls)
    return found


WRITTEN_OUT = _written_out()


def test_the_values_built_every_tick_are_among_them():
    names = {cls.__qualname__ for cls in WRITTEN_OUT}
    assert {"Telemetry", "Setpoint", "ControlOutput", "Estimate", "VehicleState", "MissionCommand",
            "FlightInputs", "FlightOutputs", "ActuatorCommand", "ImuSample", "MocapPose", "LinkStatus", "Health",
            "Observation", "PlantTruth"} <= names, names


@pytest.mark.parametrize("cls", WRITTEN_OUT, ids=lambda c: c.__qualname__)
def test_a_written_out_init_is_the_dataclass_one(cls):
    params = cls.__dataclass_params__
    assert params.frozen and not params.init, f"{cls.__qualname__}: frozen=True, init=False"
    fields = dataclasses.fields(cls)
    parameters = list(inspect.signature(cls.__init__).parameters.values())[1:]
    assert [p.name for p in parameters] == [f.name for f in fields], cls.__qualname__
    for p, f in zip(parameters, fields, strict=True):
        kind = inspect.Parameter.KEYWORD_ONLY if f.kw_only else inspect.Parameter.POSITIONAL_OR_KEYWORD
        assert p.kind == kind, f"{cls.__qualname__}.{f.name}: {p.kind} against the field's {kind}"
        assert p.annotation == f.type, f"{cls.__qualname__}.{f.name}: annotated {p.annotation!r}, the field {f.type!r}"
        if f.default is dataclasses.MISSING:
            assert p.default is inspect.Parameter.empty, f"{cls.__qualname__}.{f.name}: a default the field has not"
        else:
            default_ok = p.default == f.default or (p.default != p.default and f.default != f.default)  # NaN
            assert default_ok, f"{cls.__qualname__}.{f.name}: default {p.default!r}, the field's {f.default!r}"


@pytest.mark.parametrize("cls", WRITTEN_OUT, ids=lambda c: c.__qualname__)
def test_each_argument_lands_in_its_own_field_and_stays_there(cls):
    values = {f.name: object() for f in dataclasses.fields(cls)}  # each one of a kind: `is` tells them apart
    value = cls(**values)
    for name, v in values.items():
        assert getattr(value, name) is v, f"{cls.__qualname__}({name}=...) stored elsewhere"
    name = next(iter(values))
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(value, name, 1.0)
    changed = dataclasses.replace(value, **{name: "changed"})
    assert getattr(changed, name) == "changed" and getattr(value, name) is values[name]
    assert copy.copy(value) == value and type(copy.deepcopy(value)) is cls
