"""Which optional part of the package (pyproject.toml's extras) a missing module belongs to.

The vehicle installs only what it runs; the ground station's panel and the simulator's figures
are the extras ``ground`` and ``sim``. A command that needs one says so, instead of a traceback.
"""

from __future__ import annotations

import sys
from typing import Any, Callable

#: The top-level modules of the extras, and the extra that brings each.
EXTRA_OF_MODULE = {"viser": "ground", "matplotlib": "sim"}


def missing_extra(exc: ModuleNotFoundError, what: str) -> str | None:
    """The message for `what` (e.g. "mq-gcs panel") failing on a module of an extra; None if the
    module is not one of the extras' (a real bug: let it raise)."""
    name = (exc.name or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(name)
    if extra is None:
        return None
    return (f"{what}: needs {name}, which this install lacks: it comes with the '{extra}' extra "
            f"(pip install 'morphquad[{extra}]'; a vehicle installs without it)")


def run_command(program: str, command: str, handler: Callable[[Any], int], args: Any) -> int:
    """A CLI's `handler(args)`; a module of an extra that is not installed is exit status 2 and
    one line saying which extra to install, not a traceback (any other missing module raises)."""
    try:
        return handler(args)
    except ModuleNotFoundError as exc:
        message = missing_extra(exc, f"{program} {command}")
        if message is None:
            raise
        print(message, file=sys.stderr)
        return 2
