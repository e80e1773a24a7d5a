"""What kind of collision: every scored object's first overlap in a rollout, classified.

WOSAC's collision rate says how often a scored object's box overlaps another (§3 of the metric
spec: signed box distance < 0 at a log-valid future step) but not how. The kinds say where a
policy fails: a rear-end is a following-distance error, a head-on mostly a turn cut short into
the opposite lane, a crossing one a yielding error. The test is the one of
``distance_to_nearest_object``, so the counted events are exactly the collision rate's.

Geometry at the first overlapping step, in the scored object's frame:

* relative heading ``|Δψ|`` below 30° is *same* direction, above 150° *opposite*, else *crossing*;
* the other box is *ahead* when its centre lies forward by more than sideways, *behind* when
  backward by more than sideways, else at the *side*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from drope_traj.core.geometry import wrap_angle
from drope_traj.core.layout import WOMD_CURRENT_INDEX, WOMD_DT
from drope_traj.metrics.features import CORNER_ROUNDING_FACTOR, distance_to_nearest_object
from drope_traj.metrics.geometry import box_signed_distance
from drope_traj.metrics.scene import Scenes

KINDS = ("rear_end", "hit_from_behind", "sideswipe", "head_on", "crossing")
"""Collision kinds, from the scored object's side: it drives into the one ahead; the one behind
drives into it; side by side, same way; opposite headings; headings 30-150° apart."""

SAME_DIRECTION_DEG = 30.0
MOVING_SPEED = 0.5  # m/s: slower counts as stationary
TURNING_DEG = 20.0  # heading change since the current step that counts as turning


@dataclass(frozen=True)
class CollisionEvents:
    """The first collision of every colliding (rollout, scored object) pair of one scenario.

    ``num_pairs`` counts all (rollout, scored object) pairs, colliding or not, so rates are
    ``len(events) / num_pairs``. Per-event tensors are ``[P]``.
    """

    num_pairs: int
    rollout: Tensor  # [P] int64
    agent: Tensor  # [P] int64, the scored object's column on the scenes' S axis
    other: Tensor  # [P] int64, the column of the object it overlaps
    kind: Tensor  # [P] int64, index into KINDS
    step: Tensor  # [P] int64, 10 Hz index of the first overlap (11..90)
    other_moving: Tensor  # [P] bool
    self_turning: Tensor  # [P] bool
    self_type: Tensor  # [P] int64, ObjectType
    other_type: Tensor  # [P] int64, ObjectType


def _kind(dpsi: Tensor, fwd: Tensor, lat: Tensor) -> Tensor:
    """Index into ``KINDS`` from the relative heading and the other's offset (all ``[P]``)."""
    same = dpsi.abs() < math.radians(SAME_DIRECTION_DEG)
    opposite = dpsi.abs() > math.radians(180.0 - SAME_DIRECTION_DEG)
    ahead, behind = fwd > lat.abs(), -fwd > lat.abs()
    kind = torch.full_like(fwd, KINDS.index("crossing"), dtype=torch.int64)
    kind = torch.where(opposite, KINDS.index("head_on"), kind)
    kind = torch.where(same, KINDS.index("sideswipe"), kind)
    kind = torch.where(same & ahead, KINDS.index("rear_end"), kind)
    return torch.where(same & behind, KINDS.index("hit_from_behind"), kind)


def first_collisions(scenes: Scenes) -> CollisionEvents:
    """Classify the first overlap of every scored object in every rollout of ``scenes``
    (one scenario's scenes from :func:`build_scenes`; scene 0, the log, is not counted)."""
    c = WOMD_CURRENT_INDEX
    fut = slice(c + 1, None)
    x, y, h = scenes.x[1:], scenes.y[1:], scenes.heading[1:]  # [R, S, T]
    valid = scenes.valid[1:]  # [R, S, T]
    ev = scenes.eval_index  # [E]
    length, width = scenes.length, scenes.width  # [S, T]
    dist = distance_to_nearest_object(
        x[..., fut], y[..., fut], h[..., fut], length[:, fut], width[:, fut], valid[..., fut], ev
    )  # [R, E, 80]
    hit = (dist < 0) & scenes.eval_mask[None]  # [R, E, 80]
    collided = hit.any(dim=-1)  # [R, E]
    r, e = collided.nonzero(as_tuple=True)  # [P]
    t = hit[r, e].int().argmax(dim=-1) + c + 1  # [P], first overlap, full 10 Hz index
    a = ev[e]  # [P] scored object's column
    # The other object: the deepest overlap at that step (a crowd can overlap several boxes).
    radius = CORNER_ROUNDING_FACTOR / 2 * torch.minimum(length, width)  # [S, T]
    half_l, half_w = length / 2 - radius, width / 2 - radius  # [S, T]
    dx = x[r, :, t] - x[r, a, t][:, None]  # [P, S]
    dy = y[r, :, t] - y[r, a, t][:, None]
    gap = box_signed_distance(
        dx,
        dy,
        h[r, a, t][:, None],
        half_l[a, t][:, None],
        half_w[a, t][:, None],
        h[r, :, t],
        half_l[:, t].T,
        half_w[:, t].T,
    ) - (radius[a, t][:, None] + radius[:, t].T)  # [P, S]
    others = valid[r, :, t] & (torch.arange(x.shape[1], device=x.device)[None] != a[:, None])
    o = torch.where(others, gap, torch.full_like(gap, math.inf)).argmin(dim=-1)  # [P]
    p = torch.arange(o.shape[0], device=x.device)
    cos, sin = torch.cos(h[r, a, t]), torch.sin(h[r, a, t])
    fwd = dx[p, o] * cos + dy[p, o] * sin  # [P]
    lat = -dx[p, o] * sin + dy[p, o] * cos
    dpsi = wrap_angle(h[r, o, t] - h[r, a, t])
    speed_o = torch.hypot(x[r, o, t] - x[r, o, t - 1], y[r, o, t] - y[r, o, t - 1]) / WOMD_DT
    turned = wrap_angle(h[r, a, t] - h[r, a, c]).abs() > math.radians(TURNING_DEG)
    return CollisionEvents(
        num_pairs=int(collided.numel()),
        rollout=r,
        agent=a,
        other=o,
        kind=_kind(dpsi, fwd, lat),
        step=t,
        other_moving=speed_o > MOVING_SPEED,
        self_turning=turned,
        self_type=scenes.object_type[a],
        other_type=scenes.object_type[o],
    )


__all__ = ["KINDS", "CollisionEvents", "first_collisions"]
