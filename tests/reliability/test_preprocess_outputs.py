"""Issue 15 items 3 and 5 (part): overwrite loses nothing, a stop at any write converges, an input
without a single scene fails in one line."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from drope_traj.core import fileio
from drope_traj.core.paths import PROJECT_ROOT
from drope_traj.data.shards import MANIFEST, read_manifest
from drope_traj.data.writing import NoScenesError, preprocess
from drope_traj.womd import write_records
from tests.factories import make_scenario, raw_inputs, small_config, small_space, write_tfrecord


def _raw(tmp_path: Path, files: int = 2, per_file: int = 3) -> Path:
    return raw_inputs(tmp_path, files, per_file)


def _run(raw: Path, out: Path, spp: int = 2, overwrite: bool = False, **scene) -> dict:
    return preprocess(
        str(raw / "*.tfrecord"),
        out,
        small_space(),
        small_config(**scene),
        scenes_per_shard=spp,
        overwrite=overwrite,
    )


def _contents(out: Path) -> dict[str, str]:
    """File name -> sha256 (markers and manifest without their timings)."""
    found = {}
    for p in sorted(out.iterdir()):
        data = p.read_bytes()
        if p.suffix == ".json":
            obj = json.loads(data)
            obj.pop("seconds", None)
            obj.pop("process_seconds", None)
            data = json.dumps(obj, sort_keys=True).encode()
        found[p.name] = hashlib.sha256(data).hexdigest()
    return found


def _check_consistent(out: Path) -> None:
    """Every marker's shard is on disk; a manifest, when there is one, matches the markers."""
    markers = {}
    for m in out.glob("*.json"):
        if m.name == MANIFEST or m.name.endswith("-read-errors.json"):
            continue
        content = json.loads(m.read_text())
        markers[m.name] = content
        if content["shard"]:
            assert (out / content["shard"]).is_file(), f"{m.name} names missing {content['shard']}"
    if (out / MANIFEST).exists():
        manifest = json.loads((out / MANIFEST).read_text())
        for shard in manifest["shards"]:
            assert (out / shard["name"]).is_file(), f"manifest names missing {shard['name']}"
            marker = markers.get(shard["name"].removesuffix(".tar") + ".json")
            assert marker is not None and marker["scenes"] == shard["scenes"], shard


def test_overwrite_of_a_finished_folder_same_config_loses_nothing(tmp_path: Path) -> None:
    raw, out = _raw(tmp_path), tmp_path / "out"
    first = _run(raw, out)
    before = _contents(out)
    again = _run(raw, out, overwrite=True)
    assert again["num_scenes"] == first["num_scenes"] == 6 and len(list(out.glob("*.tar"))) == 4
    assert _contents(out) == before
    _check_consistent(out)


def test_overwrite_with_another_config_replaces_and_removes_what_it_no_longer_makes(
    tmp_path: Path,
) -> None:
    raw, out = _raw(tmp_path), tmp_path / "out"
    _run(raw, out, spp=1)  # 6 shards
    redone = _run(raw, out, spp=2, overwrite=True)  # 4 shards, other names for chunks 2
    _check_consistent(out)
    straight = tmp_path / "straight"
    _run(raw, straight, spp=2)
    assert _contents(out) == _contents(straight)
    assert redone["num_scenes"] == 6 and read_manifest(str(out))["num_shards"] == 4


class _Stop(BaseException):
    pass


def _stop_after(monkeypatch: pytest.MonkeyPatch, n: int) -> None:
    """Make the n-th atomic write (0-based) stop the job half-way: temp written, not renamed."""
    real_replace, calls = os.replace, [0]

    def replace(src, dst):
        if str(dst).startswith(str(Path(src).parent)) and Path(src).name.endswith(".tmp"):
            calls[0] += 1
            if calls[0] > n:
                raise _Stop
        return real_replace(src, dst)

    monkeypatch.setattr(fileio.os, "replace", replace)


@pytest.mark.parametrize("overwrite", [False, True])
def test_a_rerun_after_a_stop_at_any_write_converges(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, overwrite: bool
) -> None:
    raw = _raw(tmp_path)
    start = tmp_path / "start"
    if overwrite:
        _run(raw, start, spp=1)  # a finished folder of another config
    else:
        start.mkdir()
    reference = tmp_path / "reference"
    shutil.copytree(start, reference)
    _run(raw, reference, spp=2, overwrite=overwrite)
    want = _contents(reference)
    writes = 4 + 4 + 1  # 4 shards + 4 markers + manifest
    for n in range(writes):
        out = tmp_path / f"run{n}"
        shutil.copytree(start, out)
        with monkeypatch.context() as m:
            _stop_after(m, n)
            with pytest.raises(_Stop):
                _run(raw, out, spp=2, overwrite=overwrite)
        _check_consistent(out)
        _run(raw, out, spp=2, overwrite=overwrite)
        assert _contents(out) == want, f"stop after {n} writes"


def test_a_marker_whose_shard_went_missing_is_redone(tmp_path: Path) -> None:
    raw, out = _raw(tmp_path), tmp_path / "out"
    _run(raw, out)
    want = _contents(out)
    for tar in out.glob("*.tar"):  # the state the old overwrite=true left behind
        tar.unlink()
    _run(raw, out)
    assert _contents(out) == want


def test_input_without_a_single_scene_fails_with_counted_reasons(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    bad = make_scenario(1, scenario_id="bad")
    bad.valid[0, 10] = False  # sdc invalid at the current step
    write_tfrecord(raw / "a.tfrecord", [bad, bad])
    write_records(raw / "b.tfrecord", [b"\xff not a proto"])
    with pytest.raises(NoScenesError) as err:
        _run(raw, tmp_path / "out")
    msg = str(err.value)
    assert "\n" not in msg and "no scene from 3 records in 2 input files" in msg, msg
    assert "2 SceneError" in msg and "1 DecodeError" in msg, msg


def test_the_app_exits_65_with_one_line(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    write_records(raw / "b.tfrecord", [b"\xff not a proto", b"\x00\x01"])
    env = {**os.environ, "PROJECT_ROOT": str(tmp_path), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "drope_traj.apps.preprocess",
            f"input={raw}/*.tfrecord",
            f"output_dir={tmp_path / 'out'}",
            f"hydra.run.dir={tmp_path / 'hydra'}",
        ],
        cwd=PROJECT_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 65, proc.stderr[-2000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("drope-preprocess: ") and "no scene from 2 records" in last, proc.stderr[
        -2000:
    ]
    assert "Traceback" not in proc.stderr
