"""The private-pool schema: names, numbers, packing, proto2 semantics, pool isolation."""

from __future__ import annotations

import numpy as np
import pytest
from google.protobuf import descriptor_pool, text_format

from drope_traj.womd import protos


def test_full_names_match_the_official_package() -> None:
    assert protos.Scenario.DESCRIPTOR.full_name == "waymo.open_dataset.Scenario"
    sub = protos.SimAgentsChallengeSubmission
    assert (
        sub.DESCRIPTOR.enum_types_by_name["SubmissionType"]
        .values_by_name["SIM_AGENTS_SUBMISSION"]
        .number
        == 1
    )
    assert (
        protos.TrafficSignalLaneState.DESCRIPTOR.enum_types_by_name["State"]
        .values_by_name["LANE_STATE_FLASHING_CAUTION"]
        .number
        == 8
    )


def test_private_pool_is_not_the_default_pool() -> None:
    with pytest.raises(KeyError):
        descriptor_pool.Default().FindFileByName(protos.FILE_NAME)
    assert protos.Scenario.DESCRIPTOR.file.pool is protos.POOL


@pytest.mark.parametrize(
    "message, fields",
    [
        (
            "Scenario",
            {
                "timestamps_seconds": 1,
                "tracks": 2,
                "objects_of_interest": 4,
                "scenario_id": 5,
                "sdc_track_index": 6,
                "dynamic_map_states": 7,
                "map_features": 8,
                "current_time_index": 10,
                "tracks_to_predict": 11,
                "compressed_frame_laser_data": 12,
                "frame_camera_tokens": 13,
            },
        ),
        ("ObjectState", {"center_x": 2, "length": 5, "width": 6, "valid": 11}),
        (
            "SimulatedTrajectory",
            {
                "center_x": 2,
                "heading": 5,
                "object_id": 6,
                "width": 7,
                "length": 8,
                "height": 9,
                "object_type": 10,
                "valid": 11,
            },
        ),
        (
            "MapFeature",
            {
                "id": 1,
                "lane": 3,
                "road_line": 4,
                "road_edge": 5,
                "stop_sign": 7,
                "crosswalk": 8,
                "speed_bump": 9,
                "driveway": 10,
            },
        ),
        (
            "SimAgentMetrics",
            {
                "min_average_displacement_error": 13,
                "traffic_light_violation_likelihood": 16,
                "simulated_traffic_light_violation_rate": 17,
            },
        ),
    ],
)
def test_field_numbers(message: str, fields: dict[str, int]) -> None:
    desc = protos.message_class(message).DESCRIPTOR
    assert {name: desc.fields_by_name[name].number for name in fields} == fields


def test_map_feature_oneof() -> None:
    feature = protos.MapFeature(id=7)
    feature.crosswalk.polygon.add(x=1.0)
    assert feature.WhichOneof("feature_data") == "crosswalk"
    feature.lane.speed_limit_mph = 25.0
    assert feature.WhichOneof("feature_data") == "lane"
    assert not feature.HasField("crosswalk")


def _wire(message) -> bytes:
    return message.SerializeToString()


def test_packed_and_unpacked_fields_on_the_wire() -> None:
    # Unpacked repeated double (field 1, wire type 1): tag 0x09 before every value.
    assert _wire(protos.Scenario(timestamps_seconds=[0.0, 0.1])).count(b"\x09") == 2
    # Unpacked repeated int64 StopSign.lane (field 1, varint): tag 0x08 per value.
    assert _wire(protos.StopSign(lane=[5, 6])) == b"\x08\x05\x08\x06"
    # Packed LaneCenter.entry_lanes (field 9, length-delimited): tag 0x4a, one length.
    assert _wire(protos.LaneCenter(entry_lanes=[5, 6])) == b"\x4a\x02\x05\x06"
    # Packed SimulatedTrajectory.valid (field 11): tag 0x5a.
    assert _wire(protos.SimulatedTrajectory(valid=[True, False])) == b"\x5a\x02\x01\x00"
    packed_float = _wire(protos.SimulatedTrajectory(center_x=[1.0, 2.0, 3.0]))
    assert packed_float[:2] == b"\x12\x0c" and len(packed_float) == 14


def test_parser_accepts_both_encodings() -> None:
    # entry_lanes unpacked on the wire (tag 0x48 per value) still parses.
    assert list(protos.LaneCenter.FromString(b"\x48\x05\x48\x06").entry_lanes) == [5, 6]
    # StopSign.lane packed on the wire still parses.
    assert list(protos.StopSign.FromString(b"\x0a\x02\x05\x06").lane) == [5, 6]


def test_proto2_presence_and_defaults() -> None:
    state = protos.ObjectState()
    assert not state.HasField("valid") and state.valid is False
    state.center_x = 0.0
    assert state.HasField("center_x")
    hist = protos.message_class("SimAgentMetricsConfig.HistogramEstimate")()
    assert hist.additive_smoothing_pseudocount == pytest.approx(0.001)


def test_unknown_enum_value_is_kept_on_reserialisation() -> None:
    data = b"\x08\x07\x10\x09"  # Track(id=7, object_type=9): 9 is not a defined ObjectType
    track = protos.Track.FromString(data)
    assert track.id == 7 and track.object_type == 0 and not track.HasField("object_type")
    assert track.SerializeToString() == data
    with pytest.raises(ValueError):
        protos.Track(object_type=9)


def test_sensor_fields_are_opaque_bytes() -> None:
    blob = protos.ObjectState(center_x=1.5).SerializeToString()  # any message bytes
    scenario = protos.Scenario(compressed_frame_laser_data=[blob], frame_camera_tokens=[b"x"])
    again = protos.Scenario.FromString(scenario.SerializeToString())
    assert list(again.compressed_frame_laser_data) == [blob]
    assert list(again.frame_camera_tokens) == [b"x"]


def test_numpy_float32_assignment_is_exact() -> None:
    values = np.random.default_rng(0).normal(-8000, 100, 80).astype(np.float32)
    traj = protos.SimulatedTrajectory(object_id=3, center_x=values)
    back = protos.SimulatedTrajectory.FromString(traj.SerializeToString())
    np.testing.assert_array_equal(np.asarray(back.center_x, dtype=np.float32), values)


def test_metrics_config_parses_from_text_format() -> None:
    text = """
    linear_speed { histogram { min_val: 0.0 max_val: 25.0 num_bins: 10 }
                   independent_timesteps: true metametric_weight: 0.05 }
    collision_indication { bernoulli { additive_smoothing_pseudocount: 0.1 }
                           metametric_weight: 0.25 }
    """
    config = text_format.Parse(text, protos.SimAgentMetricsConfig())
    assert config.linear_speed.WhichOneof("estimator") == "histogram"
    assert config.linear_speed.histogram.num_bins == 10
    assert config.collision_indication.bernoulli.additive_smoothing_pseudocount == (
        pytest.approx(0.1)
    )


def test_submission_messages_round_trip() -> None:
    sub = protos.SimAgentsChallengeSubmission(
        submission_type=1,
        account_name="a@b.c",
        unique_method_name="m",
        authors=["x", "y"],
        uses_lidar_data=False,
        num_model_parameters="3M",
        public_model_names=["p"],
        acknowledge_complies_with_closed_loop_requirement=True,
    )
    rollouts = sub.scenario_rollouts.add(scenario_id="abc")
    rollouts.joint_scenes.add().simulated_trajectories.add(object_id=1, center_x=[1.0] * 80)
    again = protos.SimAgentsChallengeSubmission.FromString(sub.SerializeToString())
    assert again == sub
    assert again.SerializeToString() == sub.SerializeToString()
