"""Issue 34 items 4, 8 and 9 (drope-wosac): bad options, damaged archives, a full stdout, NaN in
a logged state and absurd coordinates are one line ``drope-wosac: error: ...`` with the README's
exit code and no traceback; the plausibility check runs before scoring."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

from drope_traj.apps import wosac
from drope_traj.core.errors import EXIT_DATA, EXIT_IO, EXIT_USAGE
from drope_traj.core.paths import PROJECT_ROOT
from drope_traj.womd.convert import arrays_to_scenario
from drope_traj.womd.submission import MAX_EXTENT_M, write_submission
from drope_traj.womd.tfrecord import TFRecordWriter
from tests.factories import SUBMISSION_META as META
from tests.factories import make_rollouts
from tests.factories import road_scenario as make_scenario


def _pair(tmp_path: Path, scenario=None, rollouts=None) -> tuple[Path, Path]:
    scenario = scenario or make_scenario(scenario_id="s", seed=0)
    rollouts = rollouts or make_rollouts(scenario, num_rollouts=4, seed=1)
    record = tmp_path / "scenarios.tfrecord"
    with TFRecordWriter(record) as writer:
        writer.write(arrays_to_scenario(scenario).SerializeToString())
    [shard] = write_submission([(scenario, rollouts)], tmp_path / "sub", META, num_rollouts=4)
    return record, shard


def _main(args: list[str], capsys) -> tuple[int, str, str]:
    code = wosac.main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err.strip()


def _args(record: Path, rollouts: Path | str, *more: str) -> list[str]:
    return ["--scenario", str(record), "--rollouts", str(rollouts), "--num-rollouts", "4", *more]


def _one_line(err: str) -> str:
    assert len(err.splitlines()) == 1 and err.startswith("drope-wosac: error: "), err
    assert "Traceback" not in err
    return err


def test_a_truncated_tar_gz_is_data(tmp_path: Path, capsys) -> None:
    record, shard = _pair(tmp_path)
    archive = tmp_path / "submission.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        tar.add(shard, arcname=shard.name)
    data = archive.read_bytes()
    for cut in (len(data) // 2, len(data) - 9, 12):  # EOFError, gzip and zlib errors
        archive.write_bytes(data[:cut])
        code, out, err = _main(_args(record, archive), capsys)
        assert (code, out) == (EXIT_DATA, ""), err
        assert str(archive) in _one_line(err) and "truncated or damaged" in err


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--device", "nope"], "--device 'nope' is not a torch device"),
        (["--num-rollouts", "0"], "--num-rollouts must be >= 1, got 0"),
    ],
)
def test_bad_options_are_usage(tmp_path: Path, capsys, extra, says) -> None:
    record, shard = _pair(tmp_path)
    code, out, err = _main([*_args(record, shard), *extra], capsys)
    assert (code, out) == (EXIT_USAGE, "") and says in _one_line(err)


def test_a_submission_glob_matching_nothing_is_usage(tmp_path: Path, capsys) -> None:
    record, _ = _pair(tmp_path)
    code, out, err = _main(_args(record, tmp_path / "none-*.binproto"), capsys)
    assert code == EXIT_USAGE and "no submission shard matches" in _one_line(err)


@pytest.mark.parametrize("json_flag", [[], ["--json"]])
def test_stdout_on_a_full_disk_is_74_without_a_traceback(tmp_path: Path, json_flag) -> None:
    record, shard = _pair(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT / "src")}
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "drope_traj.apps.wosac", *_args(record, shard), *json_flag],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            timeout=300,
        )
    err = proc.stderr.strip()
    assert proc.returncode == EXIT_IO, err
    assert _one_line(err) == (
        "drope-wosac: error: writing the scores to /dev/full failed: No space left on device "
        "(errno 28)"
    )


def test_a_nan_in_a_logged_valid_state_names_track_and_step(tmp_path: Path, capsys) -> None:
    scenario = make_scenario(scenario_id="nan", seed=0)
    rollouts = make_rollouts(scenario, num_rollouts=4, seed=1)
    heading = scenario.heading.copy()
    heading[2, 40] = np.nan
    valid = scenario.valid.copy()
    valid[2, 40] = True
    record, shard = _pair(
        tmp_path, dataclasses.replace(scenario, heading=heading, valid=valid), rollouts
    )
    code, out, err = _main(_args(record, shard), capsys)
    assert (code, out) == (EXIT_DATA, "")
    assert "scenario nan: logged heading is nan" in _one_line(err)
    assert f"track 2 (id {int(scenario.object_id[2])}) step 40" in err


def test_rollouts_beyond_the_extent_are_refused_before_anything_is_scored(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    scenario = make_scenario(scenario_id="far", seed=0)
    rollouts = make_rollouts(scenario, num_rollouts=4, seed=1)
    rollouts.y[1, 2, 30] += np.float32(2 * MAX_EXTENT_M)
    record, shard = _pair(tmp_path, scenario, rollouts)
    called = []
    monkeypatch.setattr(wosac, "score_scenario", lambda *a, **k: called.append(1))
    monkeypatch.setattr(wosac, "implausible_rollouts", lambda *a, **k: called.append(2) or [])
    code, out, err = _main(_args(record, shard), capsys)
    assert (code, out, called) == (EXIT_DATA, "", [])
    assert _one_line(err).startswith("drope-wosac: error: scenario far: rollout 1, object ")
    assert "simulated step 30: y = " in err and "MAX_EXTENT_M" in err


def test_the_plausibility_check_runs_before_scoring(tmp_path: Path, capsys, monkeypatch) -> None:
    record, shard = _pair(tmp_path)
    order = []
    real_check, real_score = wosac.implausible_rollouts, wosac.score_scenario
    monkeypatch.setattr(
        wosac, "implausible_rollouts", lambda *a: order.append("check") or real_check(*a)
    )
    monkeypatch.setattr(
        wosac, "score_scenario", lambda *a, **k: order.append("score") or real_score(*a, **k)
    )
    code, _, _ = _main(_args(record, shard), capsys)
    assert (code, order) == (0, ["check", "score"])
