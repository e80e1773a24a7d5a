"""WOMD and Sim Agents protobuf classes built at runtime in a private descriptor pool.

The schema is a table transcribed from the field facts of Waymo's ``scenario.proto``,
``map.proto``, ``sim_agents_submission.proto`` and ``sim_agents_metrics.proto`` (package
``waymo.open_dataset``, same message names and field numbers, proto2). It is turned into a
``FileDescriptorProto`` and added to a **private** ``DescriptorPool``, which buys three things:

* only the ``protobuf`` runtime is needed (no protoc, no generated ``_pb2`` files), and the same
  code works on protobuf 3.20 through 7.x;
* the classes live beside Waymo's official package in one process (the default pool would raise
  "duplicate symbol");
* packed flags follow the official schema, so re-serialising a parsed file gives back its bytes.

``Scenario`` fields 12/13 (lidar and camera tokens) are declared as ``repeated bytes``: wire
compatible with the official message types and kept as opaque blobs.

Classes from this pool are not the official classes: exchange messages with the official
package as bytes (``SerializeToString`` / ``FromString``), not with ``CopyFrom``.

Usage::

    from drope_traj.womd.protos import Scenario
    scenario = Scenario.FromString(record_bytes)
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message

__all__ = [
    "FILE_NAME",
    "PACKAGE",
    "POOL",
    "message_class",
    # scenario.proto
    "Scenario",
    "Track",
    "ObjectState",
    "RequiredPrediction",
    "DynamicMapState",
    # map.proto
    "Map",
    "DynamicState",
    "TrafficSignalLaneState",
    "MapFeature",
    "MapPoint",
    "LaneCenter",
    "BoundarySegment",
    "LaneNeighbor",
    "RoadLine",
    "RoadEdge",
    "StopSign",
    "Crosswalk",
    "SpeedBump",
    "Driveway",
    # sim_agents_submission.proto
    "SimulatedTrajectory",
    "JointScene",
    "ScenarioRollouts",
    "SimAgentsChallengeSubmission",
    # sim_agents_metrics.proto
    "SimAgentMetrics",
    "SimAgentsBucketedMetrics",
    "SimAgentMetricsConfig",
]

PACKAGE = "waymo.open_dataset"
FILE_NAME = "drope_traj_private/womd.proto"

_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {
    "double": _F.TYPE_DOUBLE,
    "float": _F.TYPE_FLOAT,
    "int32": _F.TYPE_INT32,
    "int64": _F.TYPE_INT64,
    "bool": _F.TYPE_BOOL,
    "string": _F.TYPE_STRING,
    "bytes": _F.TYPE_BYTES,
}

# Field rows: (name, number, type, label, options). type is a scalar name, "msg:Name" or
# "enum:Outer.Enum" (names relative to the package). label: "opt" | "rep" | "oneof:<name>".
# options: "packed" and/or "default=<value>". Rows are in field-number order; the wire order
# of the official writer is ascending field number, which protobuf produces regardless.
_OPT, _REP = "opt", "rep"
_MESSAGES: dict[str, list[tuple]] = {
    # ---------------------------------------------------------------- scenario.proto
    "ObjectState": [
        ("center_x", 2, "double", _OPT),
        ("center_y", 3, "double", _OPT),
        ("center_z", 4, "double", _OPT),
        ("length", 5, "float", _OPT),
        ("width", 6, "float", _OPT),
        ("height", 7, "float", _OPT),
        ("heading", 8, "float", _OPT),
        ("velocity_x", 9, "float", _OPT),
        ("velocity_y", 10, "float", _OPT),
        ("valid", 11, "bool", _OPT),
    ],
    "Track": [
        ("id", 1, "int32", _OPT),
        ("object_type", 2, "enum:Track.ObjectType", _OPT),
        ("states", 3, "msg:ObjectState", _REP),
    ],
    "DynamicMapState": [
        ("lane_states", 1, "msg:TrafficSignalLaneState", _REP),
    ],
    "RequiredPrediction": [
        ("track_index", 1, "int32", _OPT),
        ("difficulty", 2, "enum:RequiredPrediction.DifficultyLevel", _OPT),
    ],
    "Scenario": [
        ("timestamps_seconds", 1, "double", _REP),
        ("tracks", 2, "msg:Track", _REP),
        ("objects_of_interest", 4, "int32", _REP),
        ("scenario_id", 5, "string", _OPT),
        ("sdc_track_index", 6, "int32", _OPT),
        ("dynamic_map_states", 7, "msg:DynamicMapState", _REP),
        ("map_features", 8, "msg:MapFeature", _REP),
        ("current_time_index", 10, "int32", _OPT),
        ("tracks_to_predict", 11, "msg:RequiredPrediction", _REP),
        # CompressedFrameLaserData / FrameCameraTokens, kept opaque (wire compatible).
        ("compressed_frame_laser_data", 12, "bytes", _REP),
        ("frame_camera_tokens", 13, "bytes", _REP),
    ],
    # ---------------------------------------------------------------- map.proto
    "Map": [
        ("map_features", 1, "msg:MapFeature", _REP),
        ("dynamic_states", 2, "msg:DynamicState", _REP),
    ],
    "DynamicState": [
        ("timestamp_seconds", 1, "double", _OPT),
        ("lane_states", 2, "msg:TrafficSignalLaneState", _REP),
    ],
    "TrafficSignalLaneState": [
        ("lane", 1, "int64", _OPT),
        ("state", 2, "enum:TrafficSignalLaneState.State", _OPT),
        ("stop_point", 3, "msg:MapPoint", _OPT),
    ],
    "MapFeature": [
        ("id", 1, "int64", _OPT),
        ("lane", 3, "msg:LaneCenter", "oneof:feature_data"),
        ("road_line", 4, "msg:RoadLine", "oneof:feature_data"),
        ("road_edge", 5, "msg:RoadEdge", "oneof:feature_data"),
        ("stop_sign", 7, "msg:StopSign", "oneof:feature_data"),
        ("crosswalk", 8, "msg:Crosswalk", "oneof:feature_data"),
        ("speed_bump", 9, "msg:SpeedBump", "oneof:feature_data"),
        ("driveway", 10, "msg:Driveway", "oneof:feature_data"),
    ],
    "MapPoint": [
        ("x", 1, "double", _OPT),
        ("y", 2, "double", _OPT),
        ("z", 3, "double", _OPT),
    ],
    "BoundarySegment": [
        ("lane_start_index", 1, "int32", _OPT),
        ("lane_end_index", 2, "int32", _OPT),
        ("boundary_feature_id", 3, "int64", _OPT),
        ("boundary_type", 4, "enum:RoadLine.RoadLineType", _OPT),
    ],
    "LaneNeighbor": [
        ("feature_id", 1, "int64", _OPT),
        ("self_start_index", 2, "int32", _OPT),
        ("self_end_index", 3, "int32", _OPT),
        ("neighbor_start_index", 4, "int32", _OPT),
        ("neighbor_end_index", 5, "int32", _OPT),
        ("boundaries", 6, "msg:BoundarySegment", _REP),
    ],
    "LaneCenter": [
        ("speed_limit_mph", 1, "double", _OPT),
        ("type", 2, "enum:LaneCenter.LaneType", _OPT),
        ("interpolating", 3, "bool", _OPT),
        ("polyline", 8, "msg:MapPoint", _REP),
        ("entry_lanes", 9, "int64", _REP, "packed"),
        ("exit_lanes", 10, "int64", _REP, "packed"),
        ("left_neighbors", 11, "msg:LaneNeighbor", _REP),
        ("right_neighbors", 12, "msg:LaneNeighbor", _REP),
        ("left_boundaries", 13, "msg:BoundarySegment", _REP),
        ("right_boundaries", 14, "msg:BoundarySegment", _REP),
    ],
    "RoadEdge": [
        ("type", 1, "enum:RoadEdge.RoadEdgeType", _OPT),
        ("polyline", 2, "msg:MapPoint", _REP),
    ],
    "RoadLine": [
        ("type", 1, "enum:RoadLine.RoadLineType", _OPT),
        ("polyline", 2, "msg:MapPoint", _REP),
    ],
    "StopSign": [
        ("lane", 1, "int64", _REP),  # unpacked in the official schema
        ("position", 2, "msg:MapPoint", _OPT),
    ],
    "Crosswalk": [("polygon", 1, "msg:MapPoint", _REP)],
    "SpeedBump": [("polygon", 1, "msg:MapPoint", _REP)],
    "Driveway": [("polygon", 1, "msg:MapPoint", _REP)],
    # ---------------------------------------------------------------- sim_agents_submission.proto
    "SimulatedTrajectory": [
        ("center_x", 2, "float", _REP, "packed"),
        ("center_y", 3, "float", _REP, "packed"),
        ("center_z", 4, "float", _REP, "packed"),
        ("heading", 5, "float", _REP, "packed"),
        ("object_id", 6, "int32", _OPT),
        ("width", 7, "float", _REP, "packed"),
        ("length", 8, "float", _REP, "packed"),
        ("height", 9, "float", _REP, "packed"),
        ("object_type", 10, "enum:Track.ObjectType", _OPT),
        ("valid", 11, "bool", _REP, "packed"),
    ],
    "JointScene": [
        ("simulated_trajectories", 1, "msg:SimulatedTrajectory", _REP),
    ],
    "ScenarioRollouts": [
        ("scenario_id", 1, "string", _OPT),
        ("joint_scenes", 2, "msg:JointScene", _REP),
    ],
    "SimAgentsChallengeSubmission": [
        ("scenario_rollouts", 1, "msg:ScenarioRollouts", _REP),
        ("submission_type", 2, "enum:SimAgentsChallengeSubmission.SubmissionType", _OPT),
        ("account_name", 3, "string", _OPT),
        ("unique_method_name", 4, "string", _OPT),
        ("authors", 5, "string", _REP),
        ("affiliation", 6, "string", _OPT),
        ("description", 7, "string", _OPT),
        ("method_link", 8, "string", _OPT),
        ("uses_lidar_data", 9, "bool", _OPT),
        ("uses_camera_data", 10, "bool", _OPT),
        ("uses_public_model_pretraining", 11, "bool", _OPT),
        ("num_model_parameters", 12, "string", _OPT),
        ("public_model_names", 13, "string", _REP),
        ("acknowledge_complies_with_closed_loop_requirement", 14, "bool", _OPT),
    ],
    # ---------------------------------------------------------------- sim_agents_metrics.proto
    "SimAgentMetrics": [
        ("scenario_id", 1, "string", _OPT),
        ("metametric", 2, "float", _OPT),
        ("average_displacement_error", 3, "float", _OPT),
        ("linear_speed_likelihood", 4, "float", _OPT),
        ("linear_acceleration_likelihood", 5, "float", _OPT),
        ("angular_speed_likelihood", 6, "float", _OPT),
        ("angular_acceleration_likelihood", 7, "float", _OPT),
        ("distance_to_nearest_object_likelihood", 8, "float", _OPT),
        ("collision_indication_likelihood", 9, "float", _OPT),
        ("time_to_collision_likelihood", 10, "float", _OPT),
        ("distance_to_road_edge_likelihood", 11, "float", _OPT),
        ("offroad_indication_likelihood", 12, "float", _OPT),
        ("min_average_displacement_error", 13, "float", _OPT),
        ("simulated_collision_rate", 14, "float", _OPT),
        ("simulated_offroad_rate", 15, "float", _OPT),
        ("traffic_light_violation_likelihood", 16, "float", _OPT),
        ("simulated_traffic_light_violation_rate", 17, "float", _OPT),
    ],
    "SimAgentsBucketedMetrics": [
        ("realism_meta_metric", 1, "float", _OPT),
        ("kinematic_metrics", 2, "float", _OPT),
        ("interactive_metrics", 5, "float", _OPT),
        ("map_based_metrics", 6, "float", _OPT),
        ("min_ade", 7, "float", _OPT),
        ("simulated_collision_rate", 8, "float", _OPT),
        ("simulated_offroad_rate", 9, "float", _OPT),
        ("simulated_traffic_light_violation_rate", 10, "float", _OPT),
    ],
    "SimAgentMetricsConfig": [
        ("linear_speed", 1, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
        ("linear_acceleration", 2, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
        ("angular_speed", 3, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
        ("angular_acceleration", 4, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
        ("distance_to_nearest_object", 5, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
        ("collision_indication", 6, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
        ("time_to_collision", 7, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
        ("distance_to_road_edge", 8, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
        ("offroad_indication", 9, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
        ("traffic_light_violation", 10, "msg:SimAgentMetricsConfig.FeatureConfig", _OPT),
    ],
    # Nested messages use dotted names; they are emitted inside their parent.
    "SimAgentMetricsConfig.FeatureConfig": [
        ("histogram", 1, "msg:SimAgentMetricsConfig.HistogramEstimate", "oneof:estimator"),
        ("kernel_density", 2, "msg:SimAgentMetricsConfig.KernelDensityEstimate", "oneof:estimator"),
        ("bernoulli", 3, "msg:SimAgentMetricsConfig.BernoulliEstimate", "oneof:estimator"),
        ("independent_timesteps", 4, "bool", _OPT),
        ("metametric_weight", 5, "float", _OPT),
        ("aggregate_objects", 6, "bool", _OPT),
    ],
    "SimAgentMetricsConfig.HistogramEstimate": [
        ("min_val", 1, "float", _OPT),
        ("max_val", 2, "float", _OPT),
        ("num_bins", 3, "int32", _OPT),
        ("additive_smoothing_pseudocount", 4, "float", _OPT, "default=0.001"),
    ],
    "SimAgentMetricsConfig.KernelDensityEstimate": [
        ("bandwidth", 1, "float", _OPT),
    ],
    "SimAgentMetricsConfig.BernoulliEstimate": [
        ("additive_smoothing_pseudocount", 4, "float", _OPT, "default=0.001"),
    ],
}

# Enums nested in messages: (message, enum name) -> [(value name, number)].
_ENUMS: dict[tuple[str, str], list[tuple[str, int]]] = {
    ("Track", "ObjectType"): [
        ("TYPE_UNSET", 0),
        ("TYPE_VEHICLE", 1),
        ("TYPE_PEDESTRIAN", 2),
        ("TYPE_CYCLIST", 3),
        ("TYPE_OTHER", 4),
    ],
    ("RequiredPrediction", "DifficultyLevel"): [("NONE", 0), ("LEVEL_1", 1), ("LEVEL_2", 2)],
    ("TrafficSignalLaneState", "State"): [
        ("LANE_STATE_UNKNOWN", 0),
        ("LANE_STATE_ARROW_STOP", 1),
        ("LANE_STATE_ARROW_CAUTION", 2),
        ("LANE_STATE_ARROW_GO", 3),
        ("LANE_STATE_STOP", 4),
        ("LANE_STATE_CAUTION", 5),
        ("LANE_STATE_GO", 6),
        ("LANE_STATE_FLASHING_STOP", 7),
        ("LANE_STATE_FLASHING_CAUTION", 8),
    ],
    ("LaneCenter", "LaneType"): [
        ("TYPE_UNDEFINED", 0),
        ("TYPE_FREEWAY", 1),
        ("TYPE_SURFACE_STREET", 2),
        ("TYPE_BIKE_LANE", 3),
    ],
    ("RoadEdge", "RoadEdgeType"): [
        ("TYPE_UNKNOWN", 0),
        ("TYPE_ROAD_EDGE_BOUNDARY", 1),
        ("TYPE_ROAD_EDGE_MEDIAN", 2),
    ],
    ("RoadLine", "RoadLineType"): [
        ("TYPE_UNKNOWN", 0),
        ("TYPE_BROKEN_SINGLE_WHITE", 1),
        ("TYPE_SOLID_SINGLE_WHITE", 2),
        ("TYPE_SOLID_DOUBLE_WHITE", 3),
        ("TYPE_BROKEN_SINGLE_YELLOW", 4),
        ("TYPE_BROKEN_DOUBLE_YELLOW", 5),
        ("TYPE_SOLID_SINGLE_YELLOW", 6),
        ("TYPE_SOLID_DOUBLE_YELLOW", 7),
        ("TYPE_PASSING_DOUBLE_YELLOW", 8),
    ],
    ("SimAgentsChallengeSubmission", "SubmissionType"): [
        ("UNKNOWN", 0),
        ("SIM_AGENTS_SUBMISSION", 1),
    ],
}

_RESERVED = {"Scenario": [(9, 10)], "ObjectState": [(1, 2)]}  # [start, end) numbers


def _add_field(msg: descriptor_pb2.DescriptorProto, row: tuple, oneofs: dict[str, int]) -> None:
    name, number, typ, label, *options = row
    fld = msg.field.add(name=name, number=number, json_name=_json_name(name))
    if label == _REP:
        fld.label = _F.LABEL_REPEATED
    else:
        fld.label = _F.LABEL_OPTIONAL
        if label.startswith("oneof:"):
            oneof = label.split(":", 1)[1]
            if oneof not in oneofs:
                oneofs[oneof] = len(msg.oneof_decl)
                msg.oneof_decl.add(name=oneof)
            fld.oneof_index = oneofs[oneof]
    if typ.startswith("msg:"):
        fld.type, fld.type_name = _F.TYPE_MESSAGE, f".{PACKAGE}.{typ[4:]}"
    elif typ.startswith("enum:"):
        fld.type, fld.type_name = _F.TYPE_ENUM, f".{PACKAGE}.{typ[5:]}"
    else:
        fld.type = _SCALARS[typ]
    for option in options:
        if option == "packed":
            fld.options.packed = True
        elif option.startswith("default="):
            fld.default_value = option.split("=", 1)[1]
        else:
            raise ValueError(f"unknown field option {option!r} on {msg.name}.{name}")


def _json_name(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(part.capitalize() for part in rest)


def _build_file() -> descriptor_pb2.FileDescriptorProto:
    """Turn the tables above into one proto2 file descriptor."""
    fdp = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto2")
    protos: dict[str, descriptor_pb2.DescriptorProto] = {}
    for full_name, rows in _MESSAGES.items():
        parent, _, short = full_name.rpartition(".")
        container = protos[parent].nested_type if parent else fdp.message_type
        msg = container.add(name=short)
        protos[full_name] = msg
        for (owner, enum_name), values in _ENUMS.items():
            if owner == full_name:
                enum = msg.enum_type.add(name=enum_name)
                for value_name, number in values:
                    enum.value.add(name=value_name, number=number)
        for start, end in _RESERVED.get(full_name, []):
            msg.reserved_range.add(start=start, end=end)
        oneofs: dict[str, int] = {}
        for row in rows:
            _add_field(msg, row, oneofs)
    return fdp


def _get_class(pool: descriptor_pool.DescriptorPool, full_name: str) -> type[Message]:
    descriptor = pool.FindMessageTypeByName(full_name)
    if hasattr(message_factory, "GetMessageClass"):  # protobuf >= 4.21
        return message_factory.GetMessageClass(descriptor)
    return message_factory.MessageFactory(pool).GetPrototype(descriptor)  # protobuf 3.20


POOL = descriptor_pool.DescriptorPool()
POOL.Add(_build_file())


def message_class(name: str) -> type[Message]:
    """The class of message ``name``, e.g. ``"SimAgentMetricsConfig.FeatureConfig"``."""
    return _get_class(POOL, f"{PACKAGE}.{name}")


Scenario = message_class("Scenario")
Track = message_class("Track")
ObjectState = message_class("ObjectState")
RequiredPrediction = message_class("RequiredPrediction")
DynamicMapState = message_class("DynamicMapState")
Map = message_class("Map")
DynamicState = message_class("DynamicState")
TrafficSignalLaneState = message_class("TrafficSignalLaneState")
MapFeature = message_class("MapFeature")
MapPoint = message_class("MapPoint")
LaneCenter = message_class("LaneCenter")
BoundarySegment = message_class("BoundarySegment")
LaneNeighbor = message_class("LaneNeighbor")
RoadLine = message_class("RoadLine")
RoadEdge = message_class("RoadEdge")
StopSign = message_class("StopSign")
Crosswalk = message_class("Crosswalk")
SpeedBump = message_class("SpeedBump")
Driveway = message_class("Driveway")
SimulatedTrajectory = message_class("SimulatedTrajectory")
JointScene = message_class("JointScene")
ScenarioRollouts = message_class("ScenarioRollouts")
SimAgentsChallengeSubmission = message_class("SimAgentsChallengeSubmission")
SimAgentMetrics = message_class("SimAgentMetrics")
SimAgentsBucketedMetrics = message_class("SimAgentsBucketedMetrics")
SimAgentMetricsConfig = message_class("SimAgentMetricsConfig")
