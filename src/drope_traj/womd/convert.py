"""``Scenario`` protos <-> :class:`~drope_traj.womd.arrays.ScenarioArrays`, and file loading.

Both directions are lossless for every field ``ScenarioArrays`` holds, so scenarios we generate
(SUMO) go through ``arrays_to_scenario`` -> TFRecord -> the very reader real WOMD data uses.

Speed: attribute access on protobuf messages is the cost (~0.15 us per field). Track states
and map points, 90% of a scenario, are therefore decoded with numpy straight from each track's /
feature's serialised bytes when they have WOMD's fixed-size wire layout
(:mod:`drope_traj.womd.wire`: every row's tag bytes are checked; anything else falls back to
attribute access here, with identical results). The other repeated structures are read in one
pass into flat lists and converted with one ``np.array`` call. Python loops run over tracks (A),
map features (M) and, for a byte scan, states; never over fields. About 10 ms per WOMD scenario
instead of ~40 ms with attribute access alone.

Lossless extras (kept in ``ScenarioArrays.extras`` as plain numpy arrays, so safe to store):

* ``lane_topology_bytes`` / ``lane_topology_offsets`` (``[B] uint8`` / ``[M + 1] int64``): per
  feature, a serialised ``LaneCenter`` holding only its neighbours and boundaries (fields 11-14);
  empty for non-lanes.
* ``scenario_sensor_bytes`` (``[B] uint8``): a serialised ``Scenario`` with only fields 12/13
  (lidar, camera tokens), present only when the input had them.

Wire presence: ``arrays_to_scenario`` writes every field of a state, except for an invalid state
whose fields other than ``center_z`` are all zero, which gets only its non-zero fields. That is the
pattern of real WOMD files (most invalid states carry only ``center_z``; the rest a full box),
so the real sample survives proto -> arrays -> proto byte for byte.
"""

from __future__ import annotations

import glob as globlib
import logging
import os
from collections.abc import Iterable, Iterator
from operator import attrgetter
from pathlib import Path
from typing import NamedTuple

import numpy as np
from google.protobuf.message import DecodeError, Message

from drope_traj.core.rows import index_in_row
from drope_traj.womd import protos, wire
from drope_traj.womd.arrays import MapKind, ScenarioArrays, csr_offsets
from drope_traj.womd.tfrecord import ReadStats, TFRecordError, iter_records_with_offsets

log = logging.getLogger(__name__)

__all__ = [
    "LocatedScenario",
    "arrays_to_scenario",
    "expand_paths",
    "iter_located_scenarios",
    "load_scenarios",
    "read_scenario_protos",
    "scenario_to_arrays",
]

PathsLike = str | os.PathLike | Iterable[str | os.PathLike]

# MapFeature oneof member <-> MapKind, and which sub-field holds the points.
_KIND_OF_MEMBER = {
    "lane": MapKind.LANE,
    "road_line": MapKind.ROAD_LINE,
    "road_edge": MapKind.ROAD_EDGE,
    "stop_sign": MapKind.STOP_SIGN,
    "crosswalk": MapKind.CROSSWALK,
    "speed_bump": MapKind.SPEED_BUMP,
    "driveway": MapKind.DRIVEWAY,
}
_MEMBER_OF_KIND = {kind: member for member, kind in _KIND_OF_MEMBER.items()}
_POINTS_FIELD = {
    MapKind.LANE: "polyline",
    MapKind.ROAD_LINE: "polyline",
    MapKind.ROAD_EDGE: "polyline",
    MapKind.CROSSWALK: "polygon",
    MapKind.SPEED_BUMP: "polygon",
    MapKind.DRIVEWAY: "polygon",
}
_STATE_FIELDS = (
    "center_x",
    "center_y",
    "center_z",
    "length",
    "width",
    "height",
    "heading",
    "velocity_x",
    "velocity_y",
)
_LANE_TOPOLOGY_FIELDS = ("left_neighbors", "right_neighbors", "left_boundaries", "right_boundaries")


# ------------------------------------------------------------------------------------------------
# Scenario -> arrays
# ------------------------------------------------------------------------------------------------


def _tracks_to_arrays(scenario: Message, num_steps: int) -> dict[str, np.ndarray]:
    tracks = scenario.tracks
    for a, track in enumerate(tracks):
        if len(track.states) != num_steps:
            raise ValueError(
                f"scenario {scenario.scenario_id!r}: track {a} (id {track.id}) has "
                f"{len(track.states)} states, expected {num_steps} (one per timestamp)"
            )
    num_objects = len(tracks)
    table = _state_table(tracks).reshape(num_objects, num_steps, 10)  # [A, T, 10]
    f32 = table[..., 3:9].astype(np.float32)  # [A, T, 6]; exact: the proto values are float32
    return {
        "object_id": np.fromiter((t.id for t in tracks), np.int64, num_objects),
        "object_type": np.fromiter((t.object_type for t in tracks), np.int8, num_objects),
        "x": table[..., 0].copy(),
        "y": table[..., 1].copy(),
        "z": table[..., 2].copy(),
        "length": f32[..., 0].copy(),
        "width": f32[..., 1].copy(),
        "height": f32[..., 2].copy(),
        "heading": f32[..., 3].copy(),
        "vx": f32[..., 4].copy(),
        "vy": f32[..., 5].copy(),
        "valid": table[..., 9] != 0.0,
    }


# --- wire-level fast paths (drope_traj.womd.wire) with attribute access for the other layouts --

_STATE_GETTER = attrgetter(*_STATE_FIELDS, "valid")
_XYZ = attrgetter("x", "y", "z")


def _state_table(tracks) -> np.ndarray:
    """All states as ``[A * T, 10]`` float64 (x, y, z, l, w, h, heading, vx, vy, valid)."""
    table, decoded = wire.decode_states(tracks)
    rest = np.flatnonzero(~decoded)
    if rest.size:
        states = [s for track in tracks for s in track.states]
        table[rest] = [_STATE_GETTER(states[i]) for i in rest.tolist()]
    return table


def _map_points(
    offsets: np.ndarray,
    owners: list[tuple[int, int, Message]],
    singles: list[tuple[int, tuple[float, float, float]]],
) -> np.ndarray:
    """All map points ``[P, 3]`` in feature order (polylines/polygons, stop-sign positions)."""
    points = np.zeros((int(offsets[-1]), 3), dtype=np.float64)  # [P, 3]
    for m, xyz in singles:
        points[offsets[m]] = xyz
    if not owners:
        return points
    feature = np.array([m for m, _, _ in owners], dtype=np.int64)  # [F]
    counts = offsets[feature + 1] - offsets[feature]  # [F]
    within = index_in_row(counts)
    target = np.repeat(offsets[feature], counts) + within  # [Q] rows of ``points``
    decoded = _points_wire(owners, counts, within)
    if decoded is None:
        decoded = np.array(
            [_XYZ(p) for _, k, data in owners for p in getattr(data, _POINTS_FIELD[k])],
            dtype=np.float64,
        ).reshape(-1, 3)
    points[target] = decoded
    return points


def _points_wire(
    owners: list[tuple[int, int, Message]], counts: np.ndarray, within: np.ndarray
) -> np.ndarray | None:
    """``(feature, kind, member)`` owners' points from their bytes, None for other layouts."""
    return wire.decode_points([(k, data) for _, k, data in owners], counts, within)


def _map_to_arrays(features) -> dict[str, np.ndarray]:
    num = len(features)
    kind = np.zeros(num, dtype=np.int8)
    subtype = np.zeros(num, dtype=np.int8)
    speed = np.zeros(num, dtype=np.float64)
    interp = np.zeros(num, dtype=bool)
    point_owners: list[tuple[int, int, Message]] = []  # (feature, kind, data) with points
    single_points: list[tuple[int, tuple[float, float, float]]] = []  # stop-sign positions
    n_points, n_entry, n_exit, n_stop = [0] * num, [0] * num, [0] * num, [0] * num
    entry: list[int] = []
    exit_: list[int] = []
    stop_lanes: list[int] = []
    topo: list[bytes] = [b""] * num
    for m, feature in enumerate(features):
        member = feature.WhichOneof("feature_data")
        if member is None:
            continue
        k = _KIND_OF_MEMBER[member]
        kind[m] = k
        data = getattr(feature, member)
        if k == MapKind.STOP_SIGN:
            stop_lanes.extend(data.lane)
            n_stop[m] = len(data.lane)
            if data.HasField("position"):
                single_points.append((m, _XYZ(data.position)))
                n_points[m] = 1
            continue
        n_points[m] = len(getattr(data, _POINTS_FIELD[k]))
        if n_points[m]:
            point_owners.append((m, k, data))
        if k in (MapKind.ROAD_LINE, MapKind.ROAD_EDGE):
            subtype[m] = data.type
        elif k == MapKind.LANE:
            subtype[m] = data.type
            speed[m] = data.speed_limit_mph
            interp[m] = data.interpolating
            entry.extend(data.entry_lanes)
            exit_.extend(data.exit_lanes)
            n_entry[m], n_exit[m] = len(data.entry_lanes), len(data.exit_lanes)
            topo[m] = _lane_topology_bytes(data)
    offsets = csr_offsets(n_points)
    return {
        "map_id": np.fromiter((f.id for f in features), np.int64, num),
        "map_kind": kind,
        "map_subtype": subtype,
        "map_point_offsets": offsets,
        "map_points": _map_points(offsets, point_owners, single_points),  # [P, 3]
        "lane_speed_limit_mph": speed,
        "lane_interpolating": interp,
        "lane_entry_offsets": csr_offsets(n_entry),
        "lane_entry": np.array(entry, dtype=np.int64),
        "lane_exit_offsets": csr_offsets(n_exit),
        "lane_exit": np.array(exit_, dtype=np.int64),
        "stop_sign_lane_offsets": csr_offsets(n_stop),
        "stop_sign_lane": np.array(stop_lanes, dtype=np.int64),
        "_topology": topo,  # turned into extras by the caller
    }


def _lane_topology_bytes(lane: Message) -> bytes:
    if not any(len(getattr(lane, name)) for name in _LANE_TOPOLOGY_FIELDS):
        return b""
    topo = protos.LaneCenter()
    for name in _LANE_TOPOLOGY_FIELDS:
        getattr(topo, name).extend(getattr(lane, name))
    return topo.SerializeToString()


def _signals_to_arrays(dynamic_states, num_steps: int, scenario_id: str) -> dict[str, np.ndarray]:
    if len(dynamic_states) > num_steps:
        raise ValueError(
            f"scenario {scenario_id!r}: {len(dynamic_states)} dynamic_map_states for "
            f"{num_steps} timestamps"
        )
    keys = [
        (t, ls.lane, ls.state) for t, dms in enumerate(dynamic_states) for ls in dms.lane_states
    ]
    points = [
        (ls.stop_point.x, ls.stop_point.y, ls.stop_point.z)
        for dms in dynamic_states
        for ls in dms.lane_states
    ]
    key_table = np.array(keys, dtype=np.int64).reshape(-1, 3)  # [R, 3]: step, lane id, state
    stop_table = np.array(points, dtype=np.float64).reshape(-1, 3)  # [R, 3]
    lane_ids = key_table[:, 1]
    unique, first = np.unique(lane_ids, return_index=True)
    rank = np.argsort(np.argsort(first))  # rank of each unique id by first appearance
    lane_order = unique[np.argsort(first)]  # [S]
    column = rank[np.searchsorted(unique, lane_ids)]  # [R]
    step = key_table[:, 0]
    num_lanes = lane_order.shape[0]
    present = np.zeros((num_steps, num_lanes), dtype=bool)
    state = np.zeros((num_steps, num_lanes), dtype=np.int8)
    stop = np.zeros((num_steps, num_lanes, 3), dtype=np.float64)
    present[step, column] = True
    state[step, column] = key_table[:, 2].astype(np.int8)
    stop[step, column] = stop_table
    return {
        "signal_lane_id": lane_order,
        "signal_present": present,
        "signal_state": state,
        "signal_stop_point": stop,
    }


def _pack_bytes(blobs: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    offsets = csr_offsets([len(b) for b in blobs])
    return np.frombuffer(b"".join(blobs), dtype=np.uint8).copy(), offsets


def scenario_to_arrays(scenario: Message) -> ScenarioArrays:
    """Convert a ``Scenario`` message (from :mod:`drope_traj.womd.protos`) to numpy arrays.

    Args:
        scenario: a parsed ``waymo.open_dataset.Scenario``.

    Returns:
        The scenario as :class:`ScenarioArrays` (raw values: headings unwrapped, invalid states
        kept as stored).

    Raises:
        ValueError: if a track's state count differs from the number of timestamps, or there are
            more dynamic map states than timestamps.
    """
    num_steps = len(scenario.timestamps_seconds)
    tracks = _tracks_to_arrays(scenario, num_steps)
    map_arrays = _map_to_arrays(scenario.map_features)
    topo_bytes, topo_offsets = _pack_bytes(map_arrays.pop("_topology"))
    extras: dict = {"lane_topology_bytes": topo_bytes, "lane_topology_offsets": topo_offsets}
    if len(scenario.compressed_frame_laser_data) or len(scenario.frame_camera_tokens):
        sensors = protos.Scenario(
            compressed_frame_laser_data=list(scenario.compressed_frame_laser_data),
            frame_camera_tokens=list(scenario.frame_camera_tokens),
        )
        extras["scenario_sensor_bytes"] = np.frombuffer(
            sensors.SerializeToString(), dtype=np.uint8
        ).copy()
    predict = scenario.tracks_to_predict
    return ScenarioArrays(
        scenario_id=scenario.scenario_id,
        timestamps=np.array(scenario.timestamps_seconds, dtype=np.float64),
        current_index=int(scenario.current_time_index),
        sdc_index=int(scenario.sdc_track_index),
        tracks_to_predict=np.fromiter((p.track_index for p in predict), np.int64, len(predict)),
        predict_difficulty=np.fromiter((p.difficulty for p in predict), np.int8, len(predict)),
        objects_of_interest=np.array(scenario.objects_of_interest, dtype=np.int64),
        **tracks,
        **map_arrays,
        **_signals_to_arrays(scenario.dynamic_map_states, num_steps, scenario.scenario_id),
        extras=extras,
    )


# ------------------------------------------------------------------------------------------------
# arrays -> Scenario
# ------------------------------------------------------------------------------------------------


def _states(arrays: ScenarioArrays, a: int, columns: list[list]) -> list[Message]:
    """ObjectStates of object ``a``; ``columns`` are per-field ``[A][T]`` Python lists."""
    out = []
    for t, valid in enumerate(columns[-1][a]):
        values = {name: col[a][t] for name, col in zip(_STATE_FIELDS, columns[:-1], strict=True)}
        if not valid and not any(v for n, v in values.items() if n != "center_z"):
            # Mirror WOMD: an empty invalid state carries only center_z (when non-zero).
            values = {n: v for n, v in values.items() if v != 0.0}
        out.append(protos.ObjectState(valid=valid, **values))
    return out


def _tracks_from_arrays(arrays: ScenarioArrays) -> list[Message]:
    columns = [
        arrays.x.tolist(),
        arrays.y.tolist(),
        arrays.z.tolist(),
        arrays.length.tolist(),
        arrays.width.tolist(),
        arrays.height.tolist(),
        arrays.heading.tolist(),
        arrays.vx.tolist(),
        arrays.vy.tolist(),
        arrays.valid.tolist(),
    ]
    ids, types = arrays.object_id.tolist(), arrays.object_type.tolist()
    return [
        protos.Track(id=ids[a], object_type=types[a], states=_states(arrays, a, columns))
        for a in range(arrays.num_objects)
    ]


def _points(values: list[list[float]]) -> list[Message]:
    return [protos.MapPoint(x=x, y=y, z=z) for x, y, z in values]


def _features_from_arrays(arrays: ScenarioArrays) -> list[Message]:
    pts = arrays.map_points.tolist()
    p_off = arrays.map_point_offsets.tolist()
    entry, e_off = arrays.lane_entry.tolist(), arrays.lane_entry_offsets.tolist()
    exit_, x_off = arrays.lane_exit.tolist(), arrays.lane_exit_offsets.tolist()
    stop, s_off = arrays.stop_sign_lane.tolist(), arrays.stop_sign_lane_offsets.tolist()
    topo = arrays.extras.get("lane_topology_bytes")
    t_off = arrays.extras.get("lane_topology_offsets")
    topo_bytes = topo.tobytes() if topo is not None else b""
    features = []
    for m, (fid, kind) in enumerate(
        zip(arrays.map_id.tolist(), arrays.map_kind.tolist(), strict=True)
    ):
        feature = protos.MapFeature(id=fid)
        points = pts[p_off[m] : p_off[m + 1]]
        if kind == MapKind.LANE:
            lane = feature.lane
            lane.speed_limit_mph = float(arrays.lane_speed_limit_mph[m])
            lane.type = int(arrays.map_subtype[m])
            if arrays.lane_interpolating[m]:
                lane.interpolating = True
            lane.polyline.extend(_points(points))
            lane.entry_lanes.extend(entry[e_off[m] : e_off[m + 1]])
            lane.exit_lanes.extend(exit_[x_off[m] : x_off[m + 1]])
            if t_off is not None and t_off[m + 1] > t_off[m]:
                lane.MergeFromString(topo_bytes[t_off[m] : t_off[m + 1]])
        elif kind in (MapKind.ROAD_LINE, MapKind.ROAD_EDGE):
            data = getattr(feature, _MEMBER_OF_KIND[kind])
            data.type = int(arrays.map_subtype[m])
            data.polyline.extend(_points(points))
        elif kind == MapKind.STOP_SIGN:
            sign = feature.stop_sign
            sign.SetInParent()
            sign.lane.extend(stop[s_off[m] : s_off[m + 1]])
            if points:
                sign.position.CopyFrom(_points(points)[0])
        elif kind in (MapKind.CROSSWALK, MapKind.SPEED_BUMP, MapKind.DRIVEWAY):
            data = getattr(feature, _MEMBER_OF_KIND[kind])
            data.SetInParent()
            data.polygon.extend(_points(points))
        elif kind != MapKind.UNSET:
            raise ValueError(
                f"scenario {arrays.scenario_id!r}: map feature {m} has unknown kind {kind}"
            )
        features.append(feature)
    return features


def _dynamic_from_arrays(arrays: ScenarioArrays) -> list[Message]:
    lane_ids = arrays.signal_lane_id.tolist()
    present = arrays.signal_present.tolist()
    state = arrays.signal_state.tolist()
    stop = arrays.signal_stop_point.tolist()
    return [
        protos.DynamicMapState(
            lane_states=[
                protos.TrafficSignalLaneState(
                    lane=lane_ids[s],
                    state=state[t][s],
                    stop_point=protos.MapPoint(x=stop[t][s][0], y=stop[t][s][1], z=stop[t][s][2]),
                )
                for s in range(len(lane_ids))
                if present[t][s]
            ]
        )
        for t in range(arrays.num_steps)
    ]


def arrays_to_scenario(arrays: ScenarioArrays) -> Message:
    """Build a ``Scenario`` message from :class:`ScenarioArrays` (inverse of
    :func:`scenario_to_arrays`).

    Args:
        arrays: the scenario; ``extras`` with lane topology / sensor bytes are written back when
            present.

    Returns:
        A ``waymo.open_dataset.Scenario`` from :mod:`drope_traj.womd.protos`.
    """
    scenario = protos.Scenario(
        timestamps_seconds=arrays.timestamps.tolist(),
        tracks=_tracks_from_arrays(arrays),
        objects_of_interest=arrays.objects_of_interest.tolist(),
        scenario_id=arrays.scenario_id,
        sdc_track_index=int(arrays.sdc_index),
        dynamic_map_states=_dynamic_from_arrays(arrays),
        map_features=_features_from_arrays(arrays),
        current_time_index=int(arrays.current_index),
        tracks_to_predict=[
            protos.RequiredPrediction(track_index=i, difficulty=d)
            for i, d in zip(
                arrays.tracks_to_predict.tolist(), arrays.predict_difficulty.tolist(), strict=True
            )
        ],
    )
    sensors = arrays.extras.get("scenario_sensor_bytes")
    if sensors is not None and len(sensors):
        scenario.MergeFromString(sensors.tobytes())
    return scenario


# ------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------


class LocatedScenario(NamedTuple):
    """A parsed scenario and where it came from."""

    path: str
    record_index: int
    offset: int
    scenario: Message


def expand_paths(paths_or_glob: PathsLike) -> list[Path]:
    """Expand a path, a glob pattern, or an iterable of them into a list of files.

    Globs are sorted so shard order is deterministic.

    Raises:
        FileNotFoundError: if a pattern matches nothing or a plain path does not exist.
    """
    items = [paths_or_glob] if isinstance(paths_or_glob, (str, os.PathLike)) else paths_or_glob
    out: list[Path] = []
    for item in items:
        text = os.fspath(item)
        if globlib.has_magic(text):
            matches = sorted(globlib.glob(text))
            if not matches:
                raise FileNotFoundError(f"no file matches {text!r}")
            out.extend(Path(m) for m in matches)
        elif os.path.exists(text):
            out.append(Path(text))
        else:
            raise FileNotFoundError(f"no such file: {text!r}")
    return out


def iter_located_scenarios(
    paths_or_glob: PathsLike, *, skip_corrupt: bool = False, stats: ReadStats | None = None
) -> Iterator[LocatedScenario]:
    """Stream parsed scenarios with their file, record index and offset.

    A record whose CRCs are fine but whose payload is not a valid ``Scenario`` counts as damage
    too: it raises :class:`TFRecordError` or, with ``skip_corrupt``, is skipped and counted.
    """
    stats = stats if stats is not None else ReadStats()
    for path in expand_paths(paths_or_glob):
        name = str(path)
        for index, offset, payload in iter_records_with_offsets(
            path, skip_corrupt=skip_corrupt, stats=stats
        ):
            try:
                scenario = protos.Scenario.FromString(payload)
            except DecodeError as exc:
                err = TFRecordError(name, index, offset, f"payload is not a valid Scenario: {exc}")
                _skip_or_raise(err, exc, skip_corrupt, stats)
                continue
            yield LocatedScenario(name, index, offset, scenario)


def read_scenario_protos(
    paths_or_glob: PathsLike, *, skip_corrupt: bool = False, stats: ReadStats | None = None
) -> Iterator[Message]:
    """Stream ``Scenario`` messages from TFRecord files (paths, globs, or a list of them)."""
    for located in iter_located_scenarios(paths_or_glob, skip_corrupt=skip_corrupt, stats=stats):
        yield located.scenario


def load_scenarios(
    paths_or_glob: PathsLike, *, skip_corrupt: bool = False, stats: ReadStats | None = None
) -> Iterator[ScenarioArrays]:
    """Stream :class:`ScenarioArrays` from WOMD (or our own) ``Scenario`` TFRecord files.

    A record that parses but cannot be converted (e.g. a track whose state count differs from
    the number of timestamps) raises :class:`TFRecordError` naming its location, or is skipped
    and counted under ``skip_corrupt``.
    """
    stats = stats if stats is not None else ReadStats()
    for path, index, offset, scenario in iter_located_scenarios(
        paths_or_glob, skip_corrupt=skip_corrupt, stats=stats
    ):
        try:
            arrays = scenario_to_arrays(scenario)
        except ValueError as exc:
            err = TFRecordError(path, index, offset, f"payload is not a usable Scenario: {exc}")
            _skip_or_raise(err, exc, skip_corrupt, stats)
            continue
        yield arrays


def _skip_or_raise(
    err: TFRecordError, cause: Exception, skip_corrupt: bool, stats: ReadStats
) -> None:
    """Raise ``err`` (from ``cause``) unless ``skip_corrupt``; then count the record as skipped."""
    if not skip_corrupt:
        raise err from cause
    _count_skip(stats, err)


def _count_skip(stats: ReadStats, err: TFRecordError) -> None:
    """Re-classify a record the framing layer counted as good into a skipped one."""
    stats.records -= 1
    stats.skipped += 1
    stats.errors.append(str(err))
    log.warning("skipping record: %s", err)
