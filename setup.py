"""setuptools' hook for the compiled build: `MQ_COMPILE=1 pip install --no-build-isolation .` (with
mypy installed) compiles the modules listed in companion/native.py with mypyc; without it the
package is pure Python (everything else about the build is in pyproject.toml)."""

import ast
import os
from pathlib import Path

from setuptools import setup


def _compiled_modules() -> list[str]:
    """COMPILED_MODULES, read from companion/native.py without importing the package."""
    tree = ast.parse((Path(__file__).parent / "companion" / "native.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", "") == "COMPILED_MODULES":
            return list(ast.literal_eval(node.value))
    raise RuntimeError("companion/native.py has no COMPILED_MODULES")


def _ext_modules() -> list:
    if os.environ.get("MQ_COMPILE") != "1":
        return []
    from mypyc.build import mypycify  # mypy: only the compiled build needs it

    return mypycify(_compiled_modules(), opt_level="3")


setup(ext_modules=_ext_modules())
