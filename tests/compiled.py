"""A compiled build of the flight core and the simulator beside the checkout, for the tests and `make bench`.

`compiled_tree()` copies companion/ and sim_bridge/ to build/compiled/<key>/ and compiles
`companion.native.COMPILED_MODULES` there with mypyc, as `deploy/install.sh --compiled` does on
the Pi (through setup.py), and the simulator's `sim_bridge.native.COMPILED_MODULES` with them.
<key> is a hash of every copied source and of the interpreter, so an edit makes a new build and
a rerun reuses the old one. Run it with PYTHONPATH=<that folder>: its companion/ and
sim_bridge/ then shadow the checkout's. The checkout itself is never compiled in place (a
stale extension module would shadow an edited .py).

    python -m tests.compiled        # build (or find) it and print its folder (make compiled)
"""

from __future__ import annotations

import fcntl
import hashlib
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "sim_bridge")


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*") if p.is_file() and "__pycache__" not in p.parts)


def _key() -> str:
    digest = hashlib.sha256(sys.version.encode())
    for path in _sources():
        digest.update(str(path.relative_to(ROOT)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def compiled_tree() -> Path:
    """The folder of a compiled build of the current sources (built now if there is none)."""
    from companion.native import COMPILED_MODULES as CORE
    from sim_bridge.native import COMPILED_MODULES as SIMULATOR

    modules = (*CORE, *SIMULATOR)
    final = ROOT / "build" / "compiled" / _key()
    if (final / ".done").exists():
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    # One build at a time: a second caller (another test worker, make bench) waits for the first's
    # build and takes it, rather than compiling the same sources beside it on the same cores.
    with open(final.parent / f"{final.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (final / ".done").exists():
            return final
        return _build(final, modules)


def _build(final: Path, modules: tuple[str, ...]) -> Path:
    # Built in a folder of its own, then renamed: two processes building at once cannot mix their files.
    dest = Path(tempfile.mkdtemp(prefix=final.name + ".", dir=final.parent))
    for path in _sources():
        target = dest / path.relative_to(ROOT)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)
    shutil.copy2(ROOT / "pyproject.toml", dest / "pyproject.toml")  # mypy's settings
    for shared in ("deploy", "tests"):  # what the code and the tests find beside the packages
        (dest / shared).symlink_to(ROOT / shared)
    mypyc = Path(sys.executable).parent / "mypyc"
    run = subprocess.run([str(mypyc), *modules], cwd=dest, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"mypyc failed in {dest}:\n{run.stdout[-4000:]}\n{run.stderr[-4000:]}")
    built = sorted(p.relative_to(dest) for pkg in PACKAGES for p in (dest / pkg).rglob("*.so"))
    if len(built) < len(modules):
        raise RuntimeError(f"mypyc built {len(built)} extension modules for {len(modules)} sources in {dest}")
    (dest / ".done").write_text("\n".join(map(str, built)) + "\n")
    if final.exists() and not (final / ".done").exists():  # a build that was killed half-way
        shutil.rmtree(final, ignore_errors=True)
    try:
        dest.rename(final)
    except OSError:  # another process finished the same build first: use that one
        shutil.rmtree(dest, ignore_errors=True)
    return final


if __name__ == "__main__":
    print(compiled_tree())
