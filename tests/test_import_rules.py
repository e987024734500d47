"""DESIGN.md §2: the import rules between packages, checked on the source's AST.

- companion's pure core imports neither sim_bridge nor groundstation; nor does its shell;
- sim_bridge imports the companion's pure core, never its shell (companion.daemon);
- groundstation imports only the companion's mission schema and topic codecs;
- groundstation and sim_bridge never import each other; nothing imports tests.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "groundstation", "sim_bridge")
#: What the ground station may take from the companion.
GROUNDSTATION_ALLOWED = ("companion.mission", "companion.links.zenoh", "companion.config_file")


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
