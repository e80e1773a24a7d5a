"""Locations the apps need: the Hydra config tree and the project root.

From a checkout (``src/drope_traj`` beside ``conf/``, also an editable install) the configs are
the repository's ``conf/`` and the project root is the repository. A regular install (``pip
install .``, a wheel) carries a copy of ``conf/`` as package data (``drope_traj/conf``, see
``[tool.hatch.build.targets.wheel.force-include]`` in ``pyproject.toml``) and its project root,
where ``data/`` and ``logs/`` go by default, is the current folder. ``DROPE_CONF_DIR`` overrides
the config tree, ``PROJECT_ROOT`` the root (``conf/paths/default.yaml``).
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]  # drope_traj/core/paths.py -> drope_traj
_CHECKOUT = _PACKAGE.parents[1]  # src/drope_traj -> the repository


def _is_checkout(root: Path) -> bool:
    return (root / "pyproject.toml").is_file() and (root / "conf" / "train.yaml").is_file()


#: Whether this package runs from a source checkout (else from an installed copy).
FROM_CHECKOUT = _PACKAGE.parent.name == "src" and _is_checkout(_CHECKOUT)

#: The repository root, or for an installed package the folder it was started from.
PROJECT_ROOT = _CHECKOUT if FROM_CHECKOUT else Path.cwd()

#: Hydra config tree: the checkout's ``conf/``, else the packaged copy.
CONF_DIR = Path(
    os.environ.get("DROPE_CONF_DIR", _CHECKOUT / "conf" if FROM_CHECKOUT else _PACKAGE / "conf")
).resolve()

__all__ = ["CONF_DIR", "FROM_CHECKOUT", "PROJECT_ROOT"]
