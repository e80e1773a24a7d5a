"""Fixtures for the WOMD file-layer tests.

The real WOMD sample lives outside the repository (Waymo's licence forbids committing it), at
``<repo>/../shared/womd``; tests that need it skip when it is absent.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED_WOMD = (REPO_ROOT / ".." / "shared" / "womd").resolve()
SCENARIO_FILE = SHARED_WOMD / "motion_data_one_scenario.tfrecord"
SUBMISSION_FILE = SHARED_WOMD / "test_submission.binproto"


@pytest.fixture(scope="session")
def scenario_path() -> Path:
    """Path of the real one-scenario TFRecord (skips the test when it is not available)."""
    if not SCENARIO_FILE.is_file():
        pytest.skip(f"real WOMD sample not found at {SCENARIO_FILE}")
    return SCENARIO_FILE


@pytest.fixture(scope="session")
def scenario_record(scenario_path: Path) -> bytes:
    """The raw payload bytes of the real scenario's single record."""
    data = scenario_path.read_bytes()
    return data[12:-4]


@pytest.fixture(scope="session")
def submission_path() -> Path:
    if not SUBMISSION_FILE.is_file():
        pytest.skip(f"real submission sample not found at {SUBMISSION_FILE}")
    return SUBMISSION_FILE
