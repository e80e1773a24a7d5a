"""Fixtures of the data tests: a folder of synthetic shards (``tests/factories.py``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.factories import make_shards


@pytest.fixture(scope="session")
def shard_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """24 scenes in 8 shards of 3 (from 2 files of 12): enough to split over 2 ranks x 2 workers."""
    return make_shards(
        tmp_path_factory.mktemp("shards"), num_files=2, per_file=12, scenes_per_shard=3
    )
