"""Where the road is, in the agent's own frame: the nearest lane and road edge of every agent step.

Pose-aware attention tells an agent token *which* map tokens are near (through the attention
scores), but the values it averages describe each segment in the segment's own frame, so the
token never learns how the lane it drives on is turned or offset relative to itself. The learning
curve shows the consequence: closed loop, hiding the whole map costs the policy 0.05 of the
realism gap, and simulated vehicles leave the road in turns as constant velocity does
(``results/learning_curve.md``). These features hand the agent that relation directly, as a lane
controller would read it:

- the nearest lane point (offset in the agent frame) and the lane's direction there, where
  "nearest" adds a heading penalty so that the lane the agent drives along wins over a crossing
  or oncoming one at a junction;
- the end point of that lane segment (up to one segment length ahead: the bend to come);
- the nearest road-edge point.

With ``lane_error`` two more channels say how far the agent sits beside that lane and how far its
heading is turned from it, at the scale of lane keeping: the offsets above come in units of 10 m
and a direction, so a 0.3 m drift or a 2 degree heading error moves them by ~0.03. Measured on
SUMO's lane-centred logs they change nothing, since both sit at ~0 in training whatever the next
action (``results/quickstart_batch.md``); they are for data that holds deviations.

Everything is a relative pose, so the features keep every attention variant's invariance to a
rigid motion of the whole scene. They are computed from the current (simulated) pose at every
rollout step, like the rest of an agent token.

Shapes: B scenes, Q query poses, M map tokens, P points per token, K candidate tokens.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from drope_traj.nn.encoders import MapInputs

#: Channels of :func:`map_anchor_features`.
NUM_MAP_ANCHOR_FEATURES = 10
#: Channels ``lane_error`` adds: the lateral offset from the lane and the heading error.
NUM_LANE_ERROR_FEATURES = 2
#: Lane-error scales: 1 m beside the lane and 0.1 rad (~6 degrees) off its direction give
#: tanh(1) ~ 0.76; the features saturate, so an agent far from any lane reads +-1.
LANE_OFFSET_SCALE_M = 1.0
LANE_HEADING_SCALE_RAD = 0.1


@dataclass(frozen=True)
class AnchorSearch:
    """How the map anchor looks for a lane or road-edge point.

    Among the ``num_candidates`` tokens of that kind nearest by centre, point by point. A lane
    point's distance gains ``heading_weight`` metres for a lane pointing the opposite way, scaled
    by ``(1 - cos) / 2`` (a crossing lane: half of it), so that the agent's own lane wins over a
    crossing one at a junction.
    """

    num_candidates: int = 4
    heading_weight: float = 4.0  # metres


#: The map anchor's search: the default of :func:`nearest_lane` and :func:`map_anchor_features`.
ANCHOR_SEARCH = AnchorSearch()


@dataclass
class MapPoints:
    """The map's points in the scene frame, split by what the anchor features look for."""

    points: torch.Tensor  # [B, M, P, 2] scene frame
    tangent: torch.Tensor  # [B, M, P, 2] unit direction of travel along the segment
    centre: torch.Tensor  # [B, M, 2]
    is_lane: torch.Tensor  # [B, M] bool
    is_edge: torch.Tensor  # [B, M] bool

    @classmethod
    def from_map_inputs(cls, m: MapInputs) -> MapPoints:
        """Segment points (segment frame) -> scene frame."""
        cos, sin = torch.cos(m.heading)[..., None], torch.sin(m.heading)[..., None]  # [B, M, 1]
        x, y = m.points[..., 0], m.points[..., 1]  # [B, M, P]
        pts = torch.stack((cos * x - sin * y, sin * x + cos * y), dim=-1) + m.pos[:, :, None]
        step = torch.diff(pts, dim=2)  # [B, M, P-1, 2]
        step = torch.cat((step, step[:, :, -1:]), dim=2)  # the last point keeps the last direction
        tangent = step / step.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        return cls(
            points=pts,
            tangent=tangent,
            centre=m.pos,
            is_lane=m.mask & m.is_lane,
            is_edge=m.mask & m.is_edge,
        )


def _candidates(
    dist: torch.Tensor, allowed: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` tokens of ``allowed`` whose centre is nearest to each query.

    Shapes: dist (query to token centre) ``[B, Q, M]``, allowed ``[B, M]``; returns indices
    ``[B, Q, K]`` and whether each candidate exists ``[B, Q, K]``."""
    d = dist.masked_fill(~allowed[:, None, :], float("inf"))  # [B, Q, M]
    d, idx = d.topk(min(k, d.shape[-1]), dim=-1, largest=False)
    return idx, torch.isfinite(d)


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x [B, M, P, 2]`` at token indices ``idx [B, Q, K]`` -> ``[B, Q, K, P, 2]``."""
    b, q, k = idx.shape
    _, _, p, c = x.shape
    flat = x.reshape(b, -1, p * c).gather(1, idx.reshape(b, q * k, 1).expand(-1, -1, p * c))
    return flat.reshape(b, q, k, p, c)


def _nearest(cost: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Cheapest candidate point ``[B, Q]`` of ``cost [B, Q, K, P]`` (index into K * P) and whether
    there is one at all (a finite cost)."""
    flat = cost.flatten(2)  # [B, Q, K * P]
    return flat.argmin(-1), torch.isfinite(flat.amin(-1))


def _at(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x [B, Q, N, 2]`` at ``index [B, Q]`` along N -> ``[B, Q, 2]``."""
    return x.gather(2, index[..., None, None].expand(-1, -1, 1, x.shape[-1]))[:, :, 0]


def _to_agent_frame(v: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Scene-frame vectors ``v [B, Q, 2]`` in the agent frame (heading cos, sin ``[B, Q]``)."""
    return torch.stack((cos * v[..., 0] + sin * v[..., 1], -sin * v[..., 0] + cos * v[..., 1]), -1)


@dataclass
class NearestLane:
    """The lane point each query pose drives along (:func:`nearest_lane`)."""

    token: torch.Tensor  # [B, Q] int64, map token holding it
    point: torch.Tensor  # [B, Q, 2] scene frame
    direction: torch.Tensor  # [B, Q, 2] unit direction of travel there
    segment_end: torch.Tensor  # [B, Q, 2] last point of that token
    found: torch.Tensor  # [B, Q] bool, a lane among the candidates


def _nearest_lane(
    pos: torch.Tensor,
    own: torch.Tensor,
    mp: MapPoints,
    centre_dist: torch.Tensor,
    search: AnchorSearch,
) -> NearestLane:
    """:func:`nearest_lane` with the unit headings ``own [B, Q, 2]`` and the query-to-centre
    distances ``[B, Q, M]`` already at hand."""
    idx, ok = _candidates(centre_dist, mp.is_lane, search.num_candidates)  # [B, Q, K]
    pts = gather_points(mp.points, idx)  # [B, Q, K, P, 2]
    tan = gather_points(mp.tangent, idx)
    dist = (pts - pos[:, :, None, None]).norm(dim=-1)  # [B, Q, K, P]
    misalign = 1.0 - (tan * own[:, :, None, None]).sum(-1)  # [B, Q, K, P], 0 aligned .. 2 opposite
    cost = (dist + 0.5 * search.heading_weight * misalign).masked_fill(~ok[..., None], float("inf"))
    best, found = _nearest(cost)  # [B, Q] over K * P
    k = best // pts.shape[3]  # [B, Q], the chosen candidate
    return NearestLane(
        token=idx.gather(-1, k[..., None])[..., 0],
        point=_at(pts.flatten(2, 3), best),
        direction=_at(tan.flatten(2, 3), best),
        segment_end=_at(pts[:, :, :, -1], k),
        found=found,
    )


def nearest_lane(
    pos: torch.Tensor,
    heading: torch.Tensor,
    mp: MapPoints,
    search: AnchorSearch = ANCHOR_SEARCH,
) -> NearestLane:
    """The lane point that poses ``pos [B, Q, 2]``, ``heading [B, Q]`` drive along, as ``search``
    finds it (:class:`AnchorSearch`). The map anchor's choice (:func:`map_anchor_features`)."""
    own = torch.stack((torch.cos(heading), torch.sin(heading)), dim=-1)  # [B, Q, 2]
    return _nearest_lane(pos, own, mp, torch.cdist(pos, mp.centre), search)


def map_anchor_features(
    pos: torch.Tensor,
    heading: torch.Tensor,
    mp: MapPoints,
    search: AnchorSearch = ANCHOR_SEARCH,
    reach: float = 20.0,
    lane_error: bool = False,
) -> torch.Tensor:
    """Nearest lane and road edge of each query pose, in its own frame, scaled to ~unit range.

    Args:
        pos: query positions ``[B, Q, 2]`` (scene frame).
        heading: query headings ``[B, Q]``.
        mp: the scenes' map points (:meth:`MapPoints.from_map_inputs`).
        search: how the lane and road-edge points are searched (:class:`AnchorSearch`).
        reach: offsets are clipped to this many metres ("no road in sight").
        lane_error: append the agent's signed lateral offset from the chosen lane (left of it
            positive) and its heading error against the lane's direction (turned left of it
            positive), each through ``tanh`` at the lane-keeping scales above (zero: no lane).

    Returns:
        ``[B, Q, 10]``: lane point offset (2), lane direction (cos, sin), lane segment end offset
        (2), road-edge offset (2), lane found, edge found; offsets in units of 10 m.
        ``[B, Q, 12]`` with ``lane_error``: then lateral offset and heading error.
    """
    cos, sin = torch.cos(heading), torch.sin(heading)  # [B, Q]
    own = torch.stack((cos, sin), dim=-1)  # [B, Q, 2]

    centre_dist = torch.cdist(pos, mp.centre)  # [B, Q, M], shared by the lane and edge searches
    lane = _nearest_lane(pos, own, mp, centre_dist, search)
    lane_pt, lane_dir, seg_end, lane_found = (
        lane.point,
        lane.direction,
        lane.segment_end,
        lane.found,
    )

    e_idx, e_ok = _candidates(centre_dist, mp.is_edge, search.num_candidates)
    e_pts = gather_points(mp.points, e_idx)  # [B, Q, K, P, 2]
    e_dist = (
        (e_pts - pos[:, :, None, None]).norm(dim=-1).masked_fill(~e_ok[..., None], float("inf"))
    )
    e_best, edge_found = _nearest(e_dist)
    edge_pt = _at(e_pts.flatten(2, 3), e_best)

    def offset(target: torch.Tensor, found: torch.Tensor) -> torch.Tensor:
        v = _to_agent_frame(target - pos, cos, sin)  # [B, Q, 2]
        n = v.norm(dim=-1, keepdim=True)
        v = v * (reach / n.clamp_min(reach)) / 10.0  # clipped to ``reach``, units of 10 m
        return torch.where(found[..., None], v, torch.zeros_like(v))

    direction = torch.where(
        lane_found[..., None], _to_agent_frame(lane_dir, cos, sin), torch.zeros_like(lane_dir)
    )
    feats = [
        offset(lane_pt, lane_found),
        direction,
        offset(seg_end, lane_found),
        offset(edge_pt, edge_found),
        lane_found[..., None].to(pos.dtype),
        edge_found[..., None].to(pos.dtype),
    ]
    if lane_error:
        feats.append(_lane_error(pos, own, lane_pt, lane_dir, lane_found))
    return torch.cat(feats, dim=-1)  # [B, Q, 10 (+2)]


def _cross(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """z of the 2-D cross product ``u x v`` (``[..., 2]`` -> ``[...]``): v's side of u."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _lane_error(
    pos: torch.Tensor,
    own: torch.Tensor,
    lane_pt: torch.Tensor,
    lane_dir: torch.Tensor,
    found: torch.Tensor,
) -> torch.Tensor:
    """Signed lateral offset and heading error of each query against its lane, ``[B, Q, 2]``.

    The offset is measured across the lane's direction at the chosen point, so along a straight
    lane it is the distance to the lane line whichever of its points is nearest."""
    lateral = _cross(lane_dir, pos - lane_pt)  # [B, Q] metres, + left of the lane
    turned = torch.atan2(_cross(lane_dir, own), (lane_dir * own).sum(-1))  # [B, Q] rad
    err = torch.stack(
        (torch.tanh(lateral / LANE_OFFSET_SCALE_M), torch.tanh(turned / LANE_HEADING_SCALE_RAD)),
        dim=-1,
    )
    return torch.where(found[..., None], err, torch.zeros_like(err))


__all__ = [
    "ANCHOR_SEARCH",
    "NUM_LANE_ERROR_FEATURES",
    "NUM_MAP_ANCHOR_FEATURES",
    "AnchorSearch",
    "MapPoints",
    "NearestLane",
    "gather_points",
    "map_anchor_features",
    "nearest_lane",
]
