"""Submission export: validation, byte-sized shards, tar.gz at the archive root, read-back."""

from __future__ import annotations

import json
import tarfile
from dataclasses import replace

import numpy as np
import pytest

from drope_traj.apps.wosac import main
from drope_traj.womd import protos
from drope_traj.womd.submission import (
    package_submission,
    read_submission,
    rollouts_from_proto,
    rollouts_to_proto,
    write_submission,
)
from tests.factories import SUBMISSION_META, make_rollouts, road_scenario


def test_proto_round_trip_is_exact(synthetic):
    _, rollouts = synthetic
    back = rollouts_from_proto(
        protos.ScenarioRollouts.FromString(rollouts_to_proto(rollouts).SerializeToString())
    )
    assert back.scenario_id == rollouts.scenario_id
    assert np.array_equal(back.object_id, rollouts.object_id)
    for name in ("x", "y", "z", "heading"):
        assert np.array_equal(getattr(back, name), getattr(rollouts, name))


def test_shards_by_bytes_metadata_and_archive_root(tmp_path):
    pairs = [
        (s, make_rollouts(s, num_rollouts=32))
        for s in (road_scenario(scenario_id=f"s{i}", seed=i) for i in range(3))
    ]
    one = len(rollouts_to_proto(pairs[0][1]).SerializeToString())
    shards = write_submission(
        pairs, tmp_path / "out", SUBMISSION_META, shard_bytes=int(one * 1.5), num_rollouts=32
    )
    assert [p.name for p in shards] == [f"submission.binproto-0000{i}-of-00003" for i in range(3)]
    for path in shards:
        msg = protos.SimAgentsChallengeSubmission.FromString(path.read_bytes())
        assert len(msg.scenario_rollouts) == 1
        assert msg.submission_type == 1 and msg.unique_method_name == "drope-traj-test"
        assert (
            msg.HasField("uses_lidar_data")
            and msg.acknowledge_complies_with_closed_loop_requirement
        )
        assert msg.num_model_parameters == "3M"
    archive = package_submission(shards, tmp_path / "submission.tar.gz")
    with tarfile.open(archive, "r:gz") as tar:
        assert sorted(tar.getnames()) == sorted(p.name for p in shards)
    back = {r.scenario_id: r for r in read_submission(archive)}
    assert set(back) == {"s0", "s1", "s2"}
    assert np.array_equal(back["s1"].x, pairs[1][1].x)
    assert not list((tmp_path / "out").glob(".*tmp"))


def test_write_validates_before_writing(tmp_path, synthetic):
    scenario, rollouts = synthetic
    bad = replace(rollouts, object_id=rollouts.object_id[::-1].copy())
    bad.object_id[0] = 999
    with pytest.raises(ValueError, match=r"objects \[999\] are not sim agents"):
        write_submission([(scenario, bad)], tmp_path, SUBMISSION_META, num_rollouts=4)
    with pytest.raises(ValueError, match="expected: 32"):
        write_submission([(scenario, rollouts)], tmp_path, SUBMISSION_META)
    with pytest.raises(ValueError, match="given twice"):
        write_submission([(scenario, rollouts)] * 2, tmp_path, SUBMISSION_META, num_rollouts=4)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "change, match",
    [
        ({"num_model_parameters": "three"}, "num_model_parameters"),
        ({"acknowledge_complies_with_closed_loop_requirement": False}, "closed-loop"),
        ({"authors": ()}, "authors"),
        ({"uses_public_model_pretraining": True}, "public_model_names"),
    ],
)
def test_metadata_rules(tmp_path, synthetic, change, match):
    scenario, rollouts = synthetic
    with pytest.raises(ValueError, match=match):
        write_submission(
            [(scenario, rollouts)], tmp_path, replace(SUBMISSION_META, **change), num_rollouts=4
        )


def test_reader_rejects_bad_files(tmp_path):
    junk = tmp_path / "junk.binproto"
    junk.write_bytes(b"\xff\xff\xff")
    with pytest.raises(ValueError, match="junk.binproto"):
        list(read_submission(junk))
    nested = tmp_path / "nested.tar.gz"
    with tarfile.open(nested, "w:gz") as tar:
        tar.add(junk, arcname="dir/junk.binproto")
    with pytest.raises(ValueError, match="not a shard at the archive root"):
        list(read_submission(nested))


def test_cli_reports_bad_submission(tmp_path, womd_pair, capsys):
    scenario_file, _, _ = womd_pair
    sub = protos.SimAgentsChallengeSubmission()
    sub.scenario_rollouts.add(scenario_id="0000000000000000").joint_scenes.add()
    path = tmp_path / "wrong.binproto"
    path.write_bytes(sub.SerializeToString())
    assert main(["--scenario", str(scenario_file), "--rollouts", str(path)]) == 65  # EX_DATAERR
    assert "0000000000000000" in capsys.readouterr().err


def test_export_of_real_pair_scores_like_the_original(tmp_path, womd_pair, womd_arrays, capsys):
    """Closes the loop: our shards + tar.gz of the real rollouts score as the official pair."""
    scenario_file, _, official = womd_pair
    scenario, rollouts = womd_arrays
    shards = write_submission([(scenario, rollouts)], tmp_path / "shards", SUBMISSION_META)
    archive = package_submission(shards, tmp_path / "submission.tar.gz")
    assert main(["--scenario", str(scenario_file), "--rollouts", str(archive), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["scenarios"]
    for field, value in official.items():
        assert abs(row[field] - value) < 1e-3, field


def test_failure_after_streamed_shards_leaves_nothing(tmp_path):
    good = road_scenario(scenario_id="good")
    bad_s = road_scenario(scenario_id="bad", seed=2)
    bad_r = make_rollouts(bad_s)
    bad_r.x[0, 0, 0] = np.inf

    def pairs():
        yield good, make_rollouts(good)
        yield bad_s, bad_r

    with pytest.raises(ValueError, match="non-finite rollouts.x"):
        write_submission(pairs(), tmp_path, SUBMISSION_META, shard_bytes=1, num_rollouts=4)
    assert list(tmp_path.iterdir()) == []


def test_cli_end_to_end_on_a_synthetic_scenario(tmp_path, capsys):
    """Runs without ../shared: scenario TFRecord + our tar.gz -> CLI == functional score."""
    from drope_traj.metrics import score_scenario
    from drope_traj.womd.convert import arrays_to_scenario
    from drope_traj.womd.tfrecord import TFRecordWriter

    scenarios = [road_scenario(scenario_id=f"syn{i}", seed=i) for i in range(2)]
    rollouts = [make_rollouts(s, num_rollouts=32, seed=10 + i) for i, s in enumerate(scenarios)]
    record = tmp_path / "scenarios.tfrecord"
    with TFRecordWriter(record) as writer:
        for s in scenarios:
            writer.write(arrays_to_scenario(s).SerializeToString())
    shards = write_submission(
        zip(scenarios, rollouts, strict=True), tmp_path / "sub", SUBMISSION_META, shard_bytes=1
    )
    archive = package_submission(shards, tmp_path / "submission.tar.gz")
    assert main(["--scenario", str(record), "--rollouts", str(archive), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["scenario_id"] for r in out["scenarios"]] == ["syn0", "syn1"]
    for row, s, r in zip(out["scenarios"], scenarios, rollouts, strict=True):
        expected = score_scenario(s, r)
        for field, value in expected.items():
            assert row[field] == pytest.approx(value, abs=1e-6), field
    assert (
        main(["--scenario", str(record), "--rollouts", str(tmp_path / "missing.binproto")]) == 64
    )  # EX_USAGE
    assert "missing.binproto" in capsys.readouterr().err
