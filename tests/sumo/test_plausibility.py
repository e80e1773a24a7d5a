"""Physics of generated scenes, read back through the WOMD reader (the real round trip).

These check what a user of the data relies on, not the code: vehicles drive on lanes, headings
and velocities match the motion, vehicles stay inside the road edges, pedestrians keep to
sidewalks and crosswalks, signals cycle, and the WOMD conventions hold.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from drope_traj.metrics import score_scenario
from drope_traj.metrics.scene import eval_agent_indices
from drope_traj.womd.arrays import MapKind, ObjectType, ScenarioArrays, SignalState
from drope_traj.womd.convert import load_scenarios
from drope_traj.womd.rollouts import logged_rollouts

from .geometry import inside_polygons, on_road, point_segment_distance, segments

pytestmark = pytest.mark.sumo
STEP = 0.1


@pytest.fixture(scope="module")
def scenes(tiny_dataset: Path) -> list[ScenarioArrays]:
    out = list(load_scenarios(sorted(tiny_dataset.glob("*/*.tfrecord"))))
    assert len(out) == 6
    return out


def _moving_vehicles_now(s: ScenarioArrays) -> np.ndarray:
    c = s.current_index
    speed = np.hypot(s.vx[:, c], s.vy[:, c])
    return np.flatnonzero((s.object_type == ObjectType.VEHICLE) & s.valid[:, c] & (speed > 1.0))


def test_womd_layout(scenes: list[ScenarioArrays]) -> None:
    for s in scenes:
        assert s.num_steps == 91 and s.current_index == 10
        np.testing.assert_allclose(np.diff(s.timestamps), STEP, atol=1e-9)
        assert s.valid[s.sdc_index].all() and s.object_type[s.sdc_index] == ObjectType.VEHICLE
        assert len(s.tracks_to_predict) <= 8 and s.sdc_index not in s.tracks_to_predict
        assert s.valid[s.tracks_to_predict].all()
        assert len(np.unique(s.object_id)) == s.num_objects and (s.object_id >= 0).all()
        ids = set(s.map_id.tolist())
        assert len(ids) == len(s.map_id)
        assert set(s.lane_entry.tolist()) <= ids and set(s.lane_exit.tolist()) <= ids
        assert set(s.signal_lane_id.tolist()) <= ids and set(s.stop_sign_lane.tolist()) <= ids
        # Objects within 100 m of the SDC at some step, and nothing beyond.
        d = np.hypot(s.x - s.x[s.sdc_index], s.y - s.y[s.sdc_index])
        assert (np.where(s.valid, d, np.inf).min(axis=1) <= 100.0 + 1e-6).all()


def test_lanes_connect_end_to_start(scenes: list[ScenarioArrays]) -> None:
    """The last point of a lane is the first point of each of its exit lanes (as in WOMD),
    and junction lanes (interpolating) link an entry lane to an exit lane."""
    links = 0
    for s in scenes:
        index = {int(i): m for m, i in enumerate(s.map_id)}
        for m in np.flatnonzero(s.map_kind == MapKind.LANE):
            end = s.polyline(m)[-1]
            for e in s.lane_exit[s.lane_exit_offsets[m] : s.lane_exit_offsets[m + 1]]:
                np.testing.assert_allclose(s.polyline(index[int(e)])[0], end, atol=1e-6)
                links += 1
            if s.lane_interpolating[m]:
                assert s.lane_entry_offsets[m + 1] - s.lane_entry_offsets[m] <= 1
                assert s.lane_exit_offsets[m + 1] - s.lane_exit_offsets[m] <= 1
        spacing = [
            np.linalg.norm(np.diff(s.polyline(m)[:, :2], axis=0), axis=1)
            for m in np.flatnonzero(s.map_kind == MapKind.LANE)
        ]
        assert np.concatenate(spacing).max() <= 0.5 + 1e-6
    assert links > 100


def test_no_nan_anywhere(scenes: list[ScenarioArrays]) -> None:
    for s in scenes:
        for name in (
            "x",
            "y",
            "z",
            "length",
            "width",
            "height",
            "heading",
            "vx",
            "vy",
            "map_points",
            "lane_speed_limit_mph",
            "signal_stop_point",
        ):
            assert np.isfinite(getattr(s, name)).all(), name


def test_box_sizes_by_type(scenes: list[ScenarioArrays]) -> None:
    for s in scenes:
        v = s.valid
        for kind, (lo, hi) in {
            ObjectType.VEHICLE: (2.0, 12.5),
            ObjectType.CYCLIST: (1.5, 2.0),
            ObjectType.PEDESTRIAN: (0.2, 0.6),
        }.items():
            rows = s.object_type == kind
            lengths = s.length[rows][v[rows]]
            assert ((lengths >= lo) & (lengths <= hi)).all(), kind
        np.testing.assert_allclose(s.z[v], s.height[v] / 2, rtol=1e-6)


def test_moving_vehicles_are_on_lane_centrelines(scenes: list[ScenarioArrays]) -> None:
    """Within 1 m of a lane centreline, except mid lane change, where the box centre lies
    between two neighbouring lanes: at most half a lane width (2 m) from the nearer one, the two
    distances adding up to about one lane width. SUMO moves lane changes sideways over 2-4 s."""
    within, total = 0, 0
    for s in scenes:
        lanes = segments(s, MapKind.LANE)
        feature = np.concatenate(
            [
                np.full(max(len(s.polyline(m)) - 1, 0), m)
                for m in np.flatnonzero(s.map_kind == MapKind.LANE)
            ]
        )
        rows = _moving_vehicles_now(s)
        if not len(rows):
            continue
        pts = np.stack([s.x[rows, s.current_index], s.y[rows, s.current_index]], axis=1)
        dist, _ = point_segment_distance(pts, lanes)
        for d in dist:
            per_lane = np.full(len(s.map_id), np.inf)
            np.minimum.at(per_lane, feature, d)
            first, second = np.sort(per_lane)[:2]
            total += 1
            if first <= 1.0:
                within += 1
            else:
                assert first <= 2.0 and first + second <= 4.2, (s.scenario_id, first, second)
    assert total >= 20
    assert within / total >= 0.95


def test_heading_and_speed_match_displacement(scenes: list[ScenarioArrays]) -> None:
    errors, speed_err = [], []
    for s in scenes:
        both = s.valid[:, 1:] & s.valid[:, :-1]
        dx, dy = np.diff(s.x, axis=1), np.diff(s.y, axis=1)  # [A, T-1]
        disp = np.hypot(dx, dy)
        moving = both & (s.object_type == ObjectType.VEHICLE)[:, None] & (disp > 1.0 * STEP)
        diff = np.arctan2(dy, dx) - s.heading[:, 1:]
        errors.append(np.abs(np.arctan2(np.sin(diff), np.cos(diff)))[moving])
        speed_err.append(np.abs(disp / STEP - np.hypot(s.vx[:, 1:], s.vy[:, 1:]))[moving])
    errors, speed_err = np.concatenate(errors), np.concatenate(speed_err)
    assert len(errors) > 1000
    assert np.degrees(np.median(errors)) < 3.0
    assert np.percentile(speed_err, 99) < 0.05  # float32 rounding only: velocity is c[t]-c[t-1]


def test_vehicle_centres_inside_road_edges(scenes: list[ScenarioArrays]) -> None:
    inside = []
    for s in scenes:
        rows = s.object_type == ObjectType.VEHICLE
        pts = np.stack([s.x[rows][s.valid[rows]], s.y[rows][s.valid[rows]]], axis=1)
        inside.append(on_road(s, pts[::5]))
    inside = np.concatenate(inside)
    assert inside.mean() >= 0.99, inside.mean()


def test_pedestrians_on_sidewalks_or_crosswalks(scenes: list[ScenarioArrays]) -> None:
    """A pedestrian is off the drivable area (sidewalks and walking areas lie outside the road
    edges) or on a crosswalk (grown by 1 m for the body and the kerb ramps)."""
    ok = []
    for s in scenes:
        rows = s.object_type == ObjectType.PEDESTRIAN
        pts = np.stack([s.x[rows][s.valid[rows]], s.y[rows][s.valid[rows]]], axis=1)[::5]
        if len(pts):
            ok.append(~on_road(s, pts) | inside_polygons(s, MapKind.CROSSWALK, pts, 1.0))
    ok = np.concatenate(ok)
    assert len(ok) > 100
    assert ok.mean() >= 0.99, ok.mean()


def test_traffic_lights_change_over_time(scenes: list[ScenarioArrays]) -> None:
    stop = {SignalState.STOP, SignalState.ARROW_STOP}
    go = {SignalState.GO, SignalState.ARROW_GO}
    changing, seen = 0, set()
    for s in scenes:
        if not len(s.signal_lane_id):
            continue
        seen |= set(np.unique(s.signal_state).tolist())
        changing += int((s.signal_state[1:] != s.signal_state[:-1]).any(axis=0).sum())
        # Stop points sit at the start of their lane (the stop line).
        first = {int(i): s.polyline(m)[0] for m, i in enumerate(s.map_id)}
        for j, lane in enumerate(s.signal_lane_id):
            np.testing.assert_allclose(
                s.signal_stop_point[:, j],
                np.broadcast_to(first[int(lane)], s.signal_stop_point[:, j].shape),
            )
    assert seen & stop and seen & go
    assert changing > 0


def test_objects_entering_or_leaving_are_invalid_there(scenes: list[ScenarioArrays]) -> None:
    partial = 0
    for s in scenes:
        v = s.valid
        partial += int((v.any(axis=1) & ~v.all(axis=1)).sum())
        assert (s.x[~v] == 0).all() and (s.length[~v] == 0).all()
    assert partial > 0


def test_parked_cars_and_map_kinds_present(scenes: list[ScenarioArrays]) -> None:
    kinds = set()
    parked = 0
    for s in scenes:
        kinds |= set(np.unique(s.map_kind).tolist())
        speed = np.hypot(s.vx, s.vy).max(axis=1)
        still = s.valid.all(axis=1) & (speed == 0)
        parked += int((still & (s.object_type == ObjectType.VEHICLE)).sum())
        lanes = s.map_kind == MapKind.LANE
        assert (s.lane_speed_limit_mph[lanes] > 5).all()  # mph, not m/s: >= 8.33 m/s roads
    assert {MapKind.LANE, MapKind.ROAD_LINE, MapKind.ROAD_EDGE, MapKind.CROSSWALK} <= kinds
    assert parked > 0


def test_logged_vehicles_and_cyclists_score_on_road(scenes: list[ScenarioArrays]) -> None:
    """The WOSAC off-road metric (box corners against the road edges) must not fire on the
    logged futures of vehicles and cyclists: the road edges enclose everything they drive on.

    Pedestrians are left out of the evaluated set on purpose: they walk on sidewalks, which lie
    outside the road edges as in WOMD, so WOSAC scores them off-road (89 % of the evaluated
    pedestrians on 96 fresh scenes, and ``tracks_to_predict`` puts them first). The test
    above on sidewalks and crosswalks covers where they walk. The 2 % allowance is for rigid
    boxes on curved paths: SUMO moves the front bumper along the lane, so a long vehicle in a
    tight turn can swing a corner over the kerb (1 of 364 logged vehicles and cyclists on 96
    fresh scenes).
    """
    num_rollouts = 8
    offroad, total = 0.0, 0
    for s in scenes:
        keep = s.object_type[s.tracks_to_predict] != ObjectType.PEDESTRIAN
        road_users = dataclasses.replace(s, tracks_to_predict=s.tracks_to_predict[keep])
        metrics = score_scenario(
            road_users, logged_rollouts(s, num_rollouts), num_rollouts=num_rollouts
        )
        n = len(eval_agent_indices(road_users))
        offroad += metrics["simulated_offroad_rate"] * n
        total += n
    assert total >= 10
    assert offroad / total <= 0.02, (offroad, total)
