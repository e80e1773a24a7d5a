"""One ``ScenarioArrays`` (10 Hz) -> one model-ready scene (2 Hz numpy arrays, unpadded).

What a scene holds, field by field, is ``SCENE_FIELDS``; ``collate.collate_scenes`` pads a list of
scenes into a ``SceneBatch`` with the same names. The choices, in short:

* Time: WOMD indices 0, 5, ..., 90 (T = 19), current = step 2 (WOMD index 10).
* Frame: positions relative to ``origin`` = the sdc's position at the current step; no
  rotation, headings wrapped to [-pi, pi). Tokens never see absolute pose: agent features are
  type, size, speed, velocity in the agent's own frame and the previous action; map tokens carry
  their points in the segment's own frame. Pose (``agent_pos``/``agent_heading``,
  ``map_pos``/``map_heading``) is kept separately for the rotary encodings.
* Agents (WOSAC rules, wosac-metrics.md §1.2): sim agents = valid at the current step, eval
  agents = sdc + ``tracks_to_predict``. Both are always kept; other objects are context agents
  only if seen at a history 2 Hz step, and the ``max_agents`` cap keeps those nearest to the sdc
  over the history (objects seen only in the future are never kept: no leak of the future). If
  the sim agents alone exceed the cap the scene keeps them all (the cap is exceeded, counted in
  ``num_sim_over_cap`` and logged) because a submission must contain every one.
* Map: every polyline is cut into pieces of at most ``segment_length`` metres (polygons are
  closed first), resampled to ``points_per_token`` points; pose = midpoint and the direction of
  the polyline edge at the midpoint (midpoint to next point); stop signs are one point with
  heading 0. The ``max_map_tokens`` nearest to the kept agents' history/current positions are
  kept (future positions are not used, so the selection leaks nothing), in map order.
* Traffic lights: for lane tokens, the raw signal state at each 2 Hz step (0 = unknown/absent).
* Labels: closed-loop ``infer_actions`` with a reset at the current step, so that a rollout
  from the logged current state replays the future labels exactly.
* Tokens (the network's agent inputs ``agent_pos`` / ``agent_heading`` / ``agent_speed`` /
  ``agent_vel_local``) are the labeller's reconstruction, not the log: the state each label acts
  on, as in rollout, where the token is the integrated state (SMART, Trajeglish and CAT-K feed
  their networks the trajectory rebuilt from its tokens for the same reason). Stepping token t
  with label t gives token t + 1 wherever the chain does not restart from the log (first
  appearance, after a gap, and the current step). The velocity is ``(speed, 0)``: the kinematic
  model has no side slip. The logged 2 Hz states stay as ``agent_log_pos`` / ``_heading`` /
  ``_speed`` for targets, minADE and the lane-offset metric.
* Log payload (``log_*`` members, ``log_payload``): the 10 Hz logged scenario that closed-loop
  scoring reads, in the scenario frame; ``scenario_from_log`` rebuilds a ``ScenarioArrays`` from
  it, so evaluation needs no raw TFRecord (see ``schema``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import torch

from drope_traj.core.errors import DataError
from drope_traj.core.layout import (
    TOKEN_CURRENT_STEP,
    TOKEN_NUM_STEPS,
    TOKEN_STRIDE,
    WOMD_CURRENT_INDEX,
)
from drope_traj.core.rows import arc_length
from drope_traj.data.schema import SCHEMA
from drope_traj.kinematics import (
    DEFAULT_HEADING_WEIGHT,
    DEFAULT_SPEED_WEIGHT,
    ActionSpace,
    infer_actions,
)
from drope_traj.womd.arrays import MapKind, ScenarioArrays

log = logging.getLogger(__name__)

#: Per-scene members written to shards: name -> (dtype stored, shape with symbols); derived from
#: ``schema.SCHEMA``, which declares them (with groups and finiteness rules) once.
SCENE_FIELDS: dict[str, tuple[str, str]] = {name: (m.dtype, m.shape) for name, m in SCHEMA.items()}

_POLYGONS = (MapKind.CROSSWALK, MapKind.SPEED_BUMP, MapKind.DRIVEWAY)


@dataclass(frozen=True)
class SceneConfig:
    """Preprocessing settings (``conf/preprocess.yaml: scene``).

    Attributes:
        max_agents: cap on agents per scene (sim and eval agents are never dropped).
        max_map_tokens: cap on map tokens per scene (paper: 1024).
        segment_length: longest map segment, metres (paper: 25).
        points_per_token: points each segment is resampled to.
        heading_weight: ``infer_actions`` heading-error weight, m^2/rad^2.
        speed_weight: ``infer_actions`` speed-error weight, m^2/(m/s)^2.
    """

    max_agents: int = 128
    max_map_tokens: int = 1024
    segment_length: float = 25.0
    points_per_token: int = 11
    heading_weight: float = DEFAULT_HEADING_WEIGHT
    speed_weight: float = DEFAULT_SPEED_WEIGHT

    def __post_init__(self) -> None:
        if self.max_agents < 1 or self.max_map_tokens < 1 or self.points_per_token < 2:
            raise ValueError(
                "SceneConfig needs max_agents, max_map_tokens >= 1 and "
                f"points_per_token >= 2: {self}"
            )
        if self.segment_length <= 0:
            raise ValueError(f"SceneConfig.segment_length must be > 0, got {self.segment_length}")


class SceneError(DataError, ValueError):
    """A scenario that cannot become a scene (the reason is the message)."""


def two_hz_indices(num_steps: int, current_index: int) -> np.ndarray:
    """WOMD indices of the 2 Hz grid; raises ``SceneError`` unless it matches ``SceneBatch``."""
    last = WOMD_CURRENT_INDEX + TOKEN_STRIDE * (TOKEN_NUM_STEPS - TOKEN_CURRENT_STEP - 1)  # 90
    if current_index != WOMD_CURRENT_INDEX or num_steps < last + 1:
        raise SceneError(
            f"expected >= {last + 1} steps with current index {WOMD_CURRENT_INDEX}, "
            f"got {num_steps} steps, current {current_index}"
        )
    return np.arange(0, TOKEN_STRIDE * TOKEN_NUM_STEPS, TOKEN_STRIDE)


# --- agents -------------------------------------------------------------------------------------


def select_agents(sc: ScenarioArrays, idx: np.ndarray, cap: int) -> tuple[np.ndarray, int, int]:
    """Objects to keep, in order: sdc, other sim/eval agents, others; nearest to the sdc first.

    Only the history and the current step decide (tokens ``0..TOKEN_CURRENT_STEP``): context agents
    are the objects seen there, ranked by their closest approach to the sdc there. An object seen
    only in the future is never kept, and nothing of the future changes which objects are kept or
    their order, so the model's inputs carry no trace of the future. Sim and eval agents (seen at
    some 2 Hz step) are kept whatever the cap.

    Returns:
        ``(kept object indices, context agents dropped by the cap, sim agents over the cap)``.
    """
    past = idx[: TOKEN_CURRENT_STEP + 1]  # WOMD indices of the history and current 2 Hz steps
    valid_past = sc.valid[:, past]  # [A, T0]
    must = sc.valid[:, WOMD_CURRENT_INDEX].copy()  # sim agents
    must[sc.tracks_to_predict] = True
    must[sc.sdc_index] = True
    must &= sc.valid[:, idx].any(-1)
    candidate = must | valid_past.any(-1)
    sdc_xy = np.array(
        [sc.x[sc.sdc_index, WOMD_CURRENT_INDEX], sc.y[sc.sdc_index, WOMD_CURRENT_INDEX]]
    )
    dist = np.hypot(sc.x[:, past] - sdc_xy[0], sc.y[:, past] - sdc_xy[1])  # [A, T0]
    dist = np.where(valid_past, dist, np.inf).min(-1)  # [A]
    group = np.where(np.arange(sc.num_objects) == sc.sdc_index, 0, np.where(must, 1, 2))
    order = np.lexsort((dist, group))  # group first, then distance
    order = order[candidate[order]]
    num_must = int(must.sum())
    keep = order[: max(cap, num_must)]
    return keep, int(len(order) - len(keep)), max(0, num_must - cap)


def agent_arrays(
    sc: ScenarioArrays,
    keep: np.ndarray,
    idx: np.ndarray,
    origin: np.ndarray,
    space: ActionSpace,
    config: SceneConfig,
) -> dict[str, np.ndarray]:
    """Pose, motion features, masks and action labels of the kept objects at 2 Hz."""
    valid = sc.valid[keep][:, idx]  # [A, T]
    x = sc.x[keep][:, idx] - origin[0]  # [A, T] float64
    y = sc.y[keep][:, idx] - origin[1]
    heading = np.arctan2(np.sin(sc.heading[keep][:, idx]), np.cos(sc.heading[keep][:, idx])).astype(
        np.float64
    )
    vx = sc.vx[keep][:, idx].astype(np.float64)
    vy = sc.vy[keep][:, idx].astype(np.float64)
    speed = vx * np.cos(heading) + vy * np.sin(heading)  # signed, along the logged heading
    zero = ~valid
    x, y, heading, speed = (np.where(zero, 0.0, a) for a in (x, y, heading, speed))
    # Size and z at the current step, else at the first valid 2 Hz step.
    ref = np.where(valid[:, TOKEN_CURRENT_STEP], TOKEN_CURRENT_STEP, valid.argmax(-1))
    ref10 = idx[ref]
    size = np.stack(
        (sc.length[keep, ref10], sc.width[keep, ref10], sc.height[keep, ref10]), axis=-1
    )
    types = sc.object_type[keep].astype(np.int64)

    t_valid = torch.from_numpy(valid)
    reset = torch.zeros(TOKEN_NUM_STEPS, dtype=torch.bool)
    reset[TOKEN_CURRENT_STEP] = True
    inferred = infer_actions(
        torch.from_numpy(np.stack((x, y), axis=-1)),
        torch.from_numpy(heading),
        torch.from_numpy(speed),
        t_valid,
        torch.from_numpy(types),
        space,
        reset=reset,
        heading_weight=config.heading_weight,
        speed_weight=config.speed_weight,
    )
    labels = inferred.action.numpy()  # [A, T]
    prev = np.concatenate((np.full((len(keep), 1), -1), labels[:, :-1]), axis=1)
    # The network's tokens are the reconstruction the labels drive (the state a rollout would be
    # in), not the log: stepping token t with label t gives token t + 1 exactly, except where the
    # chain restarts from the log (first appearance, after a gap, the current step).
    token = inferred.state.numpy()  # [A, T, 4] float64, zeros where invalid
    token_speed = token[..., 3]
    # No side slip in the kinematic model, so the velocity in the agent frame is (speed, 0), as
    # rollout feeds it.
    token_vel = np.stack((token_speed, np.zeros_like(token_speed)), axis=-1)  # [A, T, 2]

    eval_mask = np.zeros(sc.num_objects, dtype=bool)
    eval_mask[sc.tracks_to_predict] = True
    eval_mask[sc.sdc_index] = True
    return {
        "agent_id": sc.object_id[keep].astype(np.int64),
        "agent_type": types.astype(np.int8),
        "agent_size": size.astype(np.float32),
        "agent_pos": token[..., :2].astype(np.float32),
        "agent_heading": token[..., 2].astype(np.float32),
        "agent_speed": token_speed.astype(np.float32),
        "agent_vel_local": token_vel.astype(np.float32),
        "agent_log_pos": np.stack((x, y), axis=-1).astype(np.float32),
        "agent_log_heading": heading.astype(np.float32),
        "agent_log_speed": speed.astype(np.float32),
        "agent_valid": valid,
        "action": labels.astype(np.int16),
        "prev_action": prev.astype(np.int16),
        "agent_sim_mask": sc.valid[keep, WOMD_CURRENT_INDEX].copy(),
        "agent_eval_mask": eval_mask[keep] & sc.valid[keep, WOMD_CURRENT_INDEX],
        "agent_z": sc.z[keep, ref10].astype(np.float32),
    }


# --- map ----------------------------------------------------------------------------------------


def split_polyline(
    points: np.ndarray, segment_length: float, num_points: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut a polyline into equal pieces of at most ``segment_length`` and resample each.

    Args:
        points: ``[n, 2]`` polyline (``n >= 1``).

    Returns:
        ``(mid [S, 2], heading [S], local points [S, P, 2])``: midpoint, direction of the
        polyline edge at the midpoint, and the resampled points in the piece's own frame.
    """
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.any(np.diff(points, axis=0) != 0, axis=1)  # drop repeated points
    points = points[keep]
    if len(points) < 2:
        return points[:1].copy(), np.zeros(1), np.zeros((1, num_points, 2))
    edges = np.diff(points, axis=0)  # [n-1, 2]
    s = arc_length(points)  # [n]
    pieces = max(1, math.ceil(s[-1] / segment_length - 1e-9))
    bounds = np.linspace(0.0, s[-1], pieces + 1)
    frac = np.linspace(0.0, 1.0, num_points)
    at = bounds[:-1, None] + (bounds[1:] - bounds[:-1])[:, None] * frac  # [S, P] arc length
    res = np.stack(
        (np.interp(at, s, points[:, 0]), np.interp(at, s, points[:, 1])), axis=-1
    )  # [S, P, 2]
    s_mid = 0.5 * (bounds[:-1] + bounds[1:])  # [S]
    mid = np.stack((np.interp(s_mid, s, points[:, 0]), np.interp(s_mid, s, points[:, 1])), axis=-1)
    edge = np.clip(np.searchsorted(s, s_mid, side="right") - 1, 0, len(edges) - 1)
    heading = np.arctan2(edges[edge, 1], edges[edge, 0])  # [S]
    cos, sin = np.cos(heading)[:, None], np.sin(heading)[:, None]
    rel = res - mid[:, None, :]
    local = np.stack(
        (rel[..., 0] * cos + rel[..., 1] * sin, -rel[..., 0] * sin + rel[..., 1] * cos), axis=-1
    )
    return mid, heading, local


def map_tokens(
    sc: ScenarioArrays, idx: np.ndarray, origin: np.ndarray, config: SceneConfig
) -> dict[str, np.ndarray]:
    """Every map feature cut into tokens (no cap yet), scene frame."""
    light_of_lane = {int(lane): j for j, lane in enumerate(sc.signal_lane_id)}
    lights = (
        sc.signal_state[idx] if sc.signal_state.size else np.zeros((len(idx), 0), np.int8)
    )  # [T, S]
    mids, headings, points, kinds, subtypes, light_rows, features = [], [], [], [], [], [], []
    no_light = np.zeros(len(idx), dtype=np.int8)
    for m in range(len(sc.map_id)):
        poly = sc.polyline(m)[:, :2] - origin  # [n, 2]
        kind = int(sc.map_kind[m])
        if len(poly) == 0:
            continue
        if kind == MapKind.STOP_SIGN:
            mid, heading, local = poly[:1], np.zeros(1), np.zeros((1, config.points_per_token, 2))
        else:
            if kind in _POLYGONS and len(poly) > 2:
                poly = np.concatenate((poly, poly[:1]))
            mid, heading, local = split_polyline(
                poly, config.segment_length, config.points_per_token
            )
        j = light_of_lane.get(int(sc.map_id[m])) if kind == MapKind.LANE else None
        light = lights[:, j] if j is not None else no_light
        n = len(mid)
        mids.append(mid)
        headings.append(heading)
        points.append(local)
        kinds.append(np.full(n, kind, np.int8))
        subtypes.append(np.full(n, sc.map_subtype[m], np.int8))
        light_rows.append(np.broadcast_to(light, (n, len(idx))))
        features.append(np.full(n, m, np.int32))
    if not mids:
        P = config.points_per_token
        return {
            "map_points": np.zeros((0, P, 2), np.float32),
            "map_pos": np.zeros((0, 2), np.float32),
            "map_heading": np.zeros(0, np.float32),
            "map_kind": np.zeros(0, np.int8),
            "map_subtype": np.zeros(0, np.int8),
            "map_light": np.zeros((0, len(idx)), np.int8),
            "map_feature": np.zeros(0, np.int32),
        }
    return {
        "map_points": np.concatenate(points).astype(np.float32),
        "map_pos": np.concatenate(mids).astype(np.float32),
        "map_heading": np.concatenate(headings).astype(np.float32),
        "map_kind": np.concatenate(kinds),
        "map_subtype": np.concatenate(subtypes),
        "map_light": np.concatenate(light_rows).astype(np.int8),
        "map_feature": np.concatenate(features),
    }


def cap_map(
    tokens: dict[str, np.ndarray], anchors: np.ndarray, cap: int
) -> tuple[dict[str, np.ndarray], int]:
    """Keep the ``cap`` tokens nearest to any anchor point (``[Q, 2]``), in their original order."""
    num = len(tokens["map_pos"])
    if num <= cap:
        return tokens, 0
    if len(anchors) == 0:
        anchors = np.zeros((1, 2))
    d = np.full(num, np.inf)
    for chunk in np.array_split(anchors, max(1, len(anchors) // 256)):  # bounded [M, 256] memory
        diff = tokens["map_pos"][:, None, :].astype(np.float64) - chunk[None]
        d = np.minimum(d, np.hypot(diff[..., 0], diff[..., 1]).min(-1))
    keep = np.sort(np.argsort(d, kind="stable")[:cap])
    return {k: v[keep] for k, v in tokens.items()}, num - cap


# --- scene --------------------------------------------------------------------------------------


def build_scene(
    sc: ScenarioArrays, space: ActionSpace, config: SceneConfig, source: str, record_index: int
) -> dict[str, np.ndarray]:
    """Preprocess one scenario into the arrays of ``SCENE_FIELDS``.

    Raises:
        SceneError: if the scenario cannot be used (wrong time axis, invalid sdc at current).
    """
    idx = two_hz_indices(sc.num_steps, sc.current_index)
    if not (0 <= sc.sdc_index < sc.num_objects) or not sc.valid[sc.sdc_index, WOMD_CURRENT_INDEX]:
        raise SceneError(f"sdc (index {sc.sdc_index}) is missing or invalid at the current step")
    origin = np.array(
        [sc.x[sc.sdc_index, WOMD_CURRENT_INDEX], sc.y[sc.sdc_index, WOMD_CURRENT_INDEX]],
        dtype=np.float64,
    )
    keep, dropped, over = select_agents(sc, idx, config.max_agents)
    if over:
        log.warning(
            "scenario %s: %d sim agents exceed max_agents=%d; all are kept",
            sc.scenario_id,
            int(sc.valid[:, WOMD_CURRENT_INDEX].sum()),
            config.max_agents,
        )
    scene = agent_arrays(sc, keep, idx, origin, space, config)
    past = scene["agent_valid"][:, : TOKEN_CURRENT_STEP + 1]
    anchors = scene["agent_log_pos"][:, : TOKEN_CURRENT_STEP + 1][past].astype(np.float64)  # [Q, 2]
    tokens, map_dropped = cap_map(
        map_tokens(sc, idx, origin, config), anchors, config.max_map_tokens
    )
    scene.update(tokens)
    scene.update(log_payload(sc))
    scene.update(
        sdc_index=np.array(0, dtype=np.int64),
        origin=origin,
        scenario_id=np.array(sc.scenario_id),
        source=np.array(source),
        record_index=np.array(record_index, dtype=np.int64),
        num_agents_dropped=np.array(dropped, dtype=np.int64),
        num_sim_over_cap=np.array(over, dtype=np.int64),
        num_map_dropped=np.array(map_dropped, dtype=np.int64),
    )
    return scene


# --- log payload (evaluation) -------------------------------------------------------------------


def log_payload(sc: ScenarioArrays) -> dict[str, np.ndarray]:
    """The ``log_*`` members: what closed-loop scoring reads of ``sc`` (``schema``, group ``log``).

    Objects: those valid at the current step (simulated) or scored (sdc + ``tracks_to_predict``),
    in track order; ``log_sdc_index`` / ``log_tracks_to_predict`` index this subset.
    """
    c = sc.current_index
    keep = sc.valid[:, c].copy()
    keep[sc.tracks_to_predict] = True
    keep[sc.sdc_index] = True
    rows = np.nonzero(keep)[0]
    new = np.full(sc.num_objects, -1, dtype=np.int64)
    new[rows] = np.arange(len(rows))

    def f32(a):
        return np.asarray(a, dtype=np.float32)

    return {
        "log_timestamps": np.asarray(sc.timestamps, dtype=np.float64),
        "log_current_index": np.array(c, dtype=np.int64),
        "log_sdc_index": np.array(new[sc.sdc_index], dtype=np.int64),
        "log_object_id": sc.object_id[rows].astype(np.int64),
        "log_object_type": sc.object_type[rows].astype(np.int8),
        **{
            f"log_{k}": f32(getattr(sc, k)[rows])
            for k in ("x", "y", "z", "heading", "length", "width", "height")
        },
        "log_valid": sc.valid[rows].astype(bool),
        "log_tracks_to_predict": new[np.asarray(sc.tracks_to_predict, dtype=np.int64)],
        "log_map_id": sc.map_id.astype(np.int64),
        "log_map_kind": sc.map_kind.astype(np.int8),
        "log_map_subtype": sc.map_subtype.astype(np.int8),
        "log_map_point_offsets": sc.map_point_offsets.astype(np.int64),
        "log_map_points": f32(sc.map_points).reshape(-1, 3),
        "log_signal_lane_id": sc.signal_lane_id.astype(np.int64),
        "log_signal_present": sc.signal_present.astype(bool),
        "log_signal_state": sc.signal_state.astype(np.int8),
        "log_signal_stop_point": f32(sc.signal_stop_point).reshape(sc.num_steps, -1, 3),
    }


#: ``ScenarioArrays`` fields that ``log_payload`` stores as ``log_<name>`` and that are read back as
#: they are (``scenario_from_log``).
_LOGGED_AS_IS = (
    "timestamps",
    "object_id",
    "object_type",
    *("x", "y", "z", "length", "width", "height", "heading"),
    "valid",
    "tracks_to_predict",
    *("map_id", "map_kind", "map_subtype", "map_point_offsets", "map_points"),
    *("signal_lane_id", "signal_present", "signal_state", "signal_stop_point"),
)


def scenario_from_log(scene: dict[str, np.ndarray]) -> ScenarioArrays:
    """A ``ScenarioArrays`` from a scene's ``log_*`` members (what metrics and submissions read).

    Fields the payload does not carry are empty: velocities are zeros, no lane connectivity,
    speed limits or stop-sign lanes, ``predict_difficulty`` ones, ``objects_of_interest`` empty.
    """
    n, t = scene["log_x"].shape
    f = len(scene["log_map_id"])
    empty = np.zeros(0, np.int64)
    no_offsets = np.zeros(f + 1, np.int64)
    k = len(scene["log_tracks_to_predict"])
    return ScenarioArrays(
        scenario_id=str(scene["scenario_id"]),
        current_index=int(scene["log_current_index"]),
        sdc_index=int(scene["log_sdc_index"]),
        **{name: scene[f"log_{name}"] for name in _LOGGED_AS_IS},
        vx=np.zeros((n, t), np.float32),
        vy=np.zeros((n, t), np.float32),
        predict_difficulty=np.ones(k, np.int8),
        objects_of_interest=empty,
        lane_speed_limit_mph=np.zeros(f),
        lane_interpolating=np.zeros(f, bool),
        lane_entry_offsets=no_offsets,
        lane_entry=empty,
        lane_exit_offsets=no_offsets.copy(),
        lane_exit=empty,
        stop_sign_lane_offsets=no_offsets.copy(),
        stop_sign_lane=empty,
    )
