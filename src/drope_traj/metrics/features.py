"""WOSAC 2025 per-step features as pure tensor functions.

Each function follows ../shared/docs/wosac-metrics.md §2 (the behaviour of
``waymo-open-dataset`` 1.6.7 ``sim_agents_metrics``), quirks included: raw unwrapped headings in
the time-to-collision test, central differences on the full 91-step scene, the road-edge sign
rule with wrap-around only on the longest cyclic polyline, and the traffic-light lane search
with its "+" score and zero padding. Tensors carry any leading scene dimensions ``[N, ...]``
(N = log scene + R rollouts); nothing loops over agents.

Glossary: N scenes, S simulated objects, E evaluated objects, T steps, Q queries, G segments,
L lanes, K signal-controlled lanes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from drope_traj.core.geometry import wrap_angle
from drope_traj.core.rows import index_in_row
from drope_traj.metrics.geometry import (
    PI32,
    SegmentIndex,
    box_signed_distance,
    central_diff,
    nearest_segment,
)
from drope_traj.womd.arrays import MapKind, ScenarioArrays, SignalState

#: Constants of the official feature code (float32 where the official code is float32).
CORNER_ROUNDING_FACTOR = 0.7
NO_OBJECT_DISTANCE = 1e10
INVALID_ROAD_EDGE_DISTANCE = -1e10
TTC_MAX_SECONDS = 5.0
TTC_MAX_HEADING_DIFF = float(np.float32(math.radians(75.0)))
TTC_SMALL_HEADING_DIFF = float(np.float32(math.radians(10.0)))
TTC_SMALL_OVERLAP = 0.5
ROAD_EDGE_Z_STRETCH = 3.0
CYCLIC_TOLERANCE_SQ = 1.0
LANE_TYPE_SURFACE_STREET = 2
RED_STATES = (SignalState.ARROW_STOP, SignalState.STOP)


# --------------------------------------------------------------------------------------------
# Kinematics (§2.1)
# --------------------------------------------------------------------------------------------


@dataclass
class Kinematics:
    """Per-step kinematic features; NaN where the central difference runs off the scene.

    Shapes: each ``[..., T]``.
    """

    linear_speed: Tensor
    linear_acceleration: Tensor
    angular_speed: Tensor
    angular_acceleration: Tensor


def kinematic_features(x: Tensor, y: Tensor, z: Tensor, heading: Tensor, dt: float) -> Kinematics:
    """Speed, signed acceleration of the speed, yaw rate and yaw acceleration.

    The yaw terms wrap the *two-step* heading difference, exactly as the official code.

    Shapes: inputs ``[..., T]``; outputs ``[..., T]``.
    """
    dpos = torch.stack([central_diff(x), central_diff(y), central_diff(z)], dim=0)  # [3, ..., T]
    speed = torch.linalg.vector_norm(dpos, dim=0) / dt
    accel = central_diff(speed) / dt
    dh_step = wrap_angle(central_diff(heading) * 2, pi=PI32) / 2
    d2h_step = wrap_angle(central_diff(dh_step) * 2, pi=PI32) / 2
    return Kinematics(speed, accel, dh_step / dt, d2h_step / (dt * dt))


def speed_2d(x: Tensor, y: Tensor, dt: float) -> Tensor:
    """2D central-difference speed, used by the time-to-collision feature. ``[..., T]``."""
    dx, dy = central_diff(x), central_diff(y)
    return torch.sqrt(dx * dx + dy * dy) / dt


# --------------------------------------------------------------------------------------------
# Interaction (§2.2, §2.3)
# --------------------------------------------------------------------------------------------


def pair_offsets(x: Tensor, y: Tensor, eval_index: Tensor) -> tuple[Tensor, Tensor]:
    """Centre offsets ``(dx, dy)`` of every object from every evaluated object.

    Shared by ``distance_to_nearest_object`` and ``time_to_collision``, which would each build
    the same dense tensors. Shapes: x, y ``[N, S, T]``; returns two ``[N, E, S, T]``.
    """
    ex, ey = x[:, eval_index].unsqueeze(2), y[:, eval_index].unsqueeze(2)
    return x.unsqueeze(1) - ex, y.unsqueeze(1) - ey


def distance_to_nearest_object(
    x: Tensor,
    y: Tensor,
    heading: Tensor,
    length: Tensor,
    width: Tensor,
    valid: Tensor,
    eval_index: Tensor,
    offsets: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """Signed distance from each evaluated object's rounded box to the nearest other box.

    Boxes are rounded rectangles with corner radius ``0.35 min(L, W)``; the distance is the
    signed distance of the shrunk cores minus both radii. Pairs count only where both objects
    are valid; with no such pair the value is ``1e10``.

    Shapes: x, y, heading, valid ``[N, S, T]``; length, width ``[S, T]`` or ``[N, S, T]``;
    eval_index ``[E]``; ``offsets`` optionally ``pair_offsets(x, y, eval_index)``; returns
    ``[N, E, T]``.
    """
    n, s, t = x.shape
    e = eval_index.shape[0]
    length = length.expand(n, s, t)
    width = width.expand(n, s, t)
    radius = CORNER_ROUNDING_FACTOR / 2 * torch.minimum(length, width)  # [N, S, T]

    def ev(v: Tensor) -> Tensor:
        return v[:, eval_index].unsqueeze(2)  # [N, E, 1, T]

    def ob(v: Tensor) -> Tensor:
        return v.unsqueeze(1)  # [N, 1, S, T]

    dx, dy = pair_offsets(x, y, eval_index) if offsets is None else offsets  # [N, E, S, T]
    # Prune with discs: each rounded box holds the disc of radius min(L, W)/2 and lies inside
    # the disc of its half diagonal, so only pairs whose lower bound reaches the best upper
    # bound can be the nearest; the exact distance is computed for those alone.
    # The ego's own radii are constant along S, so they move to the [N, E, 1, T] side; the
    # re-association changes the bounds by a few ulps, far inside the 2e-3 m slack, and only
    # decides which pairs are evaluated exactly.
    centre = torch.sqrt(dx * dx + dy * dy)
    inner = torch.minimum(length, width) / 2
    outer = torch.sqrt(length * length + width * width) / 2
    inf = float("inf")
    evals = torch.arange(e, device=x.device)
    if bool(torch.isfinite(x).all() and torch.isfinite(y).all()):
        # Finite centres: invalid objects drop out through -inf radii ([N, S, T] wheres instead
        # of dense [N, E, S, T] masks), self pairs and invalid egos by small indexed writes.
        # The bounds of the valid pairs are the same numbers, so are the candidates.
        near = centre - ob(torch.where(valid, inner, -inf))  # [N, E, S, T], +inf if invalid
        near[:, evals, eval_index] = inf
        upper = near.amin(dim=2, keepdim=True) - ev(inner)  # [N, E, 1, T]
        upper = torch.where(ev(valid) & (upper < inf), upper, -inf)  # -inf: no candidates
        cand = centre - ob(torch.where(valid, outer, -inf)) <= upper + ev(outer) + 2e-3
        cand[:, evals, eval_index] = False
    else:
        not_self = eval_index[:, None] != torch.arange(s, device=x.device)[None, :]  # [E, S]
        pair_ok = ev(valid) & ob(valid) & not_self[None, :, :, None]
        near = torch.where(pair_ok, centre - ob(inner), torch.full_like(centre, inf))
        upper = near.amin(dim=2, keepdim=True) - ev(inner)
        cand = pair_ok & (centre - ob(outer) <= upper + ev(outer) + 2e-3)  # [N, E, S, T]
    ni, ei, si, ti = torch.nonzero(cand, as_tuple=True)
    ai = eval_index[ei]
    dist = box_signed_distance(
        dx[ni, ei, si, ti],
        dy[ni, ei, si, ti],
        heading[ni, ai, ti],
        length[ni, ai, ti] / 2 - radius[ni, ai, ti],
        width[ni, ai, ti] / 2 - radius[ni, ai, ti],
        heading[ni, si, ti],
        length[ni, si, ti] / 2 - radius[ni, si, ti],
        width[ni, si, ti] / 2 - radius[ni, si, ti],
    ) - (radius[ni, ai, ti] + radius[ni, si, ti])  # [P]
    out = torch.full((n * e * t,), NO_OBJECT_DISTANCE, dtype=x.dtype, device=x.device)
    flat = (ni * e + ei) * t + ti
    out = out.scatter_reduce(0, flat, dist, reduce="amin")
    return out.view(n, e, t)


def time_to_collision(
    x: Tensor,
    y: Tensor,
    heading: Tensor,
    length: Tensor,
    width: Tensor,
    speed: Tensor,
    valid: Tensor,
    eval_index: Tensor,
    offsets: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """Time until each evaluated object reaches the object it follows, capped at 5 s.

    Headings are compared raw (not wrapped), as the official code does; the followed object is
    the nearest one ahead in the ego's lane corridor (§2.3).

    Shapes: x, y, heading, speed, valid ``[N, S, T]``; length, width ``[S, T]`` or
    ``[N, S, T]``; eval_index ``[E]``; ``offsets`` optionally ``pair_offsets(x, y,
    eval_index)``; returns ``[N, E, T]``.
    """
    n, s, t = x.shape
    e = eval_index.shape[0]
    length = length.expand(n, s, t)
    width = width.expand(n, s, t)

    def ev(v: Tensor) -> Tensor:
        return v[:, eval_index].unsqueeze(2)  # [N, E, 1, T]

    def ob(v: Tensor) -> Tensor:
        return v.unsqueeze(1)  # [N, 1, S, T]

    # Prune the [N, E, S, T] pairs before any trigonometry. A followed object whose gap is at
    # least 5 s at the ego's own speed cannot matter: the speed difference never exceeds the
    # ego's speed, so either a nearer followed object decides, or the value is capped at 5 s
    # anyway (NaN speeds keep nothing, as they give 5 s). With long_off and lat_off at most the
    # object's half diagonal, a pair can only count if the ego-frame offsets satisfy
    # L_e/2 < fwd < reach + L_e/2 + diag_o and |side| < W_e/2 + diag_o, and dpsi <= 75 deg.
    ce, se = torch.cos(ev(heading)), torch.sin(ev(heading))  # [N, E, 1, T]
    dx, dy = pair_offsets(x, y, eval_index) if offsets is None else offsets  # [N, E, S, T]
    # The offset window is tested densely, the heading test on its survivors (same numbers,
    # gathered). Invalid objects get a -inf diagonal, which fails the window tests whatever
    # fwd and side are (NaN included), so no dense validity mask is needed.
    fwd = ce * dx + se * dy  # [N, E, S, T]
    diag = torch.sqrt(length * length + width * width) / 2 * (1 + 1e-5) + 1e-3  # [N, S, T]
    diag = torch.where(valid, diag, float("-inf"))
    ego_speed = speed[:, eval_index].unsqueeze(2)  # [N, E, 1, T]
    reach = TTC_MAX_SECONDS * ego_speed * (1 + 1e-5) + 1e-3 + ev(length) / 2
    side = -se * dx + ce * dy
    window = (
        (fwd > ev(length) / 2 - 1e-3)
        & (fwd < reach + ob(diag))
        & (side.abs() < ev(width) / 2 + ob(diag))
    )
    ni, ei, si, ti = torch.nonzero(window, as_tuple=True)
    ai = eval_index[ei]
    dpsi = (heading[ni, si, ti] - heading[ni, ai, ti]).abs()
    cand = dpsi <= TTC_MAX_HEADING_DIFF
    ni, ei, si, ti, ai, dpsi = ni[cand], ei[cand], si[cand], ti[cand], ai[cand], dpsi[cand]
    fwd, side = fwd[ni, ei, si, ti], side[ni, ei, si, ti]
    # The official arithmetic on the surviving pairs, operation for operation.
    cos_d, sin_d = torch.cos(dpsi).abs(), torch.sin(dpsi).abs()
    lo, wo = length[ni, si, ti], width[ni, si, ti]
    long_off = lo / 2 * cos_d + wo / 2 * sin_d
    lat_off = lo / 2 * sin_d + wo / 2 * cos_d
    long_gap = fwd - length[ni, ai, ti] / 2 - long_off
    lat_gap = side.abs() - width[ni, ai, ti] / 2 - lat_off
    followed = (
        (long_gap > 0)
        & (dpsi <= TTC_MAX_HEADING_DIFF)
        & (lat_gap < 0)
        & ((lat_gap < -TTC_SMALL_OVERLAP) | (dpsi <= TTC_SMALL_HEADING_DIFF))
    )
    ni, ei, si, ti, long_gap = (
        ni[followed],
        ei[followed],
        si[followed],
        ti[followed],
        long_gap[followed],
    )
    # Nearest followed object per (scene, ego, step), the first object index on ties.
    flat = (ni * e + ei) * t + ti
    best_gap = torch.full((n * e * t,), float("inf"), dtype=x.dtype, device=x.device)
    best_gap = best_gap.scatter_reduce(0, flat, long_gap, reduce="amin")
    tie = long_gap == best_gap[flat]
    best = torch.full((n * e * t,), s, dtype=torch.int64, device=x.device)
    best = best.scatter_reduce(0, flat[tie], si[tie], reduce="amin")
    any_followed = best < s
    best_gap, best = best_gap.view(n, e, t), best.clamp(max=s - 1).view(n, e, t)
    any_followed = any_followed.view(n, e, t)
    other_speed = torch.gather(speed, 1, best)  # [N, E, T]
    rel = speed[:, eval_index] - other_speed
    hit = any_followed & (rel > 0)
    ttc = torch.where(hit, best_gap / torch.where(hit, rel, torch.ones_like(rel)), TTC_MAX_SECONDS)
    return ttc.clamp(max=TTC_MAX_SECONDS)


# --------------------------------------------------------------------------------------------
# Map: road edges (§2.4)
# --------------------------------------------------------------------------------------------


def _polyline_segments(offsets: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, ...]:
    """Segments of the kept CSR polylines.

    Returns ``(group, local, start_point, num_segments)``: for each segment its polyline rank
    among the kept ones, its index within the polyline and the index of its start point; and
    per kept polyline its segment count.
    """
    counts = (offsets[1:] - offsets[:-1])[keep]
    m = counts - 1
    group = np.repeat(np.arange(counts.shape[0]), m)
    local = index_in_row(m)
    start_point = np.repeat(offsets[:-1][keep], m) + local
    return group, local, start_point, m


@dataclass
class RoadEdgeMap:
    """Road-edge segments of one scenario with the neighbours the sign rule needs.

    Shapes: G segments.
    """

    index: SegmentIndex  # 3D segments
    pred: Tensor  # [G] int64, previous segment or -1
    succ: Tensor  # [G] int64, next segment or -1
    convex_start: Tensor  # [G] bool, left turn at the segment's start vertex
    convex_end: Tensor  # [G] bool, left turn at its end vertex

    @staticmethod
    def from_scenario(scenario: ScenarioArrays, device: torch.device | str) -> RoadEdgeMap:
        """Every ``road_edge`` feature with at least 2 points, in map order, as float32."""
        offsets = scenario.map_point_offsets
        counts = offsets[1:] - offsets[:-1]
        keep = (scenario.map_kind == MapKind.ROAD_EDGE) & (counts >= 2)
        points = scenario.map_points.astype(np.float32)
        group, local, sp, m = _polyline_segments(offsets, keep)
        start, end = points[sp], points[sp + 1]
        n_points = m + 1
        first, last = points[offsets[:-1][keep]], points[offsets[1:][keep] - 1]
        cyclic = ((first - last).astype(np.float32) ** 2).sum(axis=1) < CYCLIC_TOLERANCE_SQ
        wrap = cyclic & (n_points == (n_points.max() if n_points.size else 0))
        seg_m, seg_wrap = m[group], wrap[group]
        g = np.arange(group.shape[0])
        pred = np.where(local > 0, g - 1, np.where(seg_wrap, g + seg_m - 1, -1))
        succ = np.where(local < seg_m - 1, g + 1, np.where(seg_wrap, g - (seg_m - 1), -1))
        d = (end - start)[:, :2]
        d_pred, d_succ = d[np.maximum(pred, 0)], d[np.maximum(succ, 0)]
        convex_start = (d_pred[:, 0] * d[:, 1] - d_pred[:, 1] * d[:, 0]) > 0
        convex_end = (d[:, 0] * d_succ[:, 1] - d[:, 1] * d_succ[:, 0]) > 0
        cover = np.stack([start[:, :2], end[:, :2]], axis=1)
        return RoadEdgeMap(
            index=SegmentIndex.build(
                start, end, g, group, cover, device, leaf_size=4, cell_size=10.0
            ),
            pred=torch.as_tensor(pred, device=device),
            succ=torch.as_tensor(succ, device=device),
            convex_start=torch.as_tensor(convex_start, device=device),
            convex_end=torch.as_tensor(convex_end, device=device),
        )


def _road_edge_offset(q: Tensor, s: Tensor, e: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(tau, d, r, off)``: projection parameter, segment, query offset and offset to the
    clamped projection, of queries against segments. ``[..., 3]``."""
    d = e - s
    r = q - s
    dd = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
    num = r[..., 0] * d[..., 0] + r[..., 1] * d[..., 1]
    tau = torch.where(dd > 0, num / torch.where(dd > 0, dd, torch.ones_like(dd)), 0.0)
    return tau, d, r, r - tau.clamp(0, 1).unsqueeze(-1) * d


def _road_edge_terms(q: Tensor, s: Tensor, e: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(tau, dist3, dist2, side)`` of queries against segments; ``[..., 3] -> [...]``."""
    tau, d, r, off = _road_edge_offset(q, s, e)
    ox, oy, oz = off.unbind(-1)
    planar = ox * ox + oy * oy
    dist3 = torch.sqrt(planar + (ROAD_EDGE_Z_STRETCH * oz) ** 2)
    side = torch.sign(r[..., 0] * d[..., 1] - r[..., 1] * d[..., 0])
    return tau, dist3, torch.sqrt(planar), side


def _road_edge_score(q: Tensor, s: Tensor, e: Tensor) -> Tensor:
    """``dist3`` of ``_road_edge_terms`` alone (the same operations, no side or planar root)."""
    ox, oy, oz = _road_edge_offset(q, s, e)[3].unbind(-1)
    return torch.sqrt(ox * ox + oy * oy + (ROAD_EDGE_Z_STRETCH * oz) ** 2)


def distance_to_road_edge(
    cx: Tensor, cy: Tensor, cz: Tensor, valid: Tensor, road: RoadEdgeMap
) -> Tensor:
    """Signed distance of the box corner furthest off the road (negative = on the road).

    Invalid boxes get ``-1e10`` (never off-road) and are not searched.

    Shapes: corners ``cx, cy, cz`` ``[..., 4]``, valid ``[...]``; returns ``[...]``.
    """
    out = torch.full(valid.shape, INVALID_ROAD_EDGE_DISTANCE, dtype=cx.dtype, device=cx.device)
    if road.index.num_segments == 0:
        return out
    out[valid] = _road_edge_value(torch.stack([cx[valid], cy[valid], cz[valid]], dim=-1), road)
    return out


def _road_edge_value(q: Tensor, road: RoadEdgeMap) -> Tensor:
    """``distance_to_road_edge`` for valid boxes given as corner groups. ``[B, 4, 3] -> [B]``."""
    seg = nearest_segment(q, road.index, _road_edge_score)  # [B, 4]
    start, end = road.index.start, road.index.end
    tau, _, dist2, side = _road_edge_terms(q, start[seg], end[seg])
    pred, succ = road.pred[seg], road.succ[seg]
    side_p = _road_edge_terms(q, start[pred.clamp(min=0)], end[pred.clamp(min=0)])[3]
    side_s = _road_edge_terms(q, start[succ.clamp(min=0)], end[succ.clamp(min=0)])[3]
    at_start = torch.where(
        road.convex_start[seg], torch.maximum(side, side_p), torch.minimum(side, side_p)
    )
    at_end = torch.where(
        road.convex_end[seg], torch.maximum(side, side_s), torch.minimum(side, side_s)
    )
    sign = torch.where(
        (tau < 0) & (pred >= 0), at_start, torch.where((tau > 1) & (succ >= 0), at_end, side)
    )
    return (sign * dist2).amax(dim=-1)


# --------------------------------------------------------------------------------------------
# Map: traffic lights (§2.5)
# --------------------------------------------------------------------------------------------


@dataclass
class TrafficLightMap:
    """Surface-street lanes (zero-padded as the official code pads them) and signal states.

    The searchable segments are every lane segment plus, for each lane shorter than the longest
    one, the pseudo-segment from its last point to the padding point ``(0, 0)``.

    Shapes: L lanes padded to Mx points, G searchable segments, K signal lanes, T steps.
    """

    index: SegmentIndex  # 2D; pseudo-segments bounded by their start point only
    segment_lane: Tensor  # [G] int64, lane index of every searchable segment
    points: Tensor  # [L, Mx, 2], (0, 0) padding
    num_points: Tensor  # [L] int64
    signal_lane: Tensor  # [K] int64, lane index of each signal or -1
    red: Tensor  # [T, K] bool
    stop_point: Tensor  # [T, K, 2]

    @property
    def active(self) -> bool:
        return self.points.shape[0] > 0 and self.signal_lane.shape[0] > 0

    @staticmethod
    def from_scenario(scenario: ScenarioArrays, device: torch.device | str) -> TrafficLightMap:
        offsets = scenario.map_point_offsets
        counts = offsets[1:] - offsets[:-1]
        keep = (
            (scenario.map_kind == MapKind.LANE)
            & (scenario.map_subtype == LANE_TYPE_SURFACE_STREET)
            & (counts >= 2)
        )
        points = scenario.map_points[:, :2].astype(np.float32)
        n_points = counts[keep]
        num_lanes = int(n_points.shape[0])
        mx = int(n_points.max()) if num_lanes else 2
        group, local, sp, _ = _polyline_segments(offsets, keep)
        start, end = points[sp], points[sp + 1]
        # Pseudo-segments: last real point -> (0, 0) for every lane shorter than Mx.
        short = np.nonzero(n_points < mx)[0]
        p_start = points[offsets[:-1][keep][short] + n_points[short] - 1]
        all_start = np.concatenate([start, p_start])
        all_end = np.concatenate([end, np.zeros_like(p_start)])
        order = np.concatenate([group * mx + local, short * mx + n_points[short] - 1])
        groups = np.concatenate([group, num_lanes + np.arange(short.shape[0])])
        lanes = np.concatenate([group, short]).astype(np.int64)
        # The "+" score measures to the segment reflected about its start, [s, 2s - e]. For a
        # pseudo-segment that is as long as |s| (hundreds of metres to ~1e4 m), but the score
        # is never below |q - s| for any segment and query: with r = q - s,
        # score^2 = |r|^2 + tau_c (2 r.d + tau_c |d|^2), and tau_c > 0 implies r.d > 0. So the
        # start alone bounds a pseudo-segment, wherever the query is (also near the origin,
        # inside generated maps centred there).
        tight = np.stack([all_start, 2 * all_start - all_end], axis=1)
        tight[start.shape[0] :, 1] = p_start
        padded = np.zeros((num_lanes, mx, 2), dtype=np.float32)
        lane_of_point = np.repeat(np.arange(num_lanes), n_points)
        slot = index_in_row(n_points)
        first_point = np.repeat(offsets[:-1][keep], n_points)
        padded[lane_of_point, slot] = points[first_point + slot]
        lane_ids = scenario.map_id[keep]
        # First kept lane with each signal's lane id, -1 when there is none.
        match = scenario.signal_lane_id[:, None] == lane_ids[None, :]  # [K, L]
        signal_lane = (
            np.where(match.any(axis=1), match.argmax(axis=1), -1)
            if num_lanes
            else np.full(match.shape[0], -1)
        )
        state = np.where(scenario.signal_present, scenario.signal_state, SignalState.UNKNOWN)
        stop = np.where(
            scenario.signal_present[..., None], scenario.signal_stop_point[..., :2], 0.0
        ).astype(np.float32)

        def as_t(a: np.ndarray, dt: torch.dtype | None = None) -> Tensor:
            return torch.as_tensor(np.asarray(a), dtype=dt, device=device)

        return TrafficLightMap(
            index=SegmentIndex.build(
                all_start, all_end, order, groups, tight, device, leaf_size=8, cell_size=10.0
            ),
            segment_lane=as_t(lanes),
            points=as_t(padded),
            num_points=as_t(n_points.astype(np.int64)),
            signal_lane=as_t(signal_lane.astype(np.int64)),
            red=as_t(np.isin(state, RED_STATES)),
            stop_point=as_t(stop),
        )

    def nearest_lane(self, queries: Tensor) -> Tensor:
        """Lane index of the official quirky nearest segment of each query. ``[Q, 2] -> [Q]``.

        Exact everywhere (the index bounds hold for any query, see ``from_scenario``).
        """
        return self.segment_lane[nearest_segment(queries, self.index, _lane_score)]


def _lane_score(p: Tensor, s: Tensor, e: Tensor) -> Tensor:
    """The official lane-search score ``|(p - s) + clamp(tau) d|`` (note the plus). ``[..., 2]``."""
    d = e - s
    r = p - s
    dd = (d * d).sum(-1)
    tau = torch.where(dd > 0, (r * d).sum(-1) / torch.where(dd > 0, dd, torch.ones_like(dd)), 0.0)
    return torch.linalg.vector_norm(r + tau.clamp(0, 1).unsqueeze(-1) * d, dim=-1)


def _projection(p: Tensor, a: Tensor, u: Tensor) -> Tensor:
    """Unclamped ``((p - a) . u) / (u . u)``, 0 where ``u . u == 0``. ``[..., 2] -> [...]``."""
    uu = (u * u).sum(-1)
    return torch.where(
        uu > 0, ((p - a) * u).sum(-1) / torch.where(uu > 0, uu, torch.ones_like(uu)), 0.0
    )


def _projection_xy(px: Tensor, py: Tensor, a: Tensor, u: Tensor) -> Tensor:
    """``_projection`` with the point given as separate coordinates ``px, py [...]``.

    Bit-identical to ``_projection(stack([px, py], -1), a, u)``: the same float32 products,
    two-term sum and division, without the ``[..., 2]`` temporaries of the broadcast shape.
    """
    uu = (u * u).sum(-1)
    num = (px - a[..., 0]) * u[..., 0] + (py - a[..., 1]) * u[..., 1]
    if bool((uu > 0).all()):
        return num / uu
    return torch.where(uu > 0, num / torch.where(uu > 0, uu, torch.ones_like(uu)), 0.0)


def traffic_light_violation(
    x: Tensor, y: Tensor, valid: Tensor, tl: TrafficLightMap, first_step: int
) -> Tensor:
    """Red-light crossings at every column but the first, which only gives the previous position.

    Args:
        x, y, valid: ``[N, E, T]`` positions and scene validity of scene steps
            ``first_step .. first_step + T - 1``.
        tl: lanes and signals of the scenario.
        first_step: scene step index of column 0 (the signal tables cover all scene steps).

    Returns:
        ``[N, E, T - 1]`` violations at scene steps ``first_step + 1 ..``.
    """
    n, e, t = x.shape
    out_shape = (n, e, t - 1)
    if not tl.active:
        return torch.zeros(out_shape, dtype=torch.bool, device=x.device)
    pos = torch.stack([x, y], dim=-1)  # [N, E, T, 2]
    # Stop segment of every signal at every step: search within the signal's own lane.
    lane = tl.signal_lane.clamp(min=0)  # [K]
    pts = tl.points[lane]  # [K, Mx, 2]
    mx = pts.shape[1]
    j = torch.arange(mx - 1, device=x.device)
    usable = j[None, :] < tl.num_points[lane][:, None]  # [K, Mx-1]
    stop = tl.stop_point[first_step : first_step + t]  # [T, K, 2]
    red = tl.red[first_step : first_step + t]  # [T, K]
    # Stop points rarely move: search once per distinct (signal, stop point).
    k_idx = torch.arange(pts.shape[0], device=x.device)[None, :].expand(t, -1)  # [T, K]
    rows = torch.cat([k_idx.reshape(-1, 1).to(stop.dtype), stop.reshape(-1, 2)], dim=1)
    distinct, inverse = torch.unique(rows, dim=0, return_inverse=True)  # [U, 3], [T * K]
    uk = distinct[:, 0].long()
    scores = _lane_score(distinct[:, None, 1:], pts[uk, :-1], pts[uk, 1:])  # [U, Mx-1]
    scores = torch.where(usable[uk], scores, torch.full_like(scores, float("inf")))
    jstar = scores.argmin(dim=-1)[inverse].view(t, -1)  # [T, K]
    a = pts[k_idx, jstar]  # [T, K, 2]
    u = pts[k_idx, jstar + 1] - a
    lam_stop = _projection(stop, a, u)  # [T, K]
    lam_obj = _projection_xy(x[..., None], y[..., None], a, u)  # [N, E, T, K]
    crossing = (lam_obj[:, :, :-1] < lam_stop[:-1]) & (lam_obj[:, :, 1:] > lam_stop[1:])
    candidate = (
        crossing & red[1:][None, None] & (tl.signal_lane >= 0) & valid[:, :, 1:, None]
    )  # [N, E, T-1, K]
    # The object's lane (quirky nearest segment over all lanes) matters only where a red
    # crossing fires: search for those (scene, object, step) positions alone.
    ni, ei, ti, ki = torch.nonzero(candidate, as_tuple=True)
    flat = (ni * e + ei) * (t - 1) + ti  # [P]
    where, inverse = torch.unique(flat, return_inverse=True)  # [U], [P]
    obj_lane = tl.nearest_lane(pos[:, :, 1:].reshape(-1, 2)[where])  # [U]
    fires = obj_lane[inverse] == tl.signal_lane[ki]  # [P]
    out = torch.zeros(n * e * (t - 1), dtype=torch.bool, device=x.device)
    out[flat[fires]] = True
    return out.view(out_shape)


__all__ = [
    "Kinematics",
    "RoadEdgeMap",
    "TrafficLightMap",
    "distance_to_nearest_object",
    "distance_to_road_edge",
    "kinematic_features",
    "pair_offsets",
    "speed_2d",
    "time_to_collision",
    "traffic_light_violation",
]
