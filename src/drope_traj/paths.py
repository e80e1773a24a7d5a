"""Locations the apps need: the repository's ``conf/`` tree and the project root."""

from __future__ import annotations

import os
from pathlib import Path

#: Repository root (``src/drope_traj/paths.py`` -> two levels up from the package).
PROJECT_ROOT = Path(__file__).resolve().parents[2]

#: Hydra config tree. ``DROPE_CONF_DIR`` overrides it for non-editable installs.
CONF_DIR = Path(os.environ.get("DROPE_CONF_DIR", PROJECT_ROOT / "conf")).resolve()
