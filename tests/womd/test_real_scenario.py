"""The real WOMD sample parses to the documented numbers and re-serialises byte for byte."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from drope_traj.womd import (
    MapKind,
    ReadStats,
    arrays_to_scenario,
    iter_records_with_offsets,
    load_scenarios,
    protos,
    read_scenario_protos,
    scenario_to_arrays,
)


def test_record_framing(scenario_path: Path) -> None:
    stats = ReadStats()
    records = list(iter_records_with_offsets(scenario_path, stats=stats))
    assert [(i, off, len(p)) for i, off, p in records] == [(0, 0, 952_947)]
    assert stats.records == 1 and stats.skipped == 0
    assert stats.stream_bytes == scenario_path.stat().st_size == 952_963


def test_summary_numbers(scenario_path: Path) -> None:
    (scenario,) = list(read_scenario_protos(scenario_path))
    assert scenario.scenario_id == "637f20cafde22ff8"
    assert len(scenario.timestamps_seconds) == 91
    assert scenario.current_time_index == 10
    assert len(scenario.tracks) == 83
    assert len(scenario.map_features) == 301
    assert scenario.sdc_track_index == 82
    assert [p.track_index for p in scenario.tracks_to_predict] == [72, 43, 42]
    kinds = Counter(f.WhichOneof("feature_data") for f in scenario.map_features)
    assert kinds == {
        "lane": 199,
        "road_line": 59,
        "road_edge": 28,
        "stop_sign": 8,
        "crosswalk": 4,
        "speed_bump": 3,
    }


def test_reserialised_scenario_equals_record(scenario_record: bytes) -> None:
    scenario = protos.Scenario.FromString(scenario_record)
    assert scenario.SerializeToString() == scenario_record


def test_reserialised_submission_equals_file(submission_path: Path) -> None:
    data = submission_path.read_bytes()
    submission = protos.SimAgentsChallengeSubmission.FromString(data)
    assert len(submission.scenario_rollouts) == 1
    rollouts = submission.scenario_rollouts[0]
    assert rollouts.scenario_id == "637f20cafde22ff8"
    assert len(rollouts.joint_scenes) == 32
    assert len(rollouts.joint_scenes[0].simulated_trajectories) == 50
    assert len(rollouts.joint_scenes[0].simulated_trajectories[0].center_x) == 80
    assert submission.SerializeToString() == data


def test_arrays_match_documented_values(scenario_path: Path) -> None:
    (arrays,) = list(load_scenarios(scenario_path))
    assert arrays.scenario_id == "637f20cafde22ff8"
    assert arrays.num_steps == 91 and arrays.num_objects == 83
    assert arrays.current_index == 10 and arrays.sdc_index == 82
    assert arrays.valid.shape == (83, 91) and int(arrays.valid.sum()) == 4596
    np.testing.assert_allclose(arrays.x[arrays.valid].sum(), -35816322.64383518, rtol=1e-15)
    assert arrays.object_id[82] == 2406 and arrays.valid[82].all()
    assert arrays.object_id[arrays.tracks_to_predict].tolist() == [2320, 1676, 1675]
    assert arrays.predict_difficulty.tolist() == [1, 1, 2]
    sdc = (arrays.x[82, 10], arrays.y[82, 10], arrays.z[82, 10])
    assert sdc == (-7785.916487577568, -6683.40586769982, -184.02590608393797)
    assert arrays.heading[82, 10] == np.float32(-1.5457614660263062)
    counts = np.bincount(arrays.map_kind, minlength=8)
    assert counts[MapKind.LANE] == 199 and counts[MapKind.ROAD_LINE] == 59
    assert counts[MapKind.DRIVEWAY] == 0
    lanes = arrays.map_kind == MapKind.LANE
    lane_points = np.diff(arrays.map_point_offsets)[lanes].sum()
    assert lane_points == 10_135
    assert arrays.signal_lane_id.shape == (12,) and arrays.signal_present.all()
    states = Counter(arrays.signal_state.ravel().tolist())
    assert states == {0: 540, 4: 324, 1: 228}


def test_proto_arrays_proto_is_byte_identical(scenario_record: bytes) -> None:
    scenario = protos.Scenario.FromString(scenario_record)
    rebuilt = arrays_to_scenario(scenario_to_arrays(scenario))
    assert rebuilt.SerializeToString() == scenario_record
