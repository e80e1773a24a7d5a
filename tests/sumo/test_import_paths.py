"""The test folders are packages under ``tests``: ``tests/sumo`` must not shadow eclipse-sumo."""

from __future__ import annotations

from pathlib import Path

import pytest


def test_sumo_module_is_the_installed_package() -> None:
    sumo = pytest.importorskip("sumo")
    tests_dir = Path(__file__).resolve().parents[1]
    assert tests_dir not in Path(sumo.__file__).resolve().parents, sumo.__file__
