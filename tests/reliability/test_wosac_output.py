"""Issue 15 item 6 (part): ``drope-wosac --json`` is strict JSON; a duplicated agent is named."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drope_traj.apps.wosac import finite_json, main
from drope_traj.womd import protos
from drope_traj.womd.convert import arrays_to_scenario
from drope_traj.womd.submission import rollouts_from_proto, rollouts_to_proto, write_submission
from drope_traj.womd.tfrecord import TFRecordWriter
from tests.factories import SUBMISSION_META as META
from tests.factories import make_rollouts
from tests.factories import road_scenario as make_scenario


def _strict(text: str) -> dict:
    def refuse(name: str):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_finite_json_nulls_and_lists_non_finite_numbers() -> None:
    doc, where = finite_json({"a": [1.0, float("inf")], "b": {"c": float("nan"), "d": 2}, "e": "x"})
    assert doc == {"a": [1.0, None], "b": {"c": None, "d": 2}, "e": "x"}
    assert where == ["a[1]", "b.c"]


def test_a_rollout_1e30_away_is_refused_before_it_is_scored(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Issue 34 item 9: such a submission used to be scored (minutes, 6.5 GB, inf minADE written
    as null); now it is refused in one line before any scoring (``MAX_EXTENT_M``)."""
    scenario = make_scenario(scenario_id="far", seed=0)
    rollouts = make_rollouts(scenario, num_rollouts=4, seed=1)
    rollouts.x[:] += 1e30
    record = tmp_path / "scenarios.tfrecord"
    with TFRecordWriter(record) as writer:
        writer.write(arrays_to_scenario(scenario).SerializeToString())
    [shard] = write_submission([(scenario, rollouts)], tmp_path / "sub", META, num_rollouts=4)
    code = main(
        ["--scenario", str(record), "--rollouts", str(shard), "--num-rollouts", "4", "--json"]
    )
    captured = capsys.readouterr()
    assert (code, captured.out) == (65, "")
    [line] = captured.err.splitlines()
    assert line.startswith("drope-wosac: error: scenario far: rollout 0, object ")
    assert "x = 1e+30" in line and "MAX_EXTENT_M" in line


def test_a_duplicated_agent_in_one_rollout_names_scenario_rollout_and_object() -> None:
    scenario = make_scenario(scenario_id="dup", seed=0)
    msg = rollouts_to_proto(make_rollouts(scenario, num_rollouts=3, seed=1))
    trajs = msg.joint_scenes[2].simulated_trajectories
    first = trajs[0].object_id
    trajs[1].object_id = first  # same object count, one object twice, one missing
    with pytest.raises(ValueError) as err:
        rollouts_from_proto(protos.ScenarioRollouts.FromString(msg.SerializeToString()))
    assert str(err.value) == f"scenario dup: rollout 2 simulates object {first} 2 times"


def test_a_missing_agent_in_one_rollout_is_named() -> None:
    scenario = make_scenario(scenario_id="gap", seed=0)
    msg = rollouts_to_proto(make_rollouts(scenario, num_rollouts=2, seed=1))
    gone = msg.joint_scenes[1].simulated_trajectories[-1].object_id
    del msg.joint_scenes[1].simulated_trajectories[-1]
    with pytest.raises(
        ValueError, match=f"scenario gap: rollout 1 lacks object {gone}, which rollout 0 simulates"
    ):
        rollouts_from_proto(msg)


def test_check_rollouts_names_the_duplicated_object() -> None:
    import numpy as np

    from drope_traj.metrics.scene import check_rollouts

    scenario = make_scenario(scenario_id="dup", seed=0)
    rollouts = make_rollouts(scenario, num_rollouts=2, seed=1)
    rollouts.object_id = np.r_[rollouts.object_id[:-1], rollouts.object_id[0]]
    with pytest.raises(
        ValueError,
        match=f"scenario dup: .*object {int(rollouts.object_id[0])} is simulated 2 times",
    ):
        check_rollouts(scenario, rollouts, num_rollouts=2)
