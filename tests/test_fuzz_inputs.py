"""Property-based fuzzing of every configuration loader: bad input is a ConfigError naming file, line and key.

Each loader gets at least 10 000 cases (hypothesis): random text, the shipped file mutated
(lines dropped, duplicated, swapped; values replaced by other types, non-finite numbers,
huge or negative numbers; keys misspelt; bytes cut off), and documents generated from the
loader's own key vocabulary with random values. Whatever comes in, the loader either returns
its dataclass or raises `companion.config_file.ConfigError` whose file is the one given and
whose line is in the file; anything else (a KeyError, a TypeError, a ValueError from deep
inside) is a failure.

(The Arduino frame decoder, the mission loader and the mocap decoder have their own 10 000-case
fuzz tests in tests/test_arduino_link.py, tests/test_mission_schema.py and
tests/test_mavlink_mocap.py.)
"""

from __future__ import annotations

import math
import random
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st

from companion import vehicle as vm
from companion.config_file import ConfigError, parse_toml
from companion.control.gains import gains_from_doc
from companion.daemon.config import DaemonConfig, load_daemon_config
from sim_bridge.faults import FAULT_KINDS, FAULT_TYPES, parse_faults
from sim_bridge.worldfile import WorldFile, parse_world
from tests.fuzzing import examples

pytestmark = pytest.mark.xdist_group("fuzz-inputs")  # the count check reads what the fuzz test counted in this process

ROOT = Path(__file__).resolve().parents[1]
FUZZ = settings(max_examples=examples(10_000), deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

_TOKENS = ["inf", "-inf", "nan", "0", "-0.0", "1e308", "-1", "true", "false", '""', '"x"', "[]", "[1, 2]",
           "[1, 2, 3]", "[1.0, 2.0, 3.0, 4.0]", '["a", "b", "c"]', "{}", "{ a = 1 }", "1979-05-27", "[[1]]",
           '"sensor"', '"wall"', '"asmc"', '"both"', '"down"', '"mocap_dropout"', "[0, 0, 0]", "[-5, 5, 0.5]",
           '"\\u00e9"', "'lit'", '"""multi\nline"""', "0x10", "1_000", "+3.5", "[1, [2, 3]]", '"a" "b"']
_HEADERS = ["[loop]", "[serial]", "[frame]", "[asmc]", "[[faults]]", "[[payload]]", "[mismatch]", "[rotor]", "[flight]",
            "[flight.safety]", "[x]", "[[wall]]", "[mavlink]", "[[mavlink.links]]", "[zenoh]", "[observer]", "[mass]",
            "[servo]", "[pid]", "[mixer]", "[logs]", "[mocap]", "[flight.estimator]", "[faults]", "[[loop]]", "["]
_JUNK = "abc=[]{}\"'#.,-_ 019\t\r\n\x00é€"


def value(rng: random.Random, extra: tuple[str, ...] = ()) -> str:
    """A TOML value (or something that is almost one)."""
    if extra and rng.random() < 0.3:
        return rng.choice(extra)
    kind = rng.randrange(5)
    if kind == 0:
        return str(rng.randint(-10**12, 10**12))
    if kind == 1:
        return repr(rng.choice([rng.uniform(-1e3, 1e3), rng.uniform(-1, 1), 10.0 ** rng.randint(-300, 300)]))
    if kind == 2:
        return '"' + "".join(rng.choice("abcxyz _-.019") for _ in range(rng.randrange(8))) + '"'
    return rng.choice(_TOKENS + list(extra))


def mutate(text: str, rng: random.Random, extra: tuple[str, ...] = ()) -> str:
    """`text` with one to four random edits: values replaced, lines dropped, duplicated, swapped or
    cut, keys misspelt, junk and table headers inserted."""
    lines = text.splitlines()
    keys = vocabulary(text)
    for _ in range(rng.randint(1, 4)):
        if not lines:
            lines = [""]
        k = rng.randrange(len(lines))
        line = lines[k]
        op = rng.choice(["value", "value", "value", "drop", "dup", "swap", "key", "junk", "header", "cut"])
        if op == "value" and "=" in line:
            lines[k] = line.split("=", 1)[0] + "= " + value(rng, extra)
        elif op == "drop":
            del lines[k]
        elif op == "dup":
            lines.insert(k, line)
        elif op == "swap":
            j = rng.randrange(len(lines))
            lines[k], lines[j] = lines[j], lines[k]
        elif op == "key":
            name = rng.choice(keys)
            name = rng.choice([name, name + "_x", name[:-1] or "y", name.upper(), name.replace("_", "-"), name + "_deg"])
            lines.insert(k, f"{name} = {value(rng, extra)}")
        elif op == "junk":
            lines.insert(k, "".join(rng.choice(_JUNK) for _ in range(rng.randrange(30))))
        elif op == "header":
            lines.insert(k, rng.choice(_HEADERS))
        elif op == "cut":
            lines = lines[:k] + [line[: rng.randrange(len(line) + 1)]]
    return "\n".join(lines) + "\n"


def generate(rng: random.Random, keys: list[str], tables: list[str], extra: tuple[str, ...] = ()) -> str:
    """A document of random tables and keys from the loader's vocabulary."""
    out = []
    for _ in range(rng.randrange(5)):
        if rng.random() < 0.5:
            out.append(rng.choice(tables))
        for _ in range(rng.randrange(6)):
            out.append(f"{rng.choice(keys)} = {value(rng, extra)}")
    return "\n".join(out) + "\n"


def shipped(path: str) -> str:
    return (ROOT / path).read_text(encoding="utf-8")


def vocabulary(text: str) -> list[str]:
    return sorted(set(re.findall(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*=", text, re.M))) or ["x"]


def builder(texts: list[str], tables: list[str], keys: list[str] | None = None, extra: tuple[str, ...] = ()):
    """A mutated example or a generated document from a seeded `random.Random` (one hypothesis
    draw an example, which keeps 10 000 cases a loader fast)."""
    vocab = keys or sorted({k for t in texts for k in vocabulary(t)})

    def build(rng: random.Random) -> str:
        if rng.random() < 0.6:
            return mutate(rng.choice(texts), rng, extra)
        return generate(rng, vocab, tables, extra)

    return build


def check_error(exc: ConfigError, file: str, text: str) -> None:
    assert exc.file == file
    lines = max(text.count("\n"), len(text.splitlines()), text.count("\r"))
    assert 0 <= exc.line <= lines + 1, (exc.line, text)
    assert isinstance(exc.key, str) and exc.message
    assert str(exc).startswith(file)


# --- the loaders ------------------------------------------------------------------------------

FAULT_EXAMPLE = """# every kind once
[[faults]]
kind = "mocap_dropout"
at_s = 1.0
duration_s = 0.5

[[faults]]
kind = "mocap_jump"
at_s = 2.0
offset_w_m = [0.5, 0.0, 0.0]

[[faults]]
kind = "serial_cut"
at_s = 3.0
direction = "down"

[[faults]]
kind = "rotor_weak"
at_s = 4.0
rotor = 2
thrust_scale = 0.4

[[faults]]
kind = "geofence_push"
at_s = 5.0
wind_w_m_s = [6.0, 0.0, 0.0]
gust_std_m_s = 1.0

[[faults]]
kind = "battery_low"
at_s = 6.0
sag_v = 1.0

[[faults]]
kind = "estimator_divergence"
at_s = 7.0
gyro_bias_b_rad_s = [0.0, 0.0, 3.0]
"""


VEHICLE_TABLES = ["[frame]", "[mass]", "[rotor]", "[servo]", "[x]"]
GAINS_TABLES = ["[asmc]", "[observer]", "[pid]", "[mixer]", "[x]"]
DAEMON_TABLES = ["[loop]", "[serial]", "[mocap]", "[logs]", "[flight]", "[flight.safety]", "[flight.estimator]",
                 "[mavlink]", "[[mavlink.links]]", "[zenoh]", "[x]"]
WORLD_TABLES = ["[[payload]]", "[[wall]]", "[mismatch]", "[[faults]]", "[x]"]
FAULT_TABLES = ["[[faults]]", "[faults]", "[x]"]
FAULT_KEYS = sorted({"kind", "at_s", "duration_s", "x"} | {f for cls in FAULT_TYPES.values() for f in cls.__dataclass_fields__})
FAULT_KIND_VALUES = tuple(f'"{k}"' for k in FAULT_KINDS)


def load_daemon_text(text: str, path: Path) -> DaemonConfig:
    path.write_text(text, encoding="utf-8")
    return load_daemon_config(path)


def loaders(scratch: Path) -> list[tuple]:
    """(name, file name the error must carry, documents builder, load(text), what a loaded one satisfies)."""
    daemon_path = scratch / "companion.toml"
    worlds = [shipped(f"deploy/worlds/{n}.toml") for n in ("grasp", "traverse-gap", "hover-morph", "circle-morph")]
    world_with_faults = FAULT_EXAMPLE.replace("# every kind once", "duration_s = 5.0\nstart_position_m = [0.0, 0.0, 1.0]")
    return [
        ("vehicle", "vehicle.toml", builder([shipped("deploy/vehicle.toml")], VEHICLE_TABLES),
         lambda text: vm.vehicle_params_from_doc(parse_toml(text, "vehicle.toml")),
         lambda p: isinstance(p, vm.VehicleParams) and p.frame.fold_max_rad > p.frame.fold_min_rad and p.mass_kg > 0.0),
        ("gains", "gains.toml", builder([shipped("deploy/gains.toml")], GAINS_TABLES),
         lambda text: gains_from_doc(parse_toml(text, "gains.toml")),
         lambda g: all(math.isfinite(v) for v in g.asmc.k_p1)),
        ("daemon config", str(daemon_path),
         builder([shipped("deploy/config/lab.toml"), shipped("deploy/config/sitl.toml")], DAEMON_TABLES),
         lambda text: load_daemon_text(text, daemon_path),
         lambda c: isinstance(c, DaemonConfig) and c.loop.clock in ("wall", "sensor")),
        ("world", "world.toml", builder(worlds + [world_with_faults], WORLD_TABLES, extra=FAULT_KIND_VALUES),
         lambda text: parse_world(text, "world.toml"),
         lambda w: isinstance(w, WorldFile) and w.duration_s > 0.0 and all(not f.problems() for f in w.faults)),
        ("faults", "faults.toml", builder([FAULT_EXAMPLE], FAULT_TABLES, FAULT_KEYS, FAULT_KIND_VALUES),
         lambda text: parse_faults(text, "faults.toml"),
         lambda faults: all(f.KIND in FAULT_KINDS and not f.problems() for f in faults)),
    ]


_SCRATCH: list[Path] = []
COUNTS: dict[str, dict[str, int]] = {}


@pytest.mark.slow
@FUZZ
@given(rng=st.randoms(use_true_random=False), raw=st.text(max_size=200))
def test_fuzz_every_config_loader(tmp_path_factory, rng, raw):
    """Each example feeds every loader two documents: its own mutated or generated one and raw text."""
    if not _SCRATCH:
        _SCRATCH.append(tmp_path_factory.mktemp("fuzz"))
    for name, file, build, load, ok in loaders(_SCRATCH[0]):
        for text in (build(rng), raw):
            counts = COUNTS.setdefault(name, {"cases": 0, "loaded": 0})
            counts["cases"] += 1
            try:
                loaded = load(text)
            except ConfigError as exc:
                check_error(exc, file, text)
            except Exception as exc:  # anything else is the bug this test hunts
                note(f"{name} input:\n{text}")
                raise AssertionError(f"{name} loader raised {type(exc).__name__}: {exc}") from exc
            else:
                counts["loaded"] += 1
                assert ok(loaded), (name, text)


def test_the_fuzzing_reached_every_loader_often_and_some_inputs_loaded():
    """Runs after the fuzz test (file order): at least 10 000 cases each (scaled: tests/fuzzing.py), and the mutations are
    mild enough that a share of them still load (so the checks after loading were exercised)."""
    if not COUNTS:
        pytest.skip("the fuzz test did not run in this session (-m 'not slow')")
    for name, counts in COUNTS.items():
        assert counts["cases"] >= examples(10_000), (name, counts)
        assert counts["loaded"] >= examples(100), (name, counts)


def test_the_examples_themselves_load():
    assert len(parse_faults(FAULT_EXAMPLE, "faults.toml")) == 7
    for n in ("grasp", "traverse-gap", "hover-morph", "circle-morph"):
        parse_world(shipped(f"deploy/worlds/{n}.toml"), n)
    vm.vehicle_params_from_doc(parse_toml(shipped("deploy/vehicle.toml"), "v"))
    gains_from_doc(parse_toml(shipped("deploy/gains.toml"), "g"))


def test_a_file_that_is_not_utf8_is_a_config_error(tmp_path):
    from sim_bridge.faults import load_faults
    from sim_bridge.worldfile import load_world

    path = tmp_path / "latin1.toml"
    path.write_bytes(b'duration_s = 1.0\n# caf\xe9\n')
    for load in (load_world, load_faults):
        with pytest.raises(ConfigError) as err:
            load(str(path))
        assert err.value.file == str(path)


def test_a_daemon_config_that_is_not_utf8_is_a_config_error(tmp_path):
    path = tmp_path / "companion.toml"
    path.write_bytes(b'vehicle_id = "mq1"\n# caf\xe9\n')
    with pytest.raises(ConfigError) as err:
        load_daemon_config(path)
    assert err.value.line == 2 and "not UTF-8" in str(err.value)
