"""DESIGN.md §2: the import rules between packages, checked on the source's AST.

- companion's pure core imports neither sim_bridge nor groundstation; nor does its shell;
- sim_bridge imports the companion's pure core, never its shell (companion.daemon);
- groundstation imports only the companion's mission schema and topic codecs;
- groundstation and sim_bridge never import each other; nothing imports tests.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "groundstation", "sim_bridge")
#: What the ground station may take from the companion.
GROUNDSTATION_ALLOWED = ("companion.mission", "companion.links.zenoh", "companion.config_file", "companion.extras")


def imports_of(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            found.extend((node.lineno, f"{node.module}.{alias.name}") for alias in node.names)
    return found


def violation(package: str, module: str) -> str | None:
    top = module.split(".")[0]
    if top == "tests":
        return "nothing imports tests"
    if package == "companion" and top in ("sim_bridge", "groundstation"):
        return "the companion is the centre of the star: it imports neither sim_bridge nor groundstation"
    if package == "sim_bridge":
        if top == "groundstation":
            return "sim_bridge and groundstation never import each other"
        if module.startswith("companion.daemon"):
            return "sim_bridge imports the companion's pure core, never its shell"
    if package == "groundstation":
        if top == "sim_bridge":
            return "sim_bridge and groundstation never import each other"
        if top == "companion" and module != "companion" and not module.startswith(GROUNDSTATION_ALLOWED):
            return f"groundstation imports only {', '.join(GROUNDSTATION_ALLOWED)} from the companion"
    return None


def all_violations() -> list[str]:
    problems = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for line, module in imports_of(path):
                reason = violation(package, module)
                if reason:
                    problems.append(f"{path.relative_to(ROOT)}:{line}: imports {module}: {reason}")
    return problems


def test_packages_respect_the_import_rules():
    assert all_violations() == []


@pytest.mark.parametrize("package, module, bad", [
    ("companion", "sim_bridge.plant", True),
    ("companion", "groundstation.cli", True),
    ("sim_bridge", "companion.vehicle", False),
    ("sim_bridge", "companion.daemon.loop", True),
    ("sim_bridge", "groundstation", True),
    ("groundstation", "companion.mission.schema", False),
    ("groundstation", "companion.control.asmc", True),
    ("groundstation", "sim_bridge.plant", True),
    ("companion", "tests.helpers", True),
])
def test_the_rule_checker_itself(package, module, bad):
    assert (violation(package, module) is not None) == bad


# --- what each machine installs (pyproject.toml) ------------------------------------------------

#: The extras' packages; the vehicle must run without any of them (and without the test tools).
NOT_ON_THE_VEHICLE = ("viser", "matplotlib", "trimesh", "PIL", "pandas", "playwright", "mavsdk", "pytest")
_BLOCK = "import sys\nfor name in %r:\n    sys.modules[name] = None  # import name -> ModuleNotFoundError\n" % (NOT_ON_THE_VEHICLE,)


def _python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _BLOCK + code], capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_the_vehicle_installs_only_what_it_runs() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    base = {d.split(">")[0].split("<")[0].split("=")[0].strip().lower() for d in project["dependencies"]}
    assert base == {"numpy", "pyyaml", "pymavlink", "pyserial", "eclipse-zenoh", "mypy_extensions"}, base
    extras = project["optional-dependencies"]
    assert any(d.startswith("viser") for d in extras["ground"]) and any(d.startswith("matplotlib") for d in extras["sim"])


def test_every_companion_module_and_the_daemon_run_without_the_extras() -> None:
    """Import every module of companion/ with the extras' and the tests' packages made absent, then
    run the daemon's own check of the shipped SITL config as far as its arguments (its --help)."""
    done = _python("import importlib, pkgutil, companion\n"
                   "names = [m.name for m in pkgutil.walk_packages(companion.__path__, 'companion.')]\n"
                   "for name in names:\n    importlib.import_module(name)\n"
                   "print(len(names), 'modules')\n"
                   "from companion.daemon.main import main\n"
                   "try:\n    main(['--help'])\nexcept SystemExit as exc:\n    print('exit', exc.code)\n")
    assert done.returncode == 0, done.stderr
    assert "exit 0" in done.stdout and int(done.stdout.split()[0]) > 30, done.stdout


def test_a_command_that_needs_an_extra_says_which_before_it_starts() -> None:
    panel = _python("from groundstation.cli import main\nraise SystemExit(main(['panel', '--port', '0']))")
    assert panel.returncode == 2, panel.stderr
    assert "mq-gcs panel: needs viser" in panel.stderr and "pip install 'morphquad[ground]'" in panel.stderr
    assert "Traceback" not in panel.stderr
    plot = _python("from sim_bridge.cli import main\nraise SystemExit(main(['robustness', '--n', '1']))")
    assert plot.returncode == 2, plot.stderr
    assert "mq-sim robustness: needs matplotlib" in plot.stderr and "morphquad[sim]" in plot.stderr
    assert "flights in" not in plot.stdout  # refused before the first flight
