"""Scenario protos <-> ScenarioArrays: exact round trips, values, file loading, bad payloads."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drope_traj.womd import (
    MapKind,
    ReadStats,
    TFRecordError,
    TFRecordWriter,
    arrays_to_scenario,
    convert,
    expand_paths,
    load_scenarios,
    protos,
    read_scenario_protos,
    scenario_to_arrays,
    write_records,
)
from drope_traj.womd.arrays import ScenarioArrays
from tests.factories import make_arrays


def assert_arrays_equal(a: ScenarioArrays, b: ScenarioArrays) -> None:
    """Every field equal, with the same dtype and shape (NaN equals NaN)."""
    for f in dataclasses.fields(ScenarioArrays):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if f.name == "extras":
            assert va.keys() == vb.keys(), f.name
            for key in va:
                _assert_array_equal(va[key], vb[key], f"extras[{key}]")
        elif isinstance(va, np.ndarray):
            _assert_array_equal(va, vb, f.name)
        else:
            assert va == vb, f.name


def _assert_array_equal(va: np.ndarray, vb: np.ndarray, name: str) -> None:
    assert va.dtype == vb.dtype, f"{name}: {va.dtype} != {vb.dtype}"
    assert va.shape == vb.shape, f"{name}: {va.shape} != {vb.shape}"
    assert np.array_equal(va, vb, equal_nan=va.dtype.kind == "f"), name


@pytest.mark.parametrize("seed", range(8))
def test_arrays_proto_arrays_is_exact(seed: int) -> None:
    arrays = make_arrays(seed, num_objects=seed, num_features=2 * seed, num_signal_lanes=seed % 4)
    scenario = protos.Scenario.FromString(arrays_to_scenario(arrays).SerializeToString())
    assert_arrays_equal(scenario_to_arrays(scenario), arrays)


def test_arrays_through_tfrecord_file_are_exact(tmp_path: Path) -> None:
    originals = [make_arrays(s, num_steps=91, scenario_id=f"s{s}") for s in range(4)]
    for compression in (None, "gzip"):
        path = tmp_path / f"scenes-{compression}.tfrecord"
        with TFRecordWriter(path, compression=compression) as writer:
            for arrays in originals:
                writer.write(arrays_to_scenario(arrays).SerializeToString())
        loaded = list(load_scenarios(path))
        assert len(loaded) == 4
        for got, want in zip(loaded, originals, strict=True):
            assert_arrays_equal(got, want)


def test_real_scenario_arrays_round_trip(scenario_record: bytes) -> None:
    arrays = scenario_to_arrays(protos.Scenario.FromString(scenario_record))
    assert_arrays_equal(scenario_to_arrays(arrays_to_scenario(arrays)), arrays)
    # lane neighbours/boundaries travel in extras and come back unchanged
    assert arrays.extras["lane_topology_offsets"].shape == (302,)
    assert arrays.extras["lane_topology_bytes"].size > 0


def test_values_follow_the_proto(scenario_record: bytes) -> None:
    scenario = protos.Scenario.FromString(scenario_record)
    arrays = scenario_to_arrays(scenario)
    a, t = 5, 37
    state = scenario.tracks[a].states[t]
    assert arrays.x[a, t] == state.center_x and arrays.vy[a, t] == np.float32(state.velocity_y)
    assert arrays.valid[a, t] == state.valid
    lane_m = int(np.flatnonzero(arrays.map_kind == MapKind.LANE)[3])
    lane = scenario.map_features[lane_m].lane
    np.testing.assert_array_equal(arrays.polyline(lane_m)[:, 0], [p.x for p in lane.polyline])
    lo, hi = arrays.lane_entry_offsets[lane_m : lane_m + 2]
    entry = arrays.lane_entry[lo:hi]
    assert entry.tolist() == list(lane.entry_lanes)
    assert arrays.lane_speed_limit_mph[lane_m] == lane.speed_limit_mph
    ls = scenario.dynamic_map_states[20].lane_states[4]
    s = int(np.flatnonzero(arrays.signal_lane_id == ls.lane)[0])
    assert arrays.signal_state[20, s] == ls.state
    assert arrays.signal_stop_point[20, s].tolist() == [
        ls.stop_point.x,
        ls.stop_point.y,
        ls.stop_point.z,
    ]


def _slow_states(scenario) -> np.ndarray:
    return np.array(
        [convert._STATE_GETTER(s) for t in scenario.tracks for s in t.states], dtype=np.float64
    ).reshape(-1, 10)


def _slow_points(scenario) -> np.ndarray:
    out = []
    for feature in scenario.map_features:
        member = feature.WhichOneof("feature_data")
        if member == "stop_sign":
            if feature.stop_sign.HasField("position"):
                out.append(convert._XYZ(feature.stop_sign.position))
        elif member is not None:
            kind = convert._KIND_OF_MEMBER[member]
            data = getattr(feature, member)
            out.extend(convert._XYZ(p) for p in getattr(data, convert._POINTS_FIELD[kind]))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def _assert_fast_paths_match(scenario) -> None:
    np.testing.assert_array_equal(convert._state_table(scenario.tracks), _slow_states(scenario))
    np.testing.assert_array_equal(scenario_to_arrays(scenario).map_points, _slow_points(scenario))


def test_wire_fast_paths_run_and_match_attribute_access(
    scenario_record: bytes, monkeypatch: pytest.MonkeyPatch
) -> None:
    scenario = protos.Scenario.FromString(scenario_record)
    expected_states, expected_points = _slow_points_and_states(scenario)

    def no_fallback(_):
        raise AssertionError("attribute fallback used on real WOMD data")

    monkeypatch.setattr(convert, "_STATE_GETTER", no_fallback)
    np.testing.assert_array_equal(convert._state_table(scenario.tracks), expected_states)
    arrays = scenario_to_arrays(scenario)  # the point fallback would call _XYZ per point:
    np.testing.assert_array_equal(arrays.map_points, expected_points)
    owners = [
        (
            m,
            convert._KIND_OF_MEMBER[f.WhichOneof("feature_data")],
            getattr(f, f.WhichOneof("feature_data")),
        )
        for m, f in enumerate(scenario.map_features)
        if f.WhichOneof("feature_data") != "stop_sign"
    ]
    counts = np.diff(arrays.map_point_offsets)[[m for m, _, _ in owners]]
    within = np.concatenate([np.arange(n) for n in counts])
    assert convert._points_wire(owners, counts, within) is not None


def _slow_points_and_states(scenario) -> tuple[np.ndarray, np.ndarray]:
    return _slow_states(scenario), _slow_points(scenario)


def test_fast_paths_fall_back_on_other_layouts() -> None:
    scenario = protos.Scenario(timestamps_seconds=[0.0, 0.1, 0.2])
    track = scenario.tracks.add(id=-5, object_type=2)
    track.states.add(
        center_x=1.0,
        center_y=2.0,
        center_z=3.0,
        length=4.0,
        width=5.0,
        height=6.0,
        heading=7.0,
        velocity_x=8.0,
        velocity_y=9.0,
        valid=True,
    )
    track.states.add(center_z=1e-4, valid=False)
    track.states.add(center_x=0.5, valid=False)  # an odd layout -> attribute access
    lane = scenario.map_features.add(id=1).lane
    lane.speed_limit_mph, lane.type, lane.interpolating = 25.0, 2, True
    lane.polyline.add(x=1.0, y=2.0, z=3.0)
    lane.polyline.add(x=4.0, y=5.0, z=6.0)
    scenario.map_features.add(id=2).stop_sign.position.x = 9.0
    scenario.map_features.add(id=3).road_edge.polyline.add(x=7.0, y=8.0, z=9.0)
    _assert_fast_paths_match(scenario)
    scenario.map_features.add(id=4).crosswalk.polygon.add(x=1.0)  # y, z absent -> fallback
    _assert_fast_paths_match(scenario)
    arrays = scenario_to_arrays(scenario)
    assert arrays.x[0].tolist() == [1.0, 0.0, 0.5] and arrays.valid[0].tolist() == [1, 0, 0]
    assert arrays.map_points.tolist() == [[1, 2, 3], [4, 5, 6], [9, 0, 0], [7, 8, 9], [1, 0, 0]]


def test_empty_scenario() -> None:
    arrays = scenario_to_arrays(protos.Scenario())
    assert arrays.num_objects == 0 and arrays.num_steps == 0
    assert arrays.x.shape == (0, 0) and arrays.map_points.shape == (0, 3)
    assert arrays.signal_present.shape == (0, 0)
    assert (
        arrays_to_scenario(arrays).SerializeToString()
        == protos.Scenario(
            scenario_id="", sdc_track_index=0, current_time_index=0
        ).SerializeToString()
    )


def test_inconsistent_state_count_is_reported(tmp_path: Path) -> None:
    scenario = protos.Scenario(scenario_id="bad", timestamps_seconds=[0.0, 0.1])
    scenario.tracks.add(id=4).states.add(valid=True)
    with pytest.raises(ValueError, match="track 0 .id 4. has 1 states, expected 2"):
        scenario_to_arrays(scenario)
    path = tmp_path / "bad.tfrecord"
    good = arrays_to_scenario(make_arrays(0)).SerializeToString()
    write_records(path, [good, scenario.SerializeToString(), good])
    with pytest.raises(TFRecordError, match="record 1 at byte offset") as info:
        list(load_scenarios(path))
    assert info.value.record_index == 1 and info.value.offset == len(good) + 16
    stats = ReadStats()
    assert len(list(load_scenarios(path, skip_corrupt=True, stats=stats))) == 2
    assert (stats.records, stats.skipped) == (2, 1)


def test_undecodable_payload_is_a_tfrecord_error(tmp_path: Path) -> None:
    path = tmp_path / "garbage.tfrecord"
    write_records(path, [b"\xff\xff\xff"])
    with pytest.raises(TFRecordError, match="not a valid Scenario"):
        list(read_scenario_protos(path))
    stats = ReadStats()
    assert list(read_scenario_protos(path, skip_corrupt=True, stats=stats)) == []
    assert stats.skipped == 1 and stats.records == 0


def test_globs_and_lists(tmp_path: Path) -> None:
    for i in range(3):
        write_records(
            tmp_path / f"shard-{i}.tfrecord",
            [arrays_to_scenario(make_arrays(i, scenario_id=f"id{i}")).SerializeToString()],
        )
    ids = [a.scenario_id for a in load_scenarios(str(tmp_path / "shard-*.tfrecord"))]
    assert ids == ["id0", "id1", "id2"]
    assert len(expand_paths([tmp_path / "shard-0.tfrecord", str(tmp_path / "shard-[12]*")])) == 3
    with pytest.raises(FileNotFoundError, match="no file matches"):
        expand_paths(str(tmp_path / "nothing-*.tfrecord"))
    with pytest.raises(FileNotFoundError, match="no such file"):
        expand_paths(tmp_path / "missing.tfrecord")


# --- property tests: random valid protos ---------------------------------------------------------

_F64 = st.floats(allow_nan=False, width=64)
_F32 = st.floats(allow_nan=False, width=32)
_I32 = st.integers(-(2**31), 2**31 - 1)
_I64 = st.integers(-(2**63), 2**63 - 1)


def _maybe(draw, strategy, p_absent: float = 0.3):
    return None if draw(st.floats(0, 1)) < p_absent else draw(strategy)


def _kwargs(draw, fields: dict) -> dict:
    out = {}
    for name, strategy in fields.items():
        value = _maybe(draw, strategy)
        if value is not None:
            out[name] = value
    return out


@st.composite
def scenarios(draw):
    """Random ``Scenario`` messages, including fields ScenarioArrays keeps only as extras."""
    num_steps = draw(st.integers(0, 5))
    scenario = protos.Scenario(
        timestamps_seconds=draw(st.lists(_F64, min_size=num_steps, max_size=num_steps))
    )
    state_fields = {
        "center_x": _F64,
        "center_y": _F64,
        "center_z": _F64,
        "length": _F32,
        "width": _F32,
        "height": _F32,
        "heading": _F32,
        "velocity_x": _F32,
        "velocity_y": _F32,
        "valid": st.booleans(),
    }
    for _ in range(draw(st.integers(0, 4))):
        track = scenario.tracks.add(**_kwargs(draw, {"id": _I32, "object_type": st.integers(0, 4)}))
        for _ in range(num_steps):
            track.states.add(**_kwargs(draw, state_fields))
    scenario.objects_of_interest.extend(draw(st.lists(_I32, max_size=3)))
    for name, strategy in (
        ("scenario_id", st.text(max_size=20)),
        ("sdc_track_index", _I32),
        ("current_time_index", _I32),
    ):
        value = _maybe(draw, strategy)
        if value is not None:
            setattr(scenario, name, value)
    point = st.builds(protos.MapPoint, x=_F64, y=_F64, z=_F64)
    points = st.lists(point, max_size=4)
    for _ in range(draw(st.integers(0, 6))):
        feature = scenario.map_features.add(id=draw(_I64))
        kind = draw(
            st.sampled_from(
                [
                    "lane",
                    "road_line",
                    "road_edge",
                    "stop_sign",
                    "crosswalk",
                    "speed_bump",
                    "driveway",
                    None,
                ]
            )
        )
        if kind == "lane":
            lane = feature.lane
            lane.speed_limit_mph = draw(_F64)
            lane.type = draw(st.integers(0, 3))
            lane.interpolating = draw(st.booleans())
            lane.polyline.extend(draw(points))
            lane.entry_lanes.extend(draw(st.lists(_I64, max_size=3)))
            lane.exit_lanes.extend(draw(st.lists(_I64, max_size=3)))
            for _ in range(draw(st.integers(0, 2))):
                nb = lane.left_neighbors.add(feature_id=draw(_I64), self_start_index=draw(_I32))
                nb.boundaries.add(boundary_feature_id=draw(_I64), boundary_type=3)
            lane.right_boundaries.add(lane_start_index=0, lane_end_index=draw(_I32))
        elif kind in ("road_line", "road_edge"):
            data = getattr(feature, kind)
            data.type = draw(st.integers(0, 8 if kind == "road_line" else 2))
            data.polyline.extend(draw(points))
        elif kind == "stop_sign":
            feature.stop_sign.lane.extend(draw(st.lists(_I64, max_size=3)))
            if draw(st.booleans()):
                feature.stop_sign.position.CopyFrom(draw(point))
            feature.stop_sign.SetInParent()
        elif kind is not None:
            getattr(feature, kind).SetInParent()
            getattr(feature, kind).polygon.extend(draw(points))
    lane_ids = draw(st.lists(_I64, max_size=3, unique=True))
    for _ in range(draw(st.integers(0, num_steps))):
        dms = scenario.dynamic_map_states.add()
        for lane_id in lane_ids:
            if draw(st.booleans()):
                dms.lane_states.add(
                    lane=lane_id, state=draw(st.integers(0, 8)), stop_point=draw(point)
                )
    for _ in range(draw(st.integers(0, 2))):
        scenario.tracks_to_predict.add(track_index=draw(_I32), difficulty=draw(st.integers(0, 2)))
    if draw(st.booleans()):
        scenario.compressed_frame_laser_data.append(draw(st.binary(max_size=20)))
    return scenario


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=scenarios())
def test_random_protos_round_trip(scenario) -> None:
    data = scenario.SerializeToString()
    parsed = protos.Scenario.FromString(data)
    assert parsed.SerializeToString() == data
    _assert_fast_paths_match(parsed)
    arrays = scenario_to_arrays(parsed)
    rebuilt = arrays_to_scenario(arrays)
    assert_arrays_equal(
        scenario_to_arrays(protos.Scenario.FromString(rebuilt.SerializeToString())), arrays
    )
    # everything but wire presence of default values survives
    assert rebuilt.tracks_to_predict == parsed.tracks_to_predict
    assert [f.lane.left_neighbors for f in rebuilt.map_features] == [
        f.lane.left_neighbors for f in parsed.map_features
    ]
    assert list(rebuilt.compressed_frame_laser_data) == list(parsed.compressed_frame_laser_data)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    objects=st.integers(0, 8),
    steps=st.integers(1, 12),
    features=st.integers(0, 12),
    lanes=st.integers(0, 4),
)
def test_random_arrays_round_trip(
    seed: int, objects: int, steps: int, features: int, lanes: int
) -> None:
    arrays = make_arrays(
        seed, num_objects=objects, num_steps=steps, num_features=features, num_signal_lanes=lanes
    )
    data = arrays_to_scenario(arrays).SerializeToString()
    assert_arrays_equal(scenario_to_arrays(protos.Scenario.FromString(data)), arrays)


@settings(max_examples=150, deadline=None)
@given(payload=st.binary(max_size=400))
def test_random_payloads_only_raise_tfrecord_error(tmp_path_factory, payload: bytes) -> None:
    path = tmp_path_factory.mktemp("payload") / "p.tfrecord"
    length = struct.pack("<Q", len(payload))
    write_records(path, [payload])
    assert path.stat().st_size == len(length) + len(payload) + 8
    try:
        list(load_scenarios(path))
    except TFRecordError as err:
        assert err.record_index == 0 and err.offset == 0
