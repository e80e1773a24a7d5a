"""How far simulated vehicles drift from their lane: mean lateral offset per future step.

Two measures:

* :class:`OwnLaneOffset` (``<stage>/own_lane_offset_<h>s``): the distance of each moving scored
  vehicle, at every future step, to the lanes its *logged* future drives along (the log's route:
  whole lane polylines, point-to-segment). The lanes are fixed by the log, so drifting into the
  neighbouring lane, a bike lane or the oncoming one, or turning elsewhere, counts in full, and
  nothing is clipped: it does not saturate.
* :class:`LaneOffset` (``<stage>/lane_offset_<h>s``): the sideways distance to the nearest lane
  running the agent's own way, whichever lane that is. It saturates near half a lane width (a
  car two lanes over sits on a lane again), so it is kept for the earlier results only.

The WOSAC buckets say *that* a policy leaves the road (off-road rate, distance to road edge);
this says *how*: the sideways distance of each moving scored vehicle to the nearest lane point
that runs its way (the map anchor's choice, :func:`drope_traj.nn.map_anchor.map_anchor_features`),
in its own frame, averaged per 2 Hz future step. The SUMO logs sit on the lane centre (0.00 m at
the median), so the log's curve is the floor and a policy's rise over it is its drift
(``results/learning_curve.md``, "Map anchor" and "Recovery").

Shapes: B scenes, R rollouts, A agents, S future steps.
"""

from __future__ import annotations

import torch
from torchmetrics import Metric

from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_DT, TOKEN_NUM_FUTURE
from drope_traj.data.batch import SceneBatch
from drope_traj.nn.map_anchor import MapPoints, gather_points, map_anchor_features, nearest_lane
from drope_traj.womd.arrays import ObjectType

__all__ = [
    "LANE_OFFSET_HORIZONS_S",
    "OWN_LANE_HORIZONS_S",
    "LaneOffset",
    "OwnLaneOffset",
    "distance_to_lanes",
    "drifting_candidates",
]

#: Horizons (seconds after the current step) that evaluation logs.
LANE_OFFSET_HORIZONS_S = (1.0, 4.0, 8.0)
OWN_LANE_HORIZONS_S = (1.0, 2.0, 4.0, 8.0)
#: ``map_anchor_features`` clips offsets to this many metres (its default ``reach``).
_REACH_M = 20.0


def drifting_candidates(batch: SceneBatch, min_speed_mps: float = 2.0) -> torch.Tensor:
    """``[B, A]`` scored vehicles moving at least ``min_speed_mps`` at the current step."""
    speed = batch.agent_speed[:, :, TOKEN_CURRENT_STEP]
    return (
        batch.agent_mask
        & batch.agent_eval_mask
        & batch.agent_valid[:, :, TOKEN_CURRENT_STEP]
        & (batch.agent_type == ObjectType.VEHICLE)
        & (speed >= min_speed_mps)
    )


def _selected_first(
    pos: torch.Tensor, heading: torch.Tensor, selected: torch.Tensor, valid: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Only the selected agents, first in each scene, padded to the most any scene has.

    The map search is the metric's cost and moving scored vehicles are a few of a scene's agents.
    Shapes: ``[B, R, A, S, 2]``, ``[B, R, A, S]``, ``[B, A]``, ``[B, A, S]`` -> the same with A'.
    """
    keep = int(selected.sum(-1).max())
    order = selected.int().argsort(dim=-1, descending=True, stable=True)[:, :keep]  # [B, A']
    b, r, _, s = heading.shape
    along_agents = order[:, None, :, None].expand(b, r, keep, s)  # [B, R, A', S]
    pos = pos.gather(2, along_agents[..., None].expand(-1, -1, -1, -1, 2))
    heading = heading.gather(2, along_agents)
    if valid is not None:
        valid = valid.gather(1, order[..., None].expand(-1, -1, valid.shape[-1]))
    return pos, heading, selected.gather(1, order), valid


class _StepMean(Metric):
    """A mean per future step over whatever counts (``total / count``), reported at
    ``HORIZONS`` seconds; what the two lane offsets share."""

    full_state_update = False
    higher_is_better = False
    HORIZONS: tuple[float, ...] = LANE_OFFSET_HORIZONS_S

    def __init__(self, num_steps: int = TOKEN_NUM_FUTURE, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("total", torch.zeros(num_steps, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.zeros(num_steps, dtype=torch.float64), dist_reduce_fx="sum")

    def _add(self, value: torch.Tensor, keep: torch.Tensor) -> None:
        """Accumulate ``value [B, R, A, S]`` where ``keep [B, R, A, S]``, per step S."""
        self.total += (value * keep).sum((0, 1, 2)).to(self.total.dtype)
        self.count += keep.sum((0, 1, 2)).to(self.count.dtype)

    def compute(self) -> torch.Tensor:
        return self.total / self.count  # [S], NaN where nothing counted

    @classmethod
    def at_horizons(cls, curve: torch.Tensor) -> dict[str, float]:
        """The curve at ``HORIZONS``: ``{"1s": ..., ...}``."""
        return {f"{h:g}s": float(curve[round(h / TOKEN_DT) - 1]) for h in cls.HORIZONS}


class LaneOffset(_StepMean):
    """Mean |lateral offset| (m) to the nearest lane running the agent's way, per future step.

    ``update(pos [B, R, A, S, 2], heading [B, R, A, S], selected [B, A], map_points,
    valid=None)`` (``map_points``: :meth:`MapPoints.from_map_inputs` of the batch, built once
    for the model's, CV's and the log's update)
    (``valid [B, A, S]``: steps that count, e.g. the log's valid steps); ``compute()`` returns
    ``[S]``, NaN at a step no agent reached. Steps with no lane within the anchor's reach (20 m)
    do not count.
    """

    def update(
        self,
        pos: torch.Tensor,
        heading: torch.Tensor,
        selected: torch.Tensor,
        map_points: MapPoints,
        valid: torch.Tensor | None = None,
    ) -> None:
        pos, heading, selected, valid = _selected_first(pos, heading, selected, valid)
        b, r, a, s, _ = pos.shape  # a: the most agents any scene has selected
        if a == 0:
            return  # no moving scored vehicle in these scenes
        features = map_anchor_features(
            pos.reshape(b, -1, 2), heading.reshape(b, -1), map_points
        ).reshape(b, r, a, s, -1)  # [B, R, A, S, 10]
        lateral = (10.0 * features[..., 1]).abs()  # [B, R, A, S] m, the offset's sideways part
        distance = 10.0 * features[..., 0:2].norm(dim=-1)  # [B, R, A, S], clipped at the reach
        found = (features[..., 8] > 0) & (distance < _REACH_M - 1e-3)  # a lane within reach
        keep = selected[:, None, :, None] & found  # [B, R, A, S]
        if valid is not None:
            keep = keep & valid[:, None]
        self._add(lateral, keep)


def _point_to_polyline(query: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Distance of ``query [..., 2]`` to the polylines ``pts [..., K, P, 2]`` (nearest over K)."""
    a, b = pts[..., :-1, :], pts[..., 1:, :]  # [..., K, P-1, 2]
    ab = b - a
    q = query[..., None, None, :]  # [..., 1, 1, 2]
    u = ((q - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)  # [..., K, P-1]
    foot = a + u.clamp(0.0, 1.0)[..., None] * ab
    return (q - foot).norm(dim=-1).flatten(-2).amin(-1)  # [...]


def distance_to_lanes(
    pos: torch.Tensor, allowed: torch.Tensor, mp: MapPoints, num_candidates: int = 3
) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance of ``pos [B, Q, 2]`` to the nearest polyline among the map tokens ``allowed
    [B, Q, M]`` for each query.

    Searched over the ``num_candidates`` allowed tokens nearest by centre (tokens are at most one
    segment long, so the nearest piece of those lanes is among them).

    Returns:
        ``(distance [B, Q] m, found [B, Q])``, found where some token is allowed.
    """
    d = torch.cdist(pos, mp.centre).masked_fill(~allowed, float("inf"))  # [B, Q, M]
    d, idx = d.topk(min(num_candidates, d.shape[-1]), dim=-1, largest=False)  # [B, Q, K]
    pts = gather_points(mp.points, idx)  # [B, Q, K, P, 2]
    far = ~torch.isfinite(d)  # [B, Q, K], candidates that are not allowed
    pts = torch.where(far[..., None, None], torch.full_like(pts, 1e9), pts)
    return _point_to_polyline(pos, pts), ~far[..., 0]


class OwnLaneOffset(_StepMean):
    """Mean distance (m) from the lanes of the agent's own logged future, per future step.

    ``update(pos [B, R, A, S, 2], selected [B, A], map_points, map_feature [B, M],
    log_pos [B, A, S, 2], log_heading [B, A, S], log_valid [B, A, S])``: at each valid future step
    the lane the log drives along (:func:`~drope_traj.nn.map_anchor.nearest_lane` of the logged
    pose) names a map feature; together they are the log's route. Each rollout position is
    measured against the whole polylines of that route (:func:`distance_to_lanes`), so driving
    slower or faster along it costs nothing, while drifting into the neighbouring lane, a bike
    lane or the oncoming one, or taking another turn, counts in full. Steps where the log is
    invalid do not count. ``compute()`` returns ``[S]``, NaN where nothing counted.
    """

    HORIZONS = OWN_LANE_HORIZONS_S

    def update(
        self,
        pos: torch.Tensor,
        selected: torch.Tensor,
        map_points: MapPoints,
        map_feature: torch.Tensor,
        log_pos: torch.Tensor,
        log_heading: torch.Tensor,
        log_valid: torch.Tensor,
    ) -> None:
        pos, _, _, _ = _selected_first(pos, pos[..., 0], selected, None)  # [B, R, A', S, 2]
        log_pos, log_heading, selected, log_valid = _selected_first(
            log_pos[:, None], log_heading[:, None], selected, log_valid
        )  # [B, 1, A', S, 2], [B, 1, A', S], [B, A'], [B, A', S]
        b, r, a, s, _ = pos.shape
        if a == 0:
            return  # no moving scored vehicle in these scenes
        lane = nearest_lane(log_pos.reshape(b, -1, 2), log_heading.reshape(b, -1), map_points)
        feature = map_feature.gather(1, lane.token).reshape(b, a, s)  # [B, A', S]
        on_route = lane.found.reshape(b, a, s) & log_valid  # [B, A', S]
        route = ((map_feature[:, None, None, :] == feature[..., None]) & on_route[..., None]).any(
            2
        ) & map_points.is_lane[:, None, :]  # [B, A', M], the log's lanes
        allowed = route[:, None, :, None, :].expand(b, r, a, s, -1).reshape(b, r * a * s, -1)
        dist, found = distance_to_lanes(pos.reshape(b, -1, 2), allowed, map_points)
        keep = (
            selected[:, None, :, None] & log_valid[:, None] & found.reshape(b, r, a, s)
        )  # [B, R, A', S]
        self._add(dist.reshape(b, r, a, s), keep)
