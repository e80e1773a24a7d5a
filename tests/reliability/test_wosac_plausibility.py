"""Issue 15 item 6 (rest): ``drope-wosac`` warns when rollouts are implausible in ways the
realism metric rewards: agents far from every map feature, speeds no road user reaches."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from drope_traj.apps.wosac import main
from drope_traj.womd.convert import arrays_to_scenario
from drope_traj.womd.submission import (
    MAX_MAP_DISTANCE_M,
    MAX_SPEED_MPS,
    implausible_rollouts,
    write_submission,
)
from drope_traj.womd.tfrecord import TFRecordWriter
from tests.factories import SUBMISSION_META as META
from tests.factories import make_rollouts
from tests.factories import road_scenario as make_scenario


def test_plausible_rollouts_get_no_warning() -> None:
    scenario = make_scenario(scenario_id="ok")
    rollouts = make_rollouts(scenario, num_rollouts=4)
    before = rollouts.x.copy()
    assert implausible_rollouts(scenario, rollouts) == []
    assert np.array_equal(rollouts.x, before)  # pure


def test_an_agent_far_from_the_map_is_named() -> None:
    scenario = make_scenario(scenario_id="far")
    rollouts = make_rollouts(scenario, num_rollouts=4)
    # rollout 2, agent 1 drifts sideways: 0.2 m per step (2 m/s, a plausible speed), ~ 60 m at the
    # end
    rollouts.y[2, 1] += 0.75 * np.arange(1, 81)
    [warning] = implausible_rollouts(scenario, rollouts)
    assert "scenario far" in warning and f"{MAX_MAP_DISTANCE_M:g} m from every map point" in warning
    assert f"rollout 2, object {int(rollouts.object_id[1])}, simulated step 79" in warning
    assert "official WOSAC metric" in warning
    assert implausible_rollouts(scenario, rollouts, max_map_distance_m=100.0) == []


def test_an_agent_off_the_map_in_the_log_itself_is_exempt() -> None:
    scenario = make_scenario(scenario_id="lot")
    scenario.y[2] += 100.0  # logged 100 m beside the road (a parking lot the map does not cover)
    assert implausible_rollouts(scenario, make_rollouts(scenario, num_rollouts=4)) == []


def test_an_agent_whose_log_ends_may_drive_on_beyond_the_map() -> None:
    scenario = make_scenario(scenario_id="exit")
    rollouts = make_rollouts(scenario, num_rollouts=4)
    rollouts.y[2, 1] += 0.75 * np.arange(1, 81)  # as in the far test, but the log ends at step 60
    scenario.valid[int(np.flatnonzero(scenario.object_id == rollouts.object_id[1])[0]), 60:] = False
    assert implausible_rollouts(scenario, rollouts) == []


def test_the_public_submission_gets_no_warning_shifted_by_10_km_it_gets_two(womd_arrays) -> None:  # noqa: F811  (pytest fixture imported above)
    scenario, rollouts = womd_arrays
    assert implausible_rollouts(scenario, rollouts) == []
    shifted = dataclasses.replace(rollouts, y=rollouts.y + np.float32(10_000))
    far, fast = implausible_rollouts(scenario, shifted)
    assert (
        "agent-steps are more than 50 m from every map point" in far
        and "faster than 70 m/s" in fast
    )


def test_a_speed_no_road_user_reaches_is_named_also_the_jump_from_the_current_state() -> None:
    scenario = make_scenario(scenario_id="fast")
    rollouts = make_rollouts(scenario, num_rollouts=4, noise=0.0)
    rollouts.x[1, 0, 40:] += 7.0  # 1 m per step at 10 m/s plus 7 m: 80 m/s at simulated step 40
    [warning] = implausible_rollouts(scenario, rollouts)
    assert f"faster than {MAX_SPEED_MPS:g} m/s" in warning
    assert f"rollout 1, object {int(rollouts.object_id[0])}, simulated step 40, 80" in warning
    assert "1 of" in warning

    teleported = make_rollouts(scenario, num_rollouts=4, noise=0.0)
    teleported.x[3, 2, :] += 10.0  # the whole future 10 m ahead: a 100 m/s first step only
    [warning] = implausible_rollouts(scenario, teleported)
    assert "rollout 3" in warning and "simulated step 0," in warning


def test_drope_wosac_warns_on_stderr_and_in_json_when_shifted_10_km(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    scenario = make_scenario(scenario_id="shifted")
    rollouts = make_rollouts(scenario, num_rollouts=4)
    rollouts.y[:] += 10_000.0  # what scored 0.469 vs 0.258 on the public pair
    record = tmp_path / "scenarios.tfrecord"
    with TFRecordWriter(record) as writer:
        writer.write(arrays_to_scenario(scenario).SerializeToString())
    [shard] = write_submission([(scenario, rollouts)], tmp_path / "sub", META, num_rollouts=4)
    args = ["--scenario", str(record), "--rollouts", str(shard), "--num-rollouts", "4"]
    assert main([*args, "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert len(doc["warnings"]) == 2, doc["warnings"]  # far from the map, and the 100 km/step jump
    assert any("from every map point" in w for w in doc["warnings"])
    assert any("faster than" in w for w in doc["warnings"])
    assert captured.err.count("drope-wosac: warning: implausible rollouts: scenario shifted") == 2
    assert "official WOSAC metric" in captured.err

    assert main(args) == 0  # text output warns as well
    captured = capsys.readouterr()
    assert "drope-wosac: warning: implausible rollouts" in captured.err
    assert "# SimAgentsBucketedMetrics" in captured.out


def test_json_warnings_is_empty_for_plausible_rollouts(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    scenario = make_scenario(scenario_id="fine")
    record = tmp_path / "scenarios.tfrecord"
    with TFRecordWriter(record) as writer:
        writer.write(arrays_to_scenario(scenario).SerializeToString())
    [shard] = write_submission(
        [(scenario, make_rollouts(scenario, num_rollouts=4))],
        tmp_path / "sub",
        META,
        num_rollouts=4,
    )
    assert (
        main(["--scenario", str(record), "--rollouts", str(shard), "--num-rollouts", "4", "--json"])
        == 0
    )
    captured = capsys.readouterr()
    assert json.loads(captured.out)["warnings"] == []
    assert "implausible" not in captured.err
