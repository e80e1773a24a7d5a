"""Issue 15 item 10: shards, markers, manifest and submission files get the umask's permissions."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from drope_traj.data.writing import preprocess
from drope_traj.womd.submission import package_submission
from tests.factories import make_scenario, small_config, small_space, write_tfrecord


@pytest.fixture(params=[0o022, 0o027])
def umask(request: pytest.FixtureRequest):
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def test_shards_markers_and_manifest_respect_the_umask(tmp_path: Path, umask: int) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    write_tfrecord(raw / "in.tfrecord", [make_scenario(i, scenario_id=f"s{i}") for i in range(2)])
    out = tmp_path / "out"
    preprocess(str(raw / "*.tfrecord"), out, small_space(), small_config(), scenes_per_shard=1)
    modes = {p.name: p.stat().st_mode & 0o777 for p in out.iterdir()}
    assert len(modes) == 5 and set(modes.values()) == {0o666 & ~umask}, modes


def test_submission_archive_respects_the_umask(tmp_path: Path, umask: int) -> None:
    shard = tmp_path / "submission.binproto-00000-of-00001"
    shard.write_bytes(b"x")
    archive = package_submission([shard], tmp_path / "sub" / "submission.tar.gz")
    assert archive.stat().st_mode & 0o777 == 0o666 & ~umask
