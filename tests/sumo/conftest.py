"""Fixtures of the SUMO generator tests: a second copy of the tiny dataset and its config.

The tiny dataset itself (``tiny_dataset``) is the root conftest's, shared with the metrics tests.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from drope_traj.sumo.config import GenerateConfig
from tests.factories import tiny_generate_config, tiny_sumo_dataset


@pytest.fixture(scope="session")
def tiny_dataset_again(shared_root: Path) -> Path:
    """The same config generated a second time into another folder."""
    return tiny_sumo_dataset(shared_root / "sumo-tiny-b")


@pytest.fixture(scope="session")
def tiny_config_factory() -> Callable[..., GenerateConfig]:
    return tiny_generate_config
