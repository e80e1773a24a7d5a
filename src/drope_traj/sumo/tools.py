"""Locating and running the SUMO command-line tools.

The pipeline drives SUMO through its binaries (``netgenerate``, ``netconvert``, ``sumo``) and
``tools/randomTrips.py``; the CLI plus file output is several times faster than TraCI and needs
no libsumo (sumo-scenes.md §4.1). All of them come with the ``eclipse-sumo`` wheel.
"""

from __future__ import annotations

import os
import subprocess
import sys
from functools import cache
from importlib import metadata
from pathlib import Path

from drope_traj.core.errors import UsageError

INSTALL_HINT = (
    "SUMO was not found. Install it into this environment with "
    "`pip install eclipse-sumo sumolib` (or set SUMO_HOME to a SUMO installation)."
)


class SumoNotFoundError(UsageError, RuntimeError):
    """SUMO's binaries or tools are missing; the message says how to install them."""


class SumoToolError(RuntimeError):
    """A SUMO tool exited with an error; the message carries the command and its stderr."""


@cache
def sumo_home() -> Path:
    """The SUMO installation folder (holds ``bin/`` and ``tools/``)."""
    env = os.environ.get("SUMO_HOME")
    if env and (Path(env) / "bin").is_dir():
        return Path(env)
    # Located through the installed distribution rather than ``import sumo``, which any folder
    # named ``sumo`` on sys.path (e.g. a test package) would shadow.
    try:
        dist = metadata.distribution("eclipse-sumo")
    except metadata.PackageNotFoundError as err:
        raise SumoNotFoundError(INSTALL_HINT) from err
    home = Path(str(dist.locate_file("sumo")))
    if not (home / "bin").is_dir():
        raise SumoNotFoundError(INSTALL_HINT)
    return home


def binary(name: str) -> str:
    """Path of a SUMO binary such as ``sumo`` or ``netconvert``."""
    path = sumo_home() / "bin" / name
    if not path.exists():
        raise SumoNotFoundError(f"{INSTALL_HINT} (missing {path})")
    return str(path)


def random_trips_script() -> str:
    """Path of ``tools/randomTrips.py``."""
    path = sumo_home() / "tools" / "randomTrips.py"
    if not path.exists():
        raise SumoNotFoundError(f"{INSTALL_HINT} (missing {path})")
    return str(path)


def check_sumo() -> None:
    """Fail early, with the install hint, when any needed tool is missing."""
    for name in ("netgenerate", "netconvert", "sumo"):
        binary(name)
    random_trips_script()
    try:
        import sumolib  # noqa: F401
    except ImportError as err:
        raise SumoNotFoundError(INSTALL_HINT) from err


def tool_env() -> dict[str, str]:
    """Environment for SUMO subprocesses: SUMO_HOME set so tools find their data files."""
    env = dict(os.environ)
    env["SUMO_HOME"] = str(sumo_home())
    return env


def run_tool(args: list[str], cwd: Path) -> None:
    """Run one SUMO command in ``cwd``; raise with its stderr when it fails."""
    proc = subprocess.run(args, cwd=cwd, env=tool_env(), capture_output=True, text=True)
    if proc.returncode != 0:
        raise SumoToolError(
            f"{' '.join(args)} failed with exit code {proc.returncode} in "
            f"{cwd}:\n{proc.stderr[-3000:]}"
        )


def python_tool(script: str, *args: str) -> list[str]:
    """Command line running a SUMO Python tool with this interpreter."""
    return [sys.executable, script, *args]
