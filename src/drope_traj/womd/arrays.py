"""Scenario <-> numpy arrays at WOMD's native 10 Hz.

``ScenarioArrays`` is the one in-memory form of a scenario that every later stage reads, whether
the scenario came from a real WOMD TFRecord or from the SUMO generator. Variable-length lists
(polylines, lane connectivity) are stored CSR-style: a flat value array plus ``offsets`` of
length ``M + 1`` so that feature ``m`` owns ``values[offsets[m]:offsets[m + 1]]``.

Shapes: A objects, T timestamps (91), M map features, P map points, S signal-controlled lanes.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


def csr_offsets(lengths: Sequence[int] | np.ndarray) -> np.ndarray:
    """``[M + 1]`` int64 offsets of M rows of ``lengths``: row m is ``offsets[m]:offsets[m + 1]``.

    The one builder of the CSR layout below (polylines, lane connectivity) and of any other
    concatenation of variable-length rows.
    """
    offsets = np.zeros(len(lengths) + 1, dtype=np.int64)  # [M + 1]
    np.cumsum(lengths, out=offsets[1:])
    return offsets


class _ProtoEnum(enum.IntEnum):
    """An integer enum of a proto field, whose lower-case member names are the project's labels."""

    @property
    def label(self) -> str:
        """``ObjectType.VEHICLE.label == "vehicle"``."""
        return self.name.lower()

    @classmethod
    def label_of(cls, value: int) -> str:
        """The label of ``value``, or the number itself for a value outside the enum."""
        try:
            return cls(int(value)).label
        except ValueError:
            return str(value)


class ObjectType(_ProtoEnum):
    """``Track.ObjectType`` values."""

    UNSET = 0
    VEHICLE = 1
    PEDESTRIAN = 2
    CYCLIST = 3
    OTHER = 4


class MapKind(_ProtoEnum):
    """Which member of ``MapFeature.feature_data`` a feature holds (0 = none set)."""

    UNSET = 0
    LANE = 1
    ROAD_LINE = 2
    ROAD_EDGE = 3
    STOP_SIGN = 4
    CROSSWALK = 5
    SPEED_BUMP = 6
    DRIVEWAY = 7


class SignalState(_ProtoEnum):
    """``TrafficSignalLaneState.State`` values."""

    UNKNOWN = 0
    ARROW_STOP = 1
    ARROW_CAUTION = 2
    ARROW_GO = 3
    STOP = 4
    CAUTION = 5
    GO = 6
    FLASHING_STOP = 7
    FLASHING_CAUTION = 8


@dataclass
class ScenarioArrays:
    """All of a ``Scenario`` that the pipeline uses, as numpy arrays.

    Track states keep the raw proto values (heading is *not* wrapped: real WOMD data holds
    headings outside [-pi, pi); wrap where you use it). Invalid states keep whatever the proto
    held; only ``valid`` is authoritative.
    """

    scenario_id: str
    timestamps: np.ndarray  # [T] float64, seconds
    current_index: int  # 10 in WOMD
    sdc_index: int  # index into the object axis

    # --- tracks -------------------------------------------------------------------------------
    object_id: np.ndarray  # [A] int64, Track.id
    object_type: np.ndarray  # [A] int8, ObjectType
    x: np.ndarray  # [A, T] float64, box centre
    y: np.ndarray  # [A, T] float64
    z: np.ndarray  # [A, T] float64
    length: np.ndarray  # [A, T] float32
    width: np.ndarray  # [A, T] float32
    height: np.ndarray  # [A, T] float32
    heading: np.ndarray  # [A, T] float32, rad CCW from +x, raw (unwrapped)
    vx: np.ndarray  # [A, T] float32, world frame
    vy: np.ndarray  # [A, T] float32
    valid: np.ndarray  # [A, T] bool

    tracks_to_predict: np.ndarray  # [K] int64, indices into the object axis
    predict_difficulty: np.ndarray  # [K] int8
    objects_of_interest: np.ndarray  # [I] int64, Track ids (not indices)

    # --- static map (M features, CSR over points) ---------------------------------------------
    map_id: np.ndarray  # [M] int64, MapFeature.id
    map_kind: np.ndarray  # [M] int8, MapKind
    map_subtype: np.ndarray  # [M] int8: LaneType / RoadLineType / RoadEdgeType, else 0
    map_point_offsets: np.ndarray  # [M + 1] int64
    map_points: np.ndarray  # [P, 3] float64: polyline / polygon / stop-sign position (1 point)
    lane_speed_limit_mph: np.ndarray  # [M] float64, 0 for non-lanes
    lane_interpolating: np.ndarray  # [M] bool
    lane_entry_offsets: np.ndarray  # [M + 1] int64
    lane_entry: np.ndarray  # [E] int64, MapFeature ids
    lane_exit_offsets: np.ndarray  # [M + 1] int64
    lane_exit: np.ndarray  # [X] int64, MapFeature ids
    stop_sign_lane_offsets: np.ndarray  # [M + 1] int64
    stop_sign_lane: np.ndarray  # [L] int64, MapFeature ids of controlled lanes

    # --- dynamic map: per-step traffic-signal lane states, dense over S observed lanes --------
    signal_lane_id: np.ndarray  # [S] int64, MapFeature id of each controlled lane
    signal_present: np.ndarray  # [T, S] bool, lane listed at that step
    signal_state: np.ndarray  # [T, S] int8, SignalState (0 where absent)
    signal_stop_point: np.ndarray  # [T, S, 3] float64 (0 where absent)

    # Opaque extras that round-trip but are not used (e.g. lane neighbours/boundaries bytes).
    extras: dict = field(default_factory=dict)

    @property
    def num_objects(self) -> int:
        return int(self.object_id.shape[0])

    @property
    def num_steps(self) -> int:
        return int(self.timestamps.shape[0])

    def polyline(self, m: int) -> np.ndarray:
        """Points of map feature ``m``: ``[n, 3]``."""
        return self.map_points[self.map_point_offsets[m] : self.map_point_offsets[m + 1]]
