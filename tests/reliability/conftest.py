"""Tiny shards for the reliability tests (``tests/tiny_run.py``, like the app tests' data)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from tests.tiny_run import make_tiny_data
from tests.tiny_run import tiny_space as _tiny_space


@pytest.fixture(autouse=True)
def _no_stale_log_handlers():
    """Drop root log handlers bound to a closed stream: an app run in-process earlier (Hydra's
    job logging) leaves one on the captured stderr of its test, and a later log record would
    print a "Logging error" traceback into another test's stderr."""
    root = logging.getLogger()
    root.handlers = [
        h for h in root.handlers if not getattr(getattr(h, "stream", None), "closed", False)
    ]
    yield


@pytest.fixture(scope="session")
def tiny_space():
    return _tiny_space()


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory: pytest.TempPathFactory, tiny_space) -> Path:
    """8 train, 2 val scenes labelled with the tiny action space."""
    return make_tiny_data(tmp_path_factory.mktemp("reliability_data"), tiny_space, 8, 2, 2)
